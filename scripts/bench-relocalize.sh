#!/usr/bin/env bash
# Relocalization over Zenoh (issue 10): one drone replays several short simulated flights
# back to back through `edge-server serve` on loopback, at 1 Hz and in lockstep. Each flight
# starts elsewhere on the map: a jump, and where it is beyond the prior's reach the edge's
# track is lost and the frame is searched without a prior. Printed: the share of localizable
# frames fixed, the longest run of lost ones, the flights' first frames, the round trips.
#
#   scripts/bench-relocalize.sh [MAP_CSV [FLIGHTS [FRAMES]]]
#
# Release binaries; the map defaults to the bundled sample map.
set -euo pipefail
cd "$(dirname "$0")/.."
map=${1:-data/sample/map/map.csv}
flights=${2:-6}
frames=${3:-10}
./scripts/setup-onnxruntime.sh >/dev/null
cargo build --release -q -p edge-server --bin edge-server -p drone-agent --bin drone-agent
bin=target/release
work=$(mktemp -d /tmp/wildfix-relocalize.XXXXXX)
trap 'kill $(jobs -p) 2>/dev/null || true; rm -rf "$work"' EXIT

# The flights, one folder each, then one metadata file listing them all in turn.
mkdir -p "$work/all"
for i in $(seq 1 "$flights"); do
  "$bin/edge-server" simulate --map "$map" --out "$work/f$i" --count "$frames" --seed "$i" --track >/dev/null
  for f in "$work/f$i"/*.jpg; do cp "$f" "$work/all/f${i}_$(basename "$f")"; done
done
python3 - "$work" "$flights" <<'EOF'
import csv, sys
work, flights = sys.argv[1], int(sys.argv[2])
rows, header = [], None
for i in range(1, flights + 1):
    with open(f"{work}/f{i}/photo_metadata.csv") as f:
        r = csv.DictReader(f)
        header = r.fieldnames
        for row in r:
            row["Filename"] = f"f{i}_{row['Filename']}"
            row["Timestamp_s"] = ""  # the replay's own clock, flights back to back
            rows.append(row)
with open(f"{work}/all/photo_metadata.csv", "w", newline="") as f:
    w = csv.DictWriter(f, header)
    w.writeheader()
    w.writerows(rows)
EOF

"$bin/edge-server" build-map --map "$map" --out "$work/map.wfx" >/dev/null 2>&1
port=$(python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1",0)); print(s.getsockname()[1])')
"$bin/edge-server" serve --map "$work/map.wfx" --listen "tcp/127.0.0.1:$port" --worker-id reloc >"$work/serve.log" 2>&1 &
# Ready once it says it serves (the map cache and the ONNX session are loaded first).
for _ in $(seq 1 120); do
  grep -q "serving wildfix/uav" "$work/serve.log" && break
  sleep 0.5
done
grep -q "serving wildfix/uav" "$work/serve.log" || { cat "$work/serve.log"; echo "serve did not start" >&2; exit 1; }

for rate in 1 0; do
  "$bin/drone-agent" replay --id reloc --photos "$work/all/photo_metadata.csv" \
    --connect "tcp/127.0.0.1:$port" --rate "$rate" --out "$work/fixes-$rate.csv" >/dev/null 2>&1
  python3 - "$work/all/photo_metadata.csv" "$work/fixes-$rate.csv" "$rate" "$frames" <<'EOF'
import csv, sys
meta, fixes, rate, frames = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
localizable = {r["Filename"]: r["Localizable"] == "true" for r in csv.DictReader(open(meta))}
rows = list(csv.DictReader(open(fixes)))
fixed = lambda r: r["Matched"] == "true" and r["Meters_Error"] not in ("", None) and float(r["Meters_Error"]) < 50
wrong = sum(1 for r in rows if r["Matched"] == "true" and r["Meters_Error"] and float(r["Meters_Error"]) >= 50)
judged = [r for r in rows if localizable.get(r["Filename"])]
ok = sum(1 for r in judged if fixed(r))
run = longest = 0
for r in judged:
    run = 0 if fixed(r) else run + 1
    longest = max(longest, run)
firsts = [r for r in rows if r["Filename"].endswith("sim_0000.jpg") and localizable.get(r["Filename"])]
lat = sorted(float(r["Latency_ms"]) for r in rows if r["Latency_ms"])
pct = lambda p: lat[min(len(lat) - 1, int(round(p / 100 * (len(lat) - 1))))] if lat else float("nan")
reasons = {}
for r in judged:
    if not fixed(r):
        reasons[r["Reason"] or "fix >= 50 m"] = reasons.get(r["Reason"] or "fix >= 50 m", 0) + 1
mode = "lockstep" if rate == "0" else f"--rate {rate}"
print(f"{mode}: {ok}/{len(judged)} localizable frames fixed ({100 * ok / max(1, len(judged)):.0f}%), "
      f"wrong {wrong}, longest run of lost localizable frames {longest}, "
      f"first frames of the flights fixed {sum(fixed(r) for r in firsts)}/{len(firsts)}, "
      f"round trip p50 {pct(50):.0f} / p95 {pct(95):.0f} ms; lost: {reasons or 'none'}")
EOF
done
