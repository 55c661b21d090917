#!/usr/bin/env bash
# The live-camera figures (docs/BENCHMARKS.md, "Live camera"): the real binaries and peers of
# tests/tests/live_camera.rs. GStreamer's RTSP server streams the H.264 video of a simulated
# flight over the sample map (each photo held 1 s), the fake autopilot flies that flight's
# attitude and height 0.4 s behind the video, `edge-server serve` localizes, and
# `drone-agent fly --camera rtsp://...` flies for SECONDS (default 25) at RATE Hz (default
# 0.75: captures at every phase of a photo). Prints frames sent and fixed, the agent's
# summary (the round trip p50 / p95 is its latency) and the capture-time check: the photo
# each fix landed on bounds how far each frame's capture time is from when the video showed
# it. (The attitude at each capture time is asserted by the test, which sees what each frame
# was sent with; the CSV does not hold it.) Builds the binaries as `cargo test` does (dev
# profile, dependencies optimised). Needs scripts/setup-system-tests.sh (GStreamer, ffmpeg)
# and scripts/setup-python-tests.sh (pymavlink).
# Usage: scripts/bench-live-camera.sh [SECONDS [RATE]]
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_FLOWN=${1:-25}
RATE=${2:-0.75}
PHOTOS=12
HOLD_S=1
LAG_S=0.4
cargo build -q --workspace --bin edge-server --bin drone-agent
./scripts/setup-onnxruntime.sh > /dev/null
work=$(mktemp -d)
pids=()
trap 'for p in "${pids[@]}"; do kill "$p" 2>/dev/null || true; done; wait; rm -rf "$work"' EXIT
free_port() { python3 -c 'import socket; s=socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
# Waits for a line matching $2 in the file $1.
wait_for() { for _ in $(seq 600); do grep -q "$2" "$1" 2>/dev/null && return; sleep 0.1; done; echo "no '$2' in $1" >&2; exit 1; }

# The flight: every photo over the map, small reporting errors (as the test's).
echo '{ out_of_map_fraction: 0.0, altitude_error_frac: 0.03, altitude_jitter_m: 2.0,
        pitch_jitter_deg: 0.5, roll_jitter_deg: 0.5 }' > "$work/sim.json5"
target/debug/edge-server simulate --map data/sample/map/map.csv --out "$work/sim" \
    --count $PHOTOS --seed 14 --track --config "$work/sim.json5" > /dev/null
ffmpeg -hide_banner -loglevel error -y -framerate 1/$HOLD_S -i "$work/sim/sim_%04d.jpg" \
    -r 10 -c:v libx264 -profile:v baseline -g 10 -pix_fmt yuv420p "$work/video.mp4"
# A body-fixed nadir camera: vehicle pitch = camera pitch + 90, roll = -camera roll.
python3 - "$work" $HOLD_S <<'PY'
import csv, json, sys
work, hold = sys.argv[1], float(sys.argv[2])
rows = list(csv.DictReader(open(f"{work}/sim/photo_metadata.csv")))
json.dump([{"t": i * hold, "roll": -float(r["Gimball_Roll"]), "pitch": float(r["Gimball_Pitch"]) + 90,
            "yaw": float(r["Gimball_Yaw"]), "rel_alt": float(r["Altitude"])} for i, r in enumerate(rows)],
          open(f"{work}/schedule.json", "w"))
print(rows[0]["Hfov_Deg"], file=open(f"{work}/hfov", "w"))
PY

CAM=$(free_port); MAV=$(python3 -c 'import socket; s=socket.socket(type=socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')
EDGE=tcp/127.0.0.1:$(free_port)
/usr/bin/python3 tests/camera/rtsp_server.py --port "$CAM" --video "$work/video.mp4" \
    --started "$work/started" > "$work/camera.out" & pids+=($!)
.cache/venv-tests/bin/python tests/mavlink/fake_autopilot.py --listen "udpin:127.0.0.1:$MAV" \
    --autopilot px4 --duration 600 --record "$work/fc.jsonl" --schedule "$work/schedule.json" \
    --schedule-start "$work/started" --schedule-lag $LAG_S > "$work/fc.out" & pids+=($!)
target/debug/edge-server serve --map data/sample/map/map.csv --listen "$EDGE" \
    --stale-after-ms 10000 > "$work/edge.out" 2> "$work/edge.err" & pids+=($!)
wait_for "$work/camera.out" ready
wait_for "$work/fc.out" ready
wait_for "$work/edge.out" serving
target/debug/drone-agent fly --id bench --camera "rtsp://127.0.0.1:$CAM/cam" --connect "$EDGE" \
    --mavlink "udpout:127.0.0.1:$MAV" --rate "$RATE" --hfov-deg "$(cat "$work/hfov")" \
    --duration-s "$SECONDS_FLOWN" --out "$work/fixes.csv" > "$work/agent.out" 2> "$work/agent.err"
echo "drone-agent fly --camera rtsp://... --rate $RATE --duration-s $SECONDS_FLOWN ($PHOTOS photos, ${HOLD_S} s each)"
# The agent's own summary: GPS_INPUT counts, and the round trip as its latency p50 / p95.
grep -v -e '^#' -e '^wrote' "$work/agent.out" || true

python3 - "$work" $HOLD_S $PHOTOS <<'PY'
import csv, datetime, json, math, sys
work, hold, photos = sys.argv[1], float(sys.argv[2]), int(sys.argv[3])
truth = [(float(r["Latitude"]), float(r["Longitude"]))
         for r in csv.DictReader(open(f"{work}/sim/photo_metadata.csv"))]
starts = [float(l) for l in open(f"{work}/started")]
rows = list(csv.DictReader(open(f"{work}/fixes.csv")))
def taken(r):  # the Filename is the capture time
    t = datetime.datetime.strptime(r["Filename"], "%Y-%m-%dT%H-%M-%S.%fZ.jpg")
    return t.replace(tzinfo=datetime.timezone.utc).timestamp()
def metres(a, b):
    dlat, dlon = math.radians(b[0] - a[0]), math.radians(b[1] - a[1])
    return 6371000 * math.hypot(dlat, dlon * math.cos(math.radians(a[0])))
sent = [r for r in rows if float(r["Latency_ms"]) > 0]  # a frame never sent has no round trip
fixes = [r for r in sent if r["Matched"] == "true"]
print(f"rows {len(rows)}, frames sent {len(sent)}, fixes {len(fixes)}, "
      f"sides {sorted(set(r['Side'] for r in rows))}; streams played {len(starts)} "
      "(more than one: the camera's replay after the video's end, reconnected)")
# A fix at photo k says the frame was taken while the video showed k: its stamped capture
# time minus the true one lies in [t - (k+1) hold, t - k hold], t = stamped video time.
lo, hi, wrong = -math.inf, math.inf, 0
for r in fixes:
    p = (float(r["Calculated_Latitude"]), float(r["Calculated_Longitude"]))
    d, k = min((metres(p, q), k) for k, q in enumerate(truth))
    if d > 4:
        wrong += 1
        continue
    c = taken(r)
    t = c - max(s for s in starts if s <= c)
    lo, hi = max(lo, t - (k + 1) * hold), min(hi, t - k * hold)
print(f"capture-time offset (stamped - shown) consistent with every fix: {round(lo*1e3)} .. {round(hi*1e3)} ms "
      f"({len(fixes) - wrong} fixes within 4 m of a photo, {wrong} not)")
gps = [json.loads(l) for l in open(f"{work}/fc.jsonl") if '"GPS_INPUT"' in l]
same = {round(taken(r) * 1e6) for r in fixes} & {round(m["time_usec"]) for m in gps}
print(f"GPS_INPUT to the autopilot: {len(gps)}, stamped with their frame's capture time: {len(same)}")
PY
