#!/usr/bin/env bash
# Install the Zenoh router `zenohd` from crates.io into a root inside the project
# (default .cache/zenohd, so CI caches can keep it). Idempotent: does nothing when the
# requested version is already installed at that root. Prints the binary's path last.
#
#   deploy/install-zenohd.sh                 # zenohd 1.10.2 into .cache/zenohd
#   ZENOHD_VERSION=1.10.2 ZENOHD_ROOT=/opt/zenohd ZENOHD_JOBS=1 deploy/install-zenohd.sh
#   (also ZENOHD_TARGET_DIR, ZENOHD_KEEP_TARGET=1 to keep the build dir for a later version)
#
# Building from source takes ~22 min on a 2-core machine (cargo install -j 1 even longer);
# run it in the background at low priority if others compile:
#   nohup nice -n 19 deploy/install-zenohd.sh > .cache/zenohd-install.log 2>&1 &
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
version="${ZENOHD_VERSION:-1.10.2}"
root="${ZENOHD_ROOT:-$here/.cache/zenohd}"
jobs="${ZENOHD_JOBS:-}"
bin="$root/bin/zenohd"

mkdir -p "$root"
root="$(cd "$root" && pwd)"
bin="$root/bin/zenohd"

installed() {
    [ -x "$bin" ] && cargo install --list --root "$root" 2>/dev/null \
        | grep -q "^zenohd v${version}:"
}

if installed; then
    echo "zenohd $version already installed at $root" >&2
else
    echo "installing zenohd $version into $root (this builds from source, ~20+ min)" >&2
    args=(install "zenohd@${version}" --locked --root "$root")
    [ -n "$jobs" ] && args+=(-j "$jobs")
    # A private target dir keeps this build away from the workspace's target/ (and from a
    # CARGO_TARGET_DIR in the environment); it is ~900 MB, so it is removed afterwards unless
    # ZENOHD_KEEP_TARGET=1.
    target="${ZENOHD_TARGET_DIR:-$here/.cache/zenohd-target}"
    CARGO_TARGET_DIR="$target" cargo "${args[@]}"
    installed || { echo "zenohd $version not found at $root after install" >&2; exit 1; }
    [ -n "${ZENOHD_KEEP_TARGET:-}" ] || rm -rf "$target"
fi
RUST_LOG=error "$bin" --version >&2 || true
echo "$bin"
