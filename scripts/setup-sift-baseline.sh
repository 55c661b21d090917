#!/usr/bin/env bash
# Installs the speed baseline of `bench --sift N` (scripts/sift_baseline.py): OpenCV's SIFT,
# pinned, from PyPI into .cache/venv-bench. Idempotent: a second run only checks the pin.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.cache/venv-bench
OPENCV=4.12.0.88
PY="$VENV/bin/python"
if [ -x "$PY" ] && "$PY" - "$OPENCV" <<'PYEOF' 2>/dev/null
import sys
from importlib.metadata import version
sys.exit(0 if version("opencv-python-headless") == sys.argv[1] else 1)
PYEOF
then
    exit 0
fi
python3 -m venv "$VENV"
"$PY" -m pip install --quiet --disable-pip-version-check "opencv-python-headless==$OPENCV"
echo "SIFT baseline installed in $VENV: opencv-python-headless $OPENCV"
