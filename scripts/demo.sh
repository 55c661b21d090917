#!/usr/bin/env bash
# The main job end to end on the bundled sample: an edge server and a drone agent in one
# process, talking Zenoh over loopback (no router to install). The agent replays a simulated
# flight over the sample map and the two real WildNav photos; each fix is printed with its
# error against truth and its latency; fixes.csv and the plots go to out/demo/.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-onnxruntime.sh
cargo run --release -p edge-server -- demo "$@"
