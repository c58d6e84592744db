#!/usr/bin/env bash
# Debian's Chromium for the memory viewer's browser test (services/memory/tests/test_viewer_browser.py),
# driven headless by Playwright with executable_path=/usr/bin/chromium. A test tool's own browser download
# (`playwright install`) cannot reach its CDN here, so the browser comes from the distribution.
# Idempotent; run as root (scripts/setup_system.sh does).
set -euo pipefail

if command -v chromium >/dev/null 2>&1; then
  echo "30-chromium: $(chromium --version 2>/dev/null || echo chromium) already installed"
  exit 0
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends chromium fonts-dejavu-core
echo "30-chromium: $(chromium --version 2>/dev/null)"
