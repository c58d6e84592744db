# occ4m-perception with its service extra (Zenoh): the offline detector needs OpenCV and numpy only.
# A GPU host builds with --build-arg EXTRAS=service,sam3 (torch + transformers) and runs with
# `--config sam3.json` ({"detector": "sam3", "sam3": {"device": "cuda:0", "weights": "/weights/sam3"}}).
# Build from the repository root: docker build -f services/perception/Dockerfile .
FROM python:3.11-slim
ARG EXTRAS=service
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/perception ./services/perception
RUN pip install ./schemas . "./services/perception[${EXTRAS}]"
CMD ["occ4m", "serve", "perception"]
