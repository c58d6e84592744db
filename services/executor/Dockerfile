# occ4m-executor with its service extra (Zenoh): target binding and cue reprojection (numpy, OpenCV).
# Build from the repository root: docker build -f services/executor/Dockerfile .
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/executor ./services/executor
RUN pip install ./schemas . './services/executor[service]'
CMD ["occ4m", "serve", "executor"]
