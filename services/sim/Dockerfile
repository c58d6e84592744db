# occ4m-sim: replays recordings over Zenoh (numpy, pydantic) and records new ones with ManiSkill3, which
# renders on the CPU through Mesa's lavapipe Vulkan driver (Mesa >= 24.3: Debian trixie, this image's base).
# ManiSkill pulls torch (the registry's default build). Build from the repository root:
#   docker build -f services/sim/Dockerfile .
FROM python:3.11-slim
ENV PYTHONDONTWRITEBYTECODE=1 PIP_NO_CACHE_DIR=1 PIP_DISABLE_PIP_VERSION_CHECK=1
RUN apt-get update && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 libegl1 \
    libgl1 && rm -rf /var/lib/apt/lists/*
WORKDIR /src
COPY schemas ./schemas
COPY pyproject.toml ./
COPY occ4m ./occ4m
COPY services/sim ./services/sim
RUN pip install ./schemas . './services/sim[maniskill,service]'
VOLUME /data/episodes
CMD ["occ4m", "serve", "sim", "--cache", "/data/episodes"]
