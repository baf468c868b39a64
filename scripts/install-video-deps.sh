#!/usr/bin/env bash
# Installs the system libraries that `trihands-dataset --features video` (ffmpeg-next 9 + bindgen) builds
# against: Debian 12's FFmpeg 5.1 development packages, clang/libclang for bindgen, and pkg-config
# (idempotent; see install-debian-packages.sh).
set -euo pipefail
exec "$(dirname "$0")/install-debian-packages.sh" install-video-deps \
  libavcodec-dev libavformat-dev libavutil-dev libswscale-dev libswresample-dev libavfilter-dev libavdevice-dev \
  clang libclang-dev pkg-config
