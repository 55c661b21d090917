#!/usr/bin/env python3
"""A fake flight controller for wildfix's MAVLink tests (tests/tests/mavlink.rs).

Speaks MAVLink through pymavlink like a PX4 or ArduPilot copter would: HEARTBEAT (1 Hz),
ATTITUDE, GLOBAL_POSITION_INT, ALTITUDE and LOCAL_POSITION_NED (10 Hz) and optionally
GIMBAL_DEVICE_ATTITUDE_STATUS. Once armed (--armed: the pilot armed it) it follows
SET_POSITION_TARGET_LOCAL_NED in OFFBOARD/GUIDED with simple kinematics, climbs on
MAV_CMD_NAV_TAKEOFF (ArduPilot), descends and disarms in LAND, stops in hold modes. Every
received message is recorded as one JSON line: {"t": seconds since start, "wall": Unix time,
"type": ..., fields}.
--jump-at S --jump-m D moves the reported position D metres east at once after S seconds
armed, to trip the agent's safety relay; --mute-position-at S stops LOCAL_POSITION_NED.
--schedule FILE flies a recorded attitude and height instead of --yaw/--rel-alt: a JSON list of
{"t": video seconds, "roll", "pitch", "yaw": vehicle degrees, "rel_alt": m}, each held until
the next, timed against a camera's video: the last line of --schedule-start FILE is the Unix
time of video time 0 (re-read as it grows: a restarted stream), --schedule-lag S sends each sample S
seconds after its video time.
"""

import argparse
import json
import math
import os
import sys
import time

# MAVLink 2: GIMBAL_DEVICE_ATTITUDE_STATUS (id 285) does not fit in MAVLink 1.
os.environ["MAVLINK20"] = "1"
from pymavlink import mavutil  # noqa: E402

PX4_OFFBOARD = 6 << 16
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
PX4_POSCTL = 3 << 16
AP_GUIDED, AP_LOITER, AP_LAND, AP_BRAKE, AP_STABILIZE = 4, 5, 9, 17, 0


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--listen", help="udpin:HOST:PORT")
    ap.add_argument("--connect", help="udpout:HOST:PORT")
    ap.add_argument("--autopilot", choices=["px4", "ardupilot"], default="px4")
    ap.add_argument("--armed", action="store_true", help="start armed (the pilot armed it)")
    ap.add_argument("--gimbal", action="store_true", help="send GIMBAL_DEVICE_ATTITUDE_STATUS")
    ap.add_argument("--record", required=True, help="JSON-lines file of received messages")
    ap.add_argument("--duration", type=float, default=30.0, help="exit after this many seconds")
    ap.add_argument("--speed", type=float, default=1.5, help="max speed, m/s")
    ap.add_argument("--jump-at", type=float, help="seconds after arming to jump")
    ap.add_argument("--jump-m", type=float, default=2.0)
    ap.add_argument("--mute-position-at", type=float,
                    help="seconds after arming to stop sending LOCAL_POSITION_NED")
    ap.add_argument("--lat", type=float, default=47.3977)
    ap.add_argument("--lon", type=float, default=8.5456)
    ap.add_argument("--rel-alt", type=float, default=0.0, help="height above home, m")
    ap.add_argument("--yaw", type=float, default=30.0, help="vehicle heading, degrees")
    ap.add_argument("--schedule", help="JSON list of timed attitude and height samples")
    ap.add_argument("--schedule-start", help="file with the Unix time of the schedule's time 0")
    ap.add_argument("--schedule-lag", type=float, default=0.0, help="seconds")
    args = ap.parse_args()
    schedule = json.load(open(args.schedule)) if args.schedule else None
    video_start = None

    address = args.listen or args.connect
    master = mavutil.mavlink_connection(
        address, source_system=1, source_component=1, dialect="ardupilotmega"
    )
    px4 = args.autopilot == "px4"
    autopilot = (
        mavutil.mavlink.MAV_AUTOPILOT_PX4 if px4 else mavutil.mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    )
    modes = {
        "external": PX4_OFFBOARD if px4 else AP_GUIDED,
        "land": PX4_LAND if px4 else AP_LAND,
        "hold": (PX4_LOITER,) if px4 else (AP_BRAKE, AP_LOITER),
    }
    mode = PX4_POSCTL if px4 else AP_STABILIZE
    armed = args.armed
    armed_at = time.monotonic() if armed else None
    pos = [0.0, 0.0, -args.rel_alt]  # local NED
    target = None
    jumped = False

    record = open(args.record, "w", buffering=1)
    start = time.monotonic()
    last = start
    next_hb = next_fast = start
    print("ready", flush=True)
    while time.monotonic() - start < args.duration:
        now = time.monotonic()
        dt, last = now - last, now
        while True:
            msg = master.recv_match(blocking=False)
            if msg is None:
                break
            kind = msg.get_type()
            if kind == "BAD_DATA":
                continue
            fields = msg.to_dict()
            fields.pop("mavpackettype", None)
            if "type" in fields:  # HEARTBEAT's MAV_TYPE would shadow the message type
                fields["mav_type"] = fields.pop("type")
            record.write(
                json.dumps({"t": now - start, "wall": time.time(), "type": kind, **fields}) + "\n"
            )
            if kind == "COMMAND_LONG":
                result = mavutil.mavlink.MAV_RESULT_ACCEPTED
                if msg.command == mavutil.mavlink.MAV_CMD_DO_SET_MODE:
                    mode = int(msg.param2) << 16 | int(msg.param3) << 24 if px4 else int(msg.param2)
                    if px4 and mode == PX4_OFFBOARD and target is None:
                        result = mavutil.mavlink.MAV_RESULT_DENIED  # no setpoint stream yet
                        mode = PX4_POSCTL
                elif msg.command == mavutil.mavlink.MAV_CMD_NAV_TAKEOFF:
                    if not px4 and mode == AP_GUIDED and armed:
                        target = [pos[0], pos[1], -msg.param7]
                    else:
                        result = mavutil.mavlink.MAV_RESULT_DENIED
                elif msg.command == mavutil.mavlink.MAV_CMD_COMPONENT_ARM_DISARM:
                    result = mavutil.mavlink.MAV_RESULT_DENIED  # arming is the pilot's
                master.mav.command_ack_send(msg.command, result)
            elif kind == "SET_POSITION_TARGET_LOCAL_NED":
                # PX4 needs the stream before offboard; both follow it only in their mode.
                if px4 and target is None:
                    target = list(pos)
                if mode == modes["external"]:
                    target = [msg.x, msg.y, msg.z]

        if armed:
            if mode == modes["land"]:
                target = [pos[0], pos[1], 0.0]
                if pos[2] >= -0.01:
                    armed = False
            elif mode in modes["hold"]:
                target = list(pos)
            if target is not None and armed:
                d = [t - p for t, p in zip(target, pos)]
                dist = math.sqrt(sum(x * x for x in d))
                step = min(dist, args.speed * dt)
                if dist > 1e-9:
                    pos = [p + x / dist * step for p, x in zip(pos, d)]
            if args.jump_at is not None and not jumped and now - armed_at >= args.jump_at:
                pos[1] += args.jump_m
                target = list(pos)
                jumped = True

        if now >= next_hb:
            next_hb += 1.0
            base = mavutil.mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if armed:
                base |= mavutil.mavlink.MAV_MODE_FLAG_SAFETY_ARMED
            master.mav.heartbeat_send(
                mavutil.mavlink.MAV_TYPE_QUADROTOR, autopilot, base, mode,
                mavutil.mavlink.MAV_STATE_ACTIVE,
            )
        if now >= next_fast:
            next_fast += 0.1
            boot_ms = int((now - start) * 1000)
            roll, pitch, yaw = 0.02, -0.03, math.radians(args.yaw)
            if schedule:
                try:
                    video_start = float(open(args.schedule_start).read().split()[-1])
                except (OSError, ValueError, IndexError):
                    pass  # not playing yet: the first sample
                t = time.time() - video_start - args.schedule_lag if video_start else 0.0
                sample = schedule[0]
                for row in schedule:
                    if row["t"] <= t:
                        sample = row
                roll, pitch, yaw = (math.radians(sample[k]) for k in ("roll", "pitch", "yaw"))
                pos[2] = -sample["rel_alt"]
            master.mav.attitude_send(boot_ms, roll, pitch, yaw, 0, 0, 0)
            lat = args.lat + pos[0] / 111_320.0
            lon = args.lon + pos[1] / (111_320.0 * math.cos(math.radians(args.lat)))
            rel = -pos[2]
            master.mav.global_position_int_send(
                boot_ms, int(lat * 1e7), int(lon * 1e7), int((400 + rel) * 1000),
                int(rel * 1000), 0, 0, 0, 3000,
            )
            master.mav.altitude_send(int((now - start) * 1e6), 400 + rel, 400 + rel, rel, rel,
                                     float("nan"), float("nan"))
            muted = (args.mute_position_at is not None and armed_at is not None
                     and now - armed_at >= args.mute_position_at)
            if not muted:
                master.mav.local_position_ned_send(boot_ms, pos[0], pos[1], pos[2], 0, 0, 0)
            if args.gimbal:
                half = math.radians(-89.0) / 2.0
                master.mav.gimbal_device_attitude_status_send(
                    0, 0, boot_ms, mavutil.mavlink.GIMBAL_DEVICE_FLAGS_YAW_IN_VEHICLE_FRAME,
                    [math.cos(half), 0.0, math.sin(half), 0.0], 0, 0, 0, 0,
                )
        time.sleep(0.001)  # receive times within ~1 ms
    record.close()


if __name__ == "__main__":
    sys.exit(main())
