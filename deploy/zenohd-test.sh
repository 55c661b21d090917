#!/usr/bin/env bash
# Opt-in check of the committed router config on a real zenohd (not run by scripts/test.sh or
# CI: building zenohd from crates.io takes ~10 min on 2 cores, and the default tests already
# run the same file on the in-process router, which is the same Zenoh router code). It
#   1. installs zenohd into .cache/zenohd (deploy/install-zenohd.sh; once, then kept),
#   2. runs the ignored security test that starts that zenohd with deploy/zenohd-site.json5
#      and checks mutual TLS and access control through it.
#
#   deploy/zenohd-test.sh
#   ZENOHD=/usr/local/bin/zenohd deploy/zenohd-test.sh   # a zenohd you already have
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
./scripts/setup-onnxruntime.sh
if [ -z "${ZENOHD:-}" ]; then
    ZENOHD="$(./deploy/install-zenohd.sh)"
    export ZENOHD
fi
cargo test -p tests --test security -- --ignored zenohd
