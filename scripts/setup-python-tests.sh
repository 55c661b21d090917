#!/usr/bin/env bash
# Installs the Python side of the tests, pinned, in .cache/venv-tests:
# - the MAVLink tests (tests/tests/mavlink.rs): pymavlink as the fake flight controller and
#   MAVProxy as the telemetry relay;
# - the map-source tests (tests/tests/map_sources.rs): rasterio (its wheel carries GDAL and
#   PROJ) and mercantile, with which scripts/map_fixtures.py writes the GeoTIFF / COG /
#   MBTiles / XYZ / DEM / SRTM fixtures and the GDAL-computed reference.json they are checked
#   against. affine (rasterio's geotransform type, used by that script) is pinned as well.
# Idempotent: a second run only checks the pins (well under a second).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=.cache/venv-tests
PINS=(
    pymavlink==2.4.50
    MAVProxy==1.8.75
    rasterio==1.4.4
    mercantile==1.2.1
    affine==3.0.1
)
PY="$VENV/bin/python"
if [ -x "$PY" ] && "$PY" - "${PINS[@]}" <<'PYEOF' 2>/dev/null
import sys
from importlib.metadata import version
sys.exit(0 if all(version(n) == v for n, v in (p.split("==") for p in sys.argv[1:])) else 1)
PYEOF
then
    exit 0
fi
python3 -m venv "$VENV"
# Wheels only: rasterio must come with its bundled GDAL, never be built against a system one.
"$PY" -m pip install --quiet --disable-pip-version-check --only-binary=rasterio,mercantile,affine "${PINS[@]}"
echo "python test deps installed in $VENV: ${PINS[*]}"
