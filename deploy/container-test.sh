#!/usr/bin/env bash
# Opt-in end-to-end test of the edge-server container (not run by scripts/test.sh or CI:
# it needs root podman and builds an image). It
#   1. builds the host's release edge-server and drone-agent,
#   2. builds wildfix-edge:latest from that edge-server with deploy/build-image.sh (seconds
#      once the base image exists; REUSE_IMAGE=1 keeps an existing image),
#   3. builds the map cache and a 10-frame simulated flight on the host,
#   4. runs the container with the map cache mounted read-only at /map (read-only root fs,
#      host network, the server listening on tcp/127.0.0.1:$PORT) and waits until it serves,
#   5. replays the two real sample photos and the simulated flight from the host's
#      drone-agent through it,
#   6. checks every row, prints a summary and stops the container (also on failure).
# Exits non-zero when a check fails.
#
#   deploy/container-test.sh
#   PORT=7461 NET=publish deploy/container-test.sh     # -p 127.0.0.1:PORT:7447 instead of host network
#   SKIP_CARGO=1 deploy/container-test.sh              # use the binaries already in target/release
#   EDGE_BIN=... AGENT_BIN=... SKIP_CARGO=1 deploy/container-test.sh   # given host binaries
#   PODMAN_ARGS="--cpus 2 --memory 2g" deploy/container-test.sh       # extra podman run options
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$here"
export CONTAINERS_CONF="${CONTAINERS_CONF:-$here/deploy/containers.conf}"

image="${WILDFIX_IMAGE:-wildfix-edge:latest}"
port="${PORT:-7461}"
net="${NET:-host}"
out="${OUT_DIR:-$here/out/container}"
name="wildfix-edge-test-$$"
target="${CARGO_TARGET_DIR:-$here/target}/release"
edge_bin="${EDGE_BIN:-$target/edge-server}"
agent_bin="${AGENT_BIN:-$target/drone-agent}"
serve_timeout_s="${SERVE_TIMEOUT_S:-120}"
# The host's edge-server (build-map, simulate) finds ONNX Runtime and the models here.
if [ -z "${ORT_DYLIB_PATH:-}" ]; then
    ORT_DYLIB_PATH="$(ls "${WILDFIX_CACHE:-$here/.cache}"/onnxruntime/libonnxruntime.so* 2>/dev/null | head -n1 || true)"
fi
export ORT_DYLIB_PATH WILDFIX_MODELS="${WILDFIX_MODELS:-$here/models}"

log() { echo "container-test: $*" >&2; }
ms_now() { date +%s%3N; }

# 1. Host binaries.
if [ -z "${SKIP_CARGO:-}" ]; then
    log "cargo build --release -p edge-server --bin edge-server -p drone-agent --bin drone-agent"
    cargo build --release -p edge-server --bin edge-server -p drone-agent --bin drone-agent
fi
for b in "$edge_bin" "$agent_bin"; do [ -x "$b" ] || { log "missing $b"; exit 1; }; done

# 2. Image, from the same edge-server the host's agent was built with (the wire protocol
#    version must match), unless REUSE_IMAGE=1 and it exists. The base image is cached, so
#    this step takes seconds.
t=$(ms_now)
if [ -n "${REUSE_IMAGE:-}" ] && podman image exists "$image"; then
    log "reusing image $image"
else
    log "building $image with $edge_bin"
    WILDFIX_IMAGE="$image" WILDFIX_EDGE_BIN="$edge_bin" deploy/build-image.sh
fi
image_build_s=$(( ($(ms_now) - t) / 1000 ))
image_mib=$(( $(podman image inspect "$image" --format '{{.Size}}') / 1024 / 1024 ))

# 3. Map cache and simulated flight, on the host.
mkdir -p "$out/map"
rm -f "$out"/fixes*.csv
log "edge-server build-map (host) -> $out/map/map.wfx"
"$edge_bin" build-map --map data/sample/map/map.csv --out "$out/map/map.wfx" >/dev/null
rm -rf "$out/sim"
"$edge_bin" simulate --map data/sample/map/map.csv --out "$out/sim" --count 10 --track >/dev/null

# 4. The container.
# shellcheck disable=SC2317  # called through the EXIT trap
cleanup() {
    if podman container exists "$name" 2>/dev/null; then
        local t
        t=$(ms_now)
        podman stop -t 10 "$name" >/dev/null 2>&1 || true
        log "stopped the container in $(( $(ms_now) - t )) ms (SIGTERM, frames in flight answered)"
        podman logs "$name" > "$out/container.log" 2>&1 || true
        podman rm -f "$name" >/dev/null 2>&1 || true
    fi
}
trap cleanup EXIT

case "$net" in
    host)    net_args=(--network host); listen="tcp/127.0.0.1:$port" ;;
    publish) net_args=(-p "127.0.0.1:$port:7447"); listen="tcp/0.0.0.0:7447" ;;
    *) log "NET must be host or publish"; exit 2 ;;
esac
log "podman run $image (map volume $out/map:/map:ro, $net network, listen $listen)"
t_start=$(ms_now)
# shellcheck disable=SC2086  # PODMAN_ARGS: extra `podman run` options, split on spaces
podman run -d --name "$name" "${net_args[@]}" --read-only ${PODMAN_ARGS:-} \
    -v "$out/map:/map:ro" "$image" --listen "$listen" >/dev/null
serving=""
while [ $(( ($(ms_now) - t_start) / 1000 )) -lt "$serve_timeout_s" ]; do
    if podman logs "$name" 2>/dev/null | grep -q "serving wildfix/uav"; then serving=1; break; fi
    if [ "$(podman inspect "$name" --format '{{.State.Running}}' 2>/dev/null)" != "true" ]; then
        podman logs "$name" >&2 || true; log "container exited before serving"; exit 1
    fi
    sleep 0.2
done
[ -n "$serving" ] || { podman logs "$name" >&2; log "not serving after ${serve_timeout_s} s"; exit 1; }
start_ms=$(( $(ms_now) - t_start ))
log "serving after $start_ms ms: $(podman logs "$name" 2>/dev/null | grep 'serving wildfix/uav')"

# 5. Drone agent on the host.
connect="tcp/127.0.0.1:$port"
replay() {  # id photos out
    "$agent_bin" replay --id "$1" --photos "$2" --connect "$connect" --rate 0 \
        --timeout-ms "${FRAME_TIMEOUT_MS:-10000}" --out "$3"
}
mkdir -p "$out"
replay c1 data/sample/real/photo_metadata.csv "$out/fixes.csv"
replay c2 "$out/sim/photo_metadata.csv" "$out/fixes-sim.csv"
podman stats --no-stream --format '{{.MemUsage}}' "$name" > "$out/mem.txt" 2>/dev/null || true

# 6. Checks.
status=0
python3 - "$out/fixes.csv" data/sample/real/photo_metadata.csv 1.0 \
          "$out/fixes-sim.csv" "$out/sim/photo_metadata.csv" 0.7 <<'PY' || status=$?
import csv, statistics, sys
LINK = ("dropped", "timeout", "edge unavailable", "rejected")
ok = True
args = sys.argv[1:]
for fixes, meta, min_share in zip(args[0::3], args[1::3], map(float, args[2::3])):
    rows = list(csv.DictReader(open(fixes)))
    n_meta = sum(1 for _ in csv.DictReader(open(meta)))
    fixed = [r for r in rows if r["Matched"] == "true"]
    link = [r for r in rows if r["Matched"] != "true" and r["Reason"].startswith(LINK)]
    errs = [float(r["Meters_Error"]) for r in fixed if r["Meters_Error"]]
    wrong = [e for e in errs if e >= 50]
    lat = sorted(float(r["Latency_ms"]) for r in rows if r["Latency_ms"])
    print(f"{fixes}: {len(rows)}/{n_meta} rows, {len(fixed)} fixes, {len(link)} link failures, "
          f"MAE {statistics.mean(errs) if errs else float('nan'):.2f} m, max {max(errs, default=float('nan')):.2f} m, "
          f"wrong (>=50 m) {len(wrong)}, rtt median {statistics.median(lat) if lat else float('nan'):.0f} ms / max {lat[-1] if lat else float('nan'):.0f} ms")
    for r in rows:
        if r["Matched"] != "true":
            print(f"  no fix {r['Filename']}: {r['Reason']}")
    problems = []
    if len(rows) != n_meta: problems.append("not one row per frame")
    if link: problems.append("frames not answered by the edge")
    if len(fixed) < min_share * n_meta: problems.append(f"fewer than {min_share:.0%} fixes")
    if wrong: problems.append("wrong fixes")
    if errs and statistics.mean(errs) > 20: problems.append("MAE above 20 m")
    for pr in problems:
        print(f"  FAIL: {pr}"); ok = False
sys.exit(0 if ok else 1)
PY
log "image $image ${image_mib} MiB (image step ${image_build_s} s), start-to-serving ${start_ms} ms, memory $(cat "$out/mem.txt" 2>/dev/null)"
if [ "$status" -eq 0 ]; then log "PASS"; else log "FAIL"; fi
exit "$status"
