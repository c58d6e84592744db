#!/usr/bin/env bash
# System packages the project needs on a Debian bookworm machine. Idempotent; needs root (or sudo).
set -euo pipefail
cd "$(dirname "$0")/.."
SUDO=""
[ "$(id -u)" = 0 ] || SUDO="sudo"
for part in scripts/setup_system.d/*.sh; do
  [ -e "$part" ] || continue
  $SUDO bash "$part"
done
