#!/usr/bin/env bash
# Builds the edge-server container image without any registry:
#   1. a Debian bookworm minbase root filesystem with debootstrap (cached in .cache/),
#      imported as the local base image wildfix-base:bookworm;
#   2. wildfix-edge:latest from deploy/Containerfile on top of it (--pull=never), with the
#      host-built release edge-server, ONNX Runtime and the models inside.
#
#   deploy/build-image.sh                  # build what is missing
#   WILDFIX_IMAGE=wildfix-edge:dev deploy/build-image.sh
#   REBUILD_BASE=1 deploy/build-image.sh   # re-import the base image (keeps the rootfs)
#   WILDFIX_EDGE_BIN=path/to/edge-server deploy/build-image.sh   # no cargo build
#
# Needs root (or rootless podman with subuids), podman, runc, debootstrap:
#   apt-get install -y podman runc debootstrap
# The edge-server binary is built on this host: the base is bookworm, so a binary built on a
# bookworm host (glibc 2.36) runs inside. See docs/DEPLOY.md for the multi-stage variant.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
export CONTAINERS_CONF="${CONTAINERS_CONF:-$here/deploy/containers.conf}"

image="${WILDFIX_IMAGE:-wildfix-edge:latest}"
base="${WILDFIX_BASE_IMAGE:-wildfix-base:bookworm}"
suite="${DEBIAN_SUITE:-bookworm}"
mirror="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
rootfs="${WILDFIX_ROOTFS:-$here/.cache/rootfs-$suite}"
ort_dir="${WILDFIX_CACHE:-$here/.cache}/onnxruntime"
ctx="$here/.cache/image-context"

log() { echo "build-image: $*" >&2; }
now() { date +%s; }
t0=$(now)

for tool in podman debootstrap; do
    command -v "$tool" >/dev/null || { log "$tool missing (apt-get install -y podman runc debootstrap)"; exit 1; }
done

# 1. Base image.
if [ -n "${REBUILD_BASE:-}" ]; then podman rmi -f "$base" >/dev/null 2>&1 || true; fi
if podman image exists "$base"; then
    log "base image $base exists"
else
    if [ ! -f "$rootfs/.wildfix-complete" ]; then
        log "debootstrap --variant=minbase $suite into $rootfs (~2 min)"
        rm -rf "$rootfs"
        debootstrap --variant=minbase "$suite" "$rootfs" "$mirror"
        # Smaller image: no apt lists, caches, docs or man pages.
        rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/* \
               "$rootfs"/usr/share/doc/* "$rootfs"/usr/share/man/* "$rootfs"/usr/share/locale/*
        touch "$rootfs/.wildfix-complete"
    else
        log "reusing rootfs $rootfs"
    fi
    log "importing $rootfs as $base"
    tar --exclude=./.wildfix-complete -C "$rootfs" -c . | podman import \
        --change 'CMD ["/bin/bash"]' - "$base" >/dev/null
fi
t1=$(now)

# 2. The host-built binary (WILDFIX_EDGE_BIN=path uses a given binary and skips cargo).
bin="${WILDFIX_EDGE_BIN:-}"
if [ -z "$bin" ]; then
    log "cargo build --release -p edge-server --bin edge-server"
    cargo build --release -p edge-server --bin edge-server
    bin="${CARGO_TARGET_DIR:-$here/target}/release/edge-server"
fi
[ -x "$bin" ] || { log "no $bin"; exit 1; }
ort_lib="$(ls "$ort_dir"/libonnxruntime.so* 2>/dev/null | head -n1 || true)"
if [ -z "$ort_lib" ]; then
    log "no ONNX Runtime in $ort_dir; running scripts/setup-onnxruntime.sh"
    scripts/setup-onnxruntime.sh
    ort_lib="$(ls "$ort_dir"/libonnxruntime.so* | head -n1)"
fi

# Build context: only what the image needs (the repo has target/ and .cache/ in it).
rm -rf "$ctx"
mkdir -p "$ctx/bin" "$ctx/lib" "$ctx/licenses"
cp "$bin" "$ctx/bin/edge-server"
strip --strip-debug "$ctx/bin/edge-server" 2>/dev/null || true
cp "$ort_lib" "$ctx/lib/"
cp -r models "$ctx/models"
rm -rf "$ctx/models/reference"        # test references, not needed at runtime
cp deploy/edge-server.json5 "$ctx/edge-server.json5"
cp models/LICENSE-*.txt data/sample/LICENSE-wildnav.txt "$ctx/licenses/"
[ -f LICENSE ] && cp LICENSE "$ctx/licenses/LICENSE-wildfix.txt"
# ONNX Runtime's licence and third-party notices, from the wheel the library came from.
wheel="$(ls "$ort_dir"/onnxruntime*.whl 2>/dev/null | head -n1 || true)"
if [ -n "$wheel" ]; then
    python3 - "$wheel" "$ctx/licenses/onnxruntime" <<'PY'
import os, sys, zipfile
wheel, dest = sys.argv[1:]
os.makedirs(dest, exist_ok=True)
with zipfile.ZipFile(wheel) as z:
    for name in z.namelist():
        base = os.path.basename(name)
        if base.startswith(("LICENSE", "ThirdPartyNotices")) and "/" in name:
            with z.open(name) as src, open(os.path.join(dest, base), "wb") as dst:
                dst.write(src.read())
PY
else
    log "warning: no onnxruntime wheel in $ort_dir; ONNX Runtime notices not included"
fi
cp deploy/Containerfile "$ctx/Containerfile"

old_id="$(podman image inspect "$image" --format '{{.Id}}' 2>/dev/null || true)"
log "podman build -t $image (FROM $base, --pull=never)"
podman build --pull=never --layers=false \
    --build-arg BASE="$base" \
    --build-arg ORT_LIB="$(basename "$ort_lib")" \
    -t "$image" -f "$ctx/Containerfile" "$ctx"
t2=$(now)
# The previous build of this tag is now dangling; drop it (kept if a container uses it).
new_id="$(podman image inspect "$image" --format '{{.Id}}')"
if [ -n "$old_id" ] && [ "$old_id" != "$new_id" ]; then
    podman rmi "$old_id" >/dev/null 2>&1 || true
fi

size="$(podman image inspect "$image" --format '{{.Size}}')"
log "built $image: $((size / 1024 / 1024)) MiB; base $((t1 - t0)) s, image $((t2 - t1)) s"
echo "$image"
