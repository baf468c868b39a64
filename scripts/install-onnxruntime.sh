#!/usr/bin/env bash
# Installs the ONNX Runtime shared library that trihands-hands' `onnx` module loads at run time (the `ort` crate
# with `load-dynamic`: nothing is downloaded at build time). The library comes from the pinned `onnxruntime` wheel
# on PyPI, fetched with curl (or pip download; no Python packages are installed), checked against its sha256 and unpacked into the
# project-local, git-ignored folder `.onnxruntime/<version>/`.
#
#   scripts/install-onnxruntime.sh          # prints the library's path on its last line
#   export ORT_DYLIB_PATH=$(scripts/install-onnxruntime.sh | tail -n1)   # optional: trihands finds the folder itself
#
# Idempotent: a no-op when the library is already there. Linux x86_64 only (the wheel's manylinux_2_28 build).
set -euo pipefail

VERSION=1.31.1
WHEEL=onnxruntime-${VERSION}-cp311-cp311-manylinux_2_28_x86_64.whl
SHA256=5752bd508126ae7c49894d3b9d2e83f0c3d487319246d04c444b393308d7ad7f
LIBRARY=libonnxruntime.so.${VERSION}

root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
dest="$root/.onnxruntime/$VERSION"

if [ -f "$dest/$LIBRARY" ]; then
  echo "onnxruntime: $VERSION already installed" >&2
  echo "$dest/$LIBRARY"
  exit 0
fi

case "$(uname -s)-$(uname -m)" in
  Linux-x86_64) ;;
  *) echo "onnxruntime: this script knows the Linux x86_64 wheel only; set ORT_DYLIB_PATH to your own libonnxruntime" >&2; exit 1 ;;
esac

# The wheel's address on PyPI (files.pythonhosted.org; what `pip download onnxruntime==$VERSION` fetches for
# this platform), checked against the pinned sha256 below whichever way it arrives.
URL=https://files.pythonhosted.org/packages/b4/1d/0f85ee31a3d93f2243a5cc29252becf858f53ac5cfa6c9c15d9ffe107eea/$WHEEL

scratch=$(mktemp -d)
trap 'rm -rf "$scratch"' EXIT

echo "onnxruntime: fetching $WHEEL" >&2
python=${PYTHON:-python3}
if command -v curl >/dev/null 2>&1; then
  curl --fail --silent --show-error --location --retry 3 --output "$scratch/$WHEEL" "$URL"
elif "$python" -m pip --version >/dev/null 2>&1; then
  # The platform and ABI are pinned so that any local Python fetches the same file (only its .so is used).
  "$python" -m pip download --quiet --no-deps --only-binary=:all: \
    --platform manylinux_2_28_x86_64 --python-version 3.11 --implementation cp --abi cp311 \
    --dest "$scratch" "onnxruntime==$VERSION" >&2
else
  echo "onnxruntime: needs curl, or $python with pip, to fetch the wheel" >&2
  exit 1
fi

if ! echo "$SHA256  $scratch/$WHEEL" | sha256sum --check --status; then
  echo "onnxruntime: $WHEEL does not have the expected sha256 $SHA256" >&2
  exit 1
fi

# A wheel is a zip archive: unzip, or Python's zipfile where unzip is missing.
mkdir -p "$scratch/lib/onnxruntime/capi"
if command -v unzip >/dev/null 2>&1; then
  unzip -q -p "$scratch/$WHEEL" "onnxruntime/capi/$LIBRARY" > "$scratch/lib/onnxruntime/capi/$LIBRARY"
else
  "$python" - "$scratch/$WHEEL" "$scratch/lib" "onnxruntime/capi/$LIBRARY" <<'PY'
import sys, zipfile
wheel, out, member = sys.argv[1:]
with zipfile.ZipFile(wheel) as z:
    z.extract(member, out)
PY
fi

# Moved into place last, so an interrupted run leaves no half-written library behind.
mkdir -p "$dest"
mv "$scratch/lib/onnxruntime/capi/$LIBRARY" "$dest/$LIBRARY.tmp"
chmod 755 "$dest/$LIBRARY.tmp"
mv "$dest/$LIBRARY.tmp" "$dest/$LIBRARY"
echo "onnxruntime: installed $dest/$LIBRARY" >&2
echo "$dest/$LIBRARY"
