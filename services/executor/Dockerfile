# occ4m-executor with its service extra (Zenoh) and its sim extra: the robot controller plans arm motions with
# mplib on ManiSkill's Panda description (the URDF and meshes come with mani-skill; no simulator runs here).
# `--cue-only` needs the service extra alone.
# Build from the repository root: docker build -f services/executor/Dockerfile .
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/executor ./services/executor
RUN pip install ./schemas . './services/executor[service,sim]'
CMD ["occ4m", "serve", "executor"]
