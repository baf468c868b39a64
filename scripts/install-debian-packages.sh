#!/usr/bin/env bash
# Installs Debian packages for the project's optional builds: `install-debian-packages.sh LABEL PACKAGE...`
# (LABEL prefixes the messages). Idempotent: packages already installed are skipped and apt-get is not run at all
# when nothing is missing. Uses sudo only when not run as root.
set -euo pipefail

label=$1
shift
PACKAGES=("$@")

missing=()
for p in "${PACKAGES[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
    missing+=("$p")
  fi
done

if [ "${#missing[@]}" -eq 0 ]; then
  echo "$label: all ${#PACKAGES[@]} packages already installed"
  exit 0
fi

SUDO=()
if [ "$(id -u)" -ne 0 ]; then
  SUDO=(sudo)
fi

echo "$label: installing ${missing[*]}"
export DEBIAN_FRONTEND=noninteractive
"${SUDO[@]}" apt-get update -q
"${SUDO[@]}" apt-get install -y -q --no-install-recommends "${missing[@]}"
