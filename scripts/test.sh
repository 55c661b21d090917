#!/usr/bin/env bash
# Runs every test of the workspace. Installs what the tests need first (ONNX Runtime from the
# PyPI wheel into .cache/), so a fresh machine needs nothing else.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup-onnxruntime.sh
cargo test --workspace --all-targets
