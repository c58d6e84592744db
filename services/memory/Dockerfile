# occ4m-memory with its service extra (Zenoh, FastAPI, uvicorn): numpy and scipy, no torch, no ManiSkill.
# Build from the repository root: docker build -f services/memory/Dockerfile .
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/memory ./services/memory
RUN pip install ./schemas . './services/memory[service]'
ENV OCC4M_MEMORY_HOST=0.0.0.0 OCC4M_MEMORY_PORT=8765
EXPOSE 8765
CMD ["occ4m", "serve", "memory"]
