#!/usr/bin/env bash
# docker-compose (Debian's, v1): validates compose.yaml offline (`docker-compose config -q`, tests/test_launch.py).
# No container runtime is needed for that; `occ4m up` runs the services without Docker.
# Idempotent; run as root (scripts/setup_system.sh does).
set -euo pipefail

if command -v docker-compose >/dev/null 2>&1; then
  echo "30-docker-compose: $(docker-compose version --short 2>/dev/null || echo present) already installed"
  exit 0
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends docker-compose
echo "30-docker-compose: $(docker-compose version --short)"
