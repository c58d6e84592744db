#!/usr/bin/env bash
# Python 3.11 with venv/ensurepip for the project's .venv (scripts/setup.sh). Debian bookworm's python3 is
# 3.11, but a minimal image has no Python at all, and `python3 -m venv` needs the separate -venv package.
# Idempotent; run as root (scripts/setup_system.sh does).
set -euo pipefail

if command -v python3.11 >/dev/null 2>&1 && python3.11 -c "import ensurepip, venv" >/dev/null 2>&1; then
  echo "10-python: $(python3.11 --version) with venv already installed"
  exit 0
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends python3.11 python3.11-venv
echo "10-python: $(python3.11 --version)"
