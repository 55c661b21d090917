#!/usr/bin/env bash
# Installs the Python side of the MAVLink tests (tests/tests/mavlink.rs): pymavlink as the fake
# flight controller and MAVProxy as the telemetry relay, pinned, in .cache/venv-tests.
# Idempotent: a second run only checks the pins (well under a second).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.cache/venv-tests
PYMAVLINK=2.4.50
MAVPROXY=1.8.75
PY="$VENV/bin/python"
if [ -x "$PY" ] && "$PY" - "$PYMAVLINK" "$MAVPROXY" <<'PYEOF' 2>/dev/null
import sys
from importlib.metadata import version
sys.exit(0 if (version("pymavlink"), version("MAVProxy")) == tuple(sys.argv[1:3]) else 1)
PYEOF
then
    exit 0
fi
python3 -m venv "$VENV"
"$PY" -m pip install --quiet --disable-pip-version-check "pymavlink==$PYMAVLINK" "MAVProxy==$MAVPROXY"
echo "python test deps installed in $VENV: pymavlink $PYMAVLINK, MAVProxy $MAVPROXY"
