#!/usr/bin/env bash
# Fetches the ONNX Runtime shared library wildfix loads at run time (ort's load-dynamic mode).
#
# Downloads the PyPI wheel onnxruntime==1.31.1 with pip (no install) into
# ${WILDFIX_CACHE:-<repo>/.cache}/onnxruntime/, extracts only libonnxruntime.so.1.31.1 and prints
# its path. A no-op when the library is already there. Point ORT_DYLIB_PATH at another copy to
# skip this entirely.
set -euo pipefail

VERSION=1.31.1
LIB=libonnxruntime.so.${VERSION}
repo="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
dir="${WILDFIX_CACHE:-$repo/.cache}/onnxruntime"

if [[ -s "$dir/$LIB" ]]; then
    echo "$dir/$LIB"
    exit 0
fi

mkdir -p "$dir"
wheel="$(ls "$dir"/onnxruntime-"$VERSION"-*.whl 2>/dev/null | head -n1 || true)"
if [[ -z "$wheel" ]]; then
    python3 -m pip download --quiet --no-deps "onnxruntime==$VERSION" -d "$dir" >&2
    wheel="$(ls "$dir"/onnxruntime-"$VERSION"-*.whl | head -n1)"
fi

# A wheel is a zip; extract the one member with Python so unzip need not be installed.
python3 - "$wheel" "$dir/$LIB" "onnxruntime/capi/$LIB" <<'PY'
import shutil, sys, zipfile
wheel, dest, member = sys.argv[1:]
with zipfile.ZipFile(wheel) as z, z.open(member) as src, open(dest + ".part", "wb") as dst:
    shutil.copyfileobj(src, dst)
import os
os.replace(dest + ".part", dest)
PY
echo "$dir/$LIB"
