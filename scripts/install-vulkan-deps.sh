#!/usr/bin/env bash
# Installs the software Vulkan driver that the cross-backend test of trihands-policy (`--features ndarray,wgpu
# --test backends`) runs burn's wgpu backend on when the machine has no GPU: Debian 12's Mesa lavapipe
# (`mesa-vulkan-drivers`, a CPU Vulkan 1.3 implementation) and the Vulkan loader (`libvulkan1`) (idempotent; see
# install-debian-packages.sh).
set -euo pipefail
exec "$(dirname "$0")/install-debian-packages.sh" install-vulkan-deps libvulkan1 mesa-vulkan-drivers
