# occ4m-planner with its service (Zenoh) and llm (google-genai, openai) extras; the rules backend is offline.
# Model backends read their keys from the environment (see docs/planner.md).
# Build from the repository root: docker build -f services/planner/Dockerfile .
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/planner ./services/planner
RUN pip install ./schemas . './services/planner[service,llm]'
CMD ["occ4m", "serve", "planner"]
