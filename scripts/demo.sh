#!/usr/bin/env bash
# The main job end to end on the bundled sample: builds the map cache, renders a simulated
# flight over the sample map, localizes it (tracking) and the two real WildNav photos, and
# writes results and plots under out/.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-onnxruntime.sh
cargo build --release -p edge-server --bin edge-server
bin=target/release/edge-server
mkdir -p out
$bin build-map --map data/sample/map/map.csv --out out/sample-map.wfx
$bin simulate --map data/sample/map/map.csv --out out/sim --count 40 --track --seed 7
$bin localize --map out/sample-map.wfx --photos out/sim/photo_metadata.csv --out out/sim-results.csv --plot out/plots --track
$bin localize --map out/sample-map.wfx --photos data/sample/real/photo_metadata.csv --out out/real-results.csv
