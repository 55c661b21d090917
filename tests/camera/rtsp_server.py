#!/usr/bin/python3
"""An RTSP camera for wildfix's live-camera tests (tests/tests/live_camera.rs): GStreamer's
RTSP server (python3-gi, gir1.2-gst-rtsp-server-1.0; run it with the system /usr/bin/python3)
serving rtsp://127.0.0.1:PORT/cam at the video's own pace.

--video FILE.mp4 streams an H.264 file (played once per client; frame timestamps from the
file); --mjpeg streams a JPEG test pattern instead (a camera the agent cannot decode).
--started FILE: each time a client's stream starts playing, the Unix time of its video time 0
is added there as a line (the last one is what the fake autopilot's --schedule-start reads). Prints "ready" once it
listens.
"""

import argparse
import os
import sys
import time

import gi

gi.require_version("Gst", "1.0")
gi.require_version("GstRtspServer", "1.0")
from gi.repository import GLib, Gst, GstRtspServer  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--video", help="H.264 MP4 file to stream")
    ap.add_argument("--mjpeg", action="store_true", help="stream a JPEG test pattern")
    ap.add_argument("--started", help="file to write each stream's start time into")
    args = ap.parse_args()
    if bool(args.video) == args.mjpeg:
        ap.error("give --video FILE or --mjpeg")

    Gst.init(None)
    if args.video:
        launch = (f'( filesrc location="{args.video}" ! qtdemux ! h264parse '
                  "! rtph264pay name=pay0 pt=96 config-interval=-1 )")
    else:
        launch = ("( videotestsrc is-live=true "
                  "! video/x-raw,format=I420,width=320,height=240,framerate=10/1 "
                  "! jpegenc ! rtpjpegpay name=pay0 pt=26 )")
    factory = GstRtspServer.RTSPMediaFactory()
    factory.set_launch(launch)
    factory.set_shared(False)

    def configured(_factory, media):
        def new_state(media, state):
            if state != Gst.State.PLAYING or not args.started:
                return
            pipeline = media.get_element()
            clock, base = pipeline.get_clock(), pipeline.get_base_time()
            running_ns = clock.get_time() - base if clock and base else 0
            if not 0 <= running_ns < 5e9:
                running_ns = 0  # no base time yet: playing starts now
            # Video time t is shown at running time t: time 0 was running_ns ago.
            start = time.time() - running_ns / 1e9
            try:
                before = open(args.started).read()
            except OSError:
                before = ""
            tmp = args.started + ".tmp"
            with open(tmp, "w") as f:
                f.write(f"{before}{start:.6f}\n")
            os.replace(tmp, args.started)  # readers never see half a line

        media.connect("new-state", new_state)

    factory.connect("media-configure", configured)
    server = GstRtspServer.RTSPServer()
    server.set_address("127.0.0.1")
    server.set_service(str(args.port))
    server.get_mount_points().add_factory("/cam", factory)
    if server.attach(None) == 0:
        print(f"cannot listen on port {args.port}", file=sys.stderr)
        return 1
    print("ready", flush=True)
    GLib.MainLoop().run()
    return 0


if __name__ == "__main__":
    sys.exit(main())
