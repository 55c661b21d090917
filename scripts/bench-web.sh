#!/usr/bin/env bash
# The operator view (`edge-server web`) following an 8-drone load run: its peak memory and CPU,
# what it counted against the run's own summary, the events pushed to one page, the tile and
# API latency (docs/BENCHMARKS.md, "Operator's view"). Builds the binaries as `cargo test`
# does (dev profile, dependencies optimised). Needs curl.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build -q -p edge-server --bin edge-server -p tests --bin loadtest
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
EP=tcp/127.0.0.1:17447
target/debug/edge-server web --mode client --connect $EP --listen 127.0.0.1:8090 --map data/sample/map/map.csv 2>"$work/web.err" &
WEB=$!
sleep 2
curl -sN localhost:8090/api/events > "$work/events.txt" &
SSE=$!
target/debug/loadtest --drones 8 --workers 2 --rate 1 --seconds 30 --router $EP --work-dir "$work" > "$work/lt.out" &
LT=$!
peak=0
while kill -0 $LT 2>/dev/null; do
  rss=$(awk '/VmRSS/{print $2}' /proc/$WEB/status); [ "$rss" -gt "$peak" ] && peak=$rss
  sleep 1
done
echo "web peak RSS: $((peak/1024)) MB"
echo "web CPU (user+sys ticks): $(awk '{print $14+$15}' /proc/$WEB/stat) (100/s)"
tail -1 "$work/lt.out" | python3 -c "import json,sys; r=json.load(sys.stdin); print({k:r[k] for k in ['frames_sent','fixes','no_fix','edge_dropped','link_no_fix']})"
echo "SSE events: $(grep -c '^event: fix' "$work/events.txt") fix, $(grep -c '^event: nofix' "$work/events.txt") nofix, $(grep -c '^event: panel' "$work/events.txt") panel"
curl -s localhost:8090/metrics | grep -E '^wildfix_(fixes|frames)_total' | awk '{s[$1 ~ /fixes/ ? "fixes" : "frames"]+=$2} END {for (k in s) print "metrics " k ": " s[k]}'
# 60 distinct tiles at zooms 17-19 over the map (5 x 4 each), one after another
python3 - <<'PY'
import math, time, urllib.request
lat, lon = 60.4024, 22.4659
t = []
for z in (17, 18, 19):
    n = 2 ** z
    x0 = int((lon + 180) / 360 * n); r = math.radians(lat)
    y0 = int((1 - math.log(math.tan(r) + 1 / math.cos(r)) / math.pi) / 2 * n)
    for dx in range(-2, 3):
        for dy in range(-2, 2):
            s = time.perf_counter()
            try: urllib.request.urlopen(f"http://127.0.0.1:8090/tiles/{z}/{x0+dx}/{y0+dy}.png").read()
            except Exception: pass
            t.append((time.perf_counter() - s) * 1000)
t.sort()
print(f"tiles: {len(t)} requests, p50 {t[len(t)//2]:.1f} ms, p95 {t[int(len(t)*0.95)]:.1f} ms")
for path in ("/api/fleet.geojson", "/metrics"):
    s = time.perf_counter(); b = urllib.request.urlopen("http://127.0.0.1:8090" + path).read()
    print(f"{path}: {len(b)} bytes in {(time.perf_counter()-s)*1000:.1f} ms")
PY
kill $SSE; kill -TERM $WEB; wait $WEB; echo "web exit $?"
