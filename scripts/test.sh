#!/usr/bin/env bash
# Runs every test of the workspace. Installs what the tests need first, so a fresh machine
# needs nothing else: ONNX Runtime from the PyPI wheel, pymavlink + MAVProxy, and the zenohd
# router from crates.io (built once, ~20 min on 2 cores, then kept in .cache/).
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-onnxruntime.sh
./scripts/setup-python-tests.sh
./deploy/install-zenohd.sh > /dev/null
cargo test --workspace --all-targets
