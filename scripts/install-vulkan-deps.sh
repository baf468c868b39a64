#!/usr/bin/env bash
# Installs the software Vulkan driver that the cross-backend test of trihands-policy (`--features ndarray,wgpu
# --test backends`) runs burn's wgpu backend on when the machine has no GPU: Debian 12's Mesa lavapipe
# (`mesa-vulkan-drivers`, a CPU Vulkan 1.3 implementation) and the Vulkan loader (`libvulkan1`).
# Idempotent: packages already installed are skipped and apt-get is not run at all when nothing is missing.
# Uses sudo only when not run as root.
set -euo pipefail

PACKAGES=(libvulkan1 mesa-vulkan-drivers)

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "install-vulkan-deps: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

SUDO=()
if [ "$(id -u)" -ne 0 ]; then
  SUDO=(sudo)
fi

echo "install-vulkan-deps: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -q
"${SUDO[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
