#!/usr/bin/env bash
# Runs every test of the workspace. Installs what the tests need first, so a fresh machine
# needs nothing else: ONNX Runtime from the PyPI wheel, pymavlink + MAVProxy, and the Debian
# packages of the browser and camera-stream tests. One build
# profile (dev, dependencies optimised) serves every test. The real-zenohd check is opt-in
# (deploy/zenohd-test.sh), like the container test (deploy/container-test.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-onnxruntime.sh
./scripts/setup-python-tests.sh
./scripts/setup-system-tests.sh
# A clean build gains nothing from incremental caches, and they were a quarter of target/.
export CARGO_INCREMENTAL=0
df -h --output=avail,target . | sed 's/^/disk before the build: /'
cargo test --workspace --all-targets
du -sh target | sed 's/^/target after the tests: /'
