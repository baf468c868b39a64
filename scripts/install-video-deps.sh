#!/usr/bin/env bash
# Installs the system libraries that `trihands-dataset --features video` (ffmpeg-next 9 + bindgen) builds
# against: Debian 12's FFmpeg 5.1 development packages, clang/libclang for bindgen, and pkg-config.
# Idempotent: packages already installed are skipped and apt-get is not run at all when nothing is missing.
# Uses sudo only when not run as root.
set -euo pipefail

PACKAGES=(
  libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libswresample-dev libavfilter-dev libavdevice-dev
  clang libclang-dev pkg-config
)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "install-video-deps: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

SUDO=()
if [ "$(id -u)" -ne 0 ]; then
  SUDO=(sudo)
fi

echo "install-video-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -q
"${SUDO[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
