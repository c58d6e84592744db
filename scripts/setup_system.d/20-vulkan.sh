#!/usr/bin/env bash
# Vulkan software device for ManiSkill3/SAPIEN rendering on a CPU-only machine.
# SAPIEN needs Mesa >= 24.3 lavapipe; Debian bookworm ships 22.3 ("failed to find a rendering device"),
# so mesa-vulkan-drivers and libvulkan1 come from bookworm-backports (same mirror as the apt sources).
# Idempotent; run as root (scripts/setup_system.sh does).
set -euo pipefail

want_major=24
want_minor=3

mesa_ok() {
  local v
  v=$(dpkg-query -W -f='${Version}' mesa-vulkan-drivers 2>/dev/null || true)
  [ -n "$v" ] || return 1
  # version looks like 25.0.7-2~bpo12+1 (optionally with an epoch "1:")
  v=${v#*:}
  local major=${v%%.*} rest=${v#*.}
  local minor=${rest%%.*}
  { [ "$major" -gt "$want_major" ] || { [ "$major" -eq "$want_major" ] && [ "$minor" -ge "$want_minor" ]; }; } \
    && dpkg-query -W -f='${Status}' libvulkan1 2>/dev/null | grep -q "install ok installed"
}

if mesa_ok; then
  echo "20-vulkan: mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers) already installed"
  exit 0
fi

if [ -f /etc/os-release ]; then
  . /etc/os-release
fi
codename=${VERSION_CODENAME:-bookworm}
backports="${codename}-backports"

# Find the Debian mirror the machine already uses (deb822 or one-line format); default deb.debian.org.
mirror="http://deb.debian.org/debian"
if [ -f /etc/apt/sources.list.d/debian.sources ]; then
  m=$(awk '/^URIs:/ {print $2; exit}' /etc/apt/sources.list.d/debian.sources || true)
  [ -n "$m" ] && mirror=$m
elif [ -f /etc/apt/sources.list ]; then
  m=$(awk '$1 == "deb" && $2 !~ /security/ {print $2; exit}' /etc/apt/sources.list || true)
  [ -n "$m" ] && mirror=$m
fi

list=/etc/apt/sources.list.d/occ4m-backports.sources
# an enabled (not commented-out) entry for the backports suite, in either format
if ! grep -rhsE "^[^#]*[[:space:]]${backports}([[:space:]]|$)" /etc/apt/sources.list /etc/apt/sources.list.d/ >/dev/null; then
  cat > "$list" <<SRC
Types: deb
URIs: $mirror
Suites: $backports
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
SRC
  echo "20-vulkan: added $backports ($mirror) in $list"
fi

export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq -t "$backports" mesa-vulkan-drivers libvulkan1
if command -v vulkaninfo >/dev/null 2>&1; then
  vulkaninfo --summary 2>/dev/null | grep -i devicename || true
fi
ls /usr/share/vulkan/icd.d/ 2>/dev/null || true
if ! mesa_ok || ! ls /usr/share/vulkan/icd.d/lvp_icd*.json >/dev/null 2>&1; then
  echo "20-vulkan: mesa-vulkan-drivers >= ${want_major}.${want_minor} with the lavapipe ICD is still missing" >&2
  exit 1
fi
echo "20-vulkan: mesa-vulkan-drivers $(dpkg-query -W -f='${Version}' mesa-vulkan-drivers)"
