#!/usr/bin/env bash
# Installs everything vigt.cpp needs on a fresh Debian 12 machine (run as root or with sudo).
# One list, used by the README's commands and by .ci/run.
set -euo pipefail
SUDO=""
if [ "$(id -u)" != "0" ]; then SUDO="sudo"; fi
packages=(
  build-essential cmake ninja-build pkg-config
  libeigen3-dev doctest-dev libbenchmark-dev
  nlohmann-json3-dev libstb-dev libcli11-dev libnanoflann-dev
  libopenblas-dev libdnnl-dev
  libjpeg62-turbo-dev
  openmpi-bin libopenmpi-dev
  chromium
)
missing=()
for p in "${packages[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi
