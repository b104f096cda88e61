#!/usr/bin/env python3
"""What a network camera costs the daemon, against the same footage read from a file; and the decoder's own latency.

    python tools/network_camera_check.py [--seconds 20] [--outage 8] [--clip VIDEO] [--reencode]
    python tools/network_camera_check.py latency [--seconds 12] [--fps 30]

The first runs `appliance serve` on loopback twice, one after the other: (a) on the clip as a file (paced, looped),
(b) on the clip sent by ffmpeg in real time as H.264 in MPEG-TS over UDP (the clip's own H.264, copied: the sender
costs next to nothing; ``--reencode``: x264 with a 1 s keyframe interval, as a camera's live encoder). For each it
prints the time from start to the first track, the capture->publish latency (/stats latency_ms_p50/p95), processed
fps and the daemon's CPU (all its threads, /proc/PID/stat) in % of one core. Then it stops the sender for
``--outage`` seconds (longer than the stream's read timeout, so the source is lost) and starts it again: the time the
daemon took to see the loss, to reconnect and to track again.

``latency`` measures what the decoding adds, which /stats cannot see (its clock starts when a frame is decoded):
frames stamped with the monotonic clock are encoded by ffmpeg (x264 ultrafast, zerolatency) and sent over UDP, or
SRT (through the ffmpeg relay), to camera.stream.StreamSource, which reads the stamp back from each decoded frame:
one decoder thread (what the appliance uses) against OpenCV's default of one per core.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from appliance.devkit import Daemon, cpu_seconds, ffmpeg_binary, free_udp_port, http_get_json, stats_delta, stop_process, wait_until
from appliance.resources import default_media


class ClipSender:
    """ffmpeg playing the clip in real time, looped, as H.264 in MPEG-TS to a UDP port."""

    def __init__(self, clip: Path, port: int, reencode: bool):
        codec = (
            ["-c:v", "libx264", "-preset", "veryfast", "-tune", "zerolatency", "-g", "30", "-b:v", "4M"] if reencode else ["-c:v", "copy"]
        )
        self.cmd = [
            ffmpeg_binary(install=True),
            "-hide_banner",
            "-loglevel",
            "error",
            "-nostdin",
            "-re",
            "-stream_loop",
            "-1",
            "-i",
            str(clip),
        ]
        self.cmd += ["-map", "0:v:0", *codec, "-f", "mpegts", f"udp://127.0.0.1:{port}?pkt_size=1316"]
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(self.cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc, 5.0)
            self.proc = None


def tracks(port: int) -> int:
    try:
        return len(http_get_json(port, "/tracks")["tracks"])
    except (OSError, ValueError, KeyError):
        return 0


def measure(label: str, source: str, seconds: float, log: Path, outage: tuple[ClipSender, float] | None = None) -> dict:
    """One daemon on ``source``: the time to its first track, then ``seconds`` of figures; then the outage, if any."""
    t0 = time.monotonic()
    daemon = Daemon(source, log=log).start()
    port = daemon.port
    out: dict = {"label": label}
    try:
        out["ready_s"] = time.monotonic() - t0
        if not wait_until(lambda: tracks(port) > 0, 60.0):
            raise SystemExit(f"{label}: no track within 60 s of ready")
        out["first_track_s"] = time.monotonic() - t0
        time.sleep(3.0)  # past the start: the detector's first calls, the rate meters' first window

        def sample() -> list[float]:
            """processed_fps once a second for ``seconds``."""
            w0, fps = time.monotonic(), []
            while time.monotonic() - w0 < seconds:
                time.sleep(1.0)
                fps.append(http_get_json(port, "/stats")["processed_fps"])
            return fps

        d = stats_delta(port, during=sample, pid=daemon.pid)
        st, fps = d.after, d.result
        out["cpu_pct"] = 100 * d.cores
        out["detect_per_s"] = d.rate("frames_detected")
        out["processed_fps"] = statistics.median(fps[1:] or fps)
        out["camera_fps"] = st["camera_fps"]
        out["latency_p50"], out["latency_p95"] = st["latency_ms_p50"], st["latency_ms_p95"]
        out["skipped"] = st["frames_skipped"]
        if outage is not None:
            out.update(outage_figures(port, *outage))
    finally:
        daemon.stop()
    return out


def outage_figures(port: int, sender: ClipSender, pause: float) -> dict:
    """Stop the sender for ``pause`` s, start it again: when /health saw the camera stall and the source fail, when it
    was connected again and when tracks came back."""
    first = http_get_json(port, "/stats")
    before, runs_before = first["reconnects"], first["runs"]
    sender.stop()
    stopped = time.monotonic()
    seen: dict = {}

    def watch() -> bool:
        h = http_get_json(port, "/health")
        if not h["camera_connected"]:
            seen.setdefault("stalled_s", time.monotonic() - stopped)
        if h.get("source_error"):
            seen.setdefault("error_s", time.monotonic() - stopped)
            seen.setdefault("error", h["source_error"])
        return time.monotonic() - stopped >= pause

    wait_until(watch, pause + 1.0, step=0.1)
    sender.start()
    restarted = time.monotonic()
    back = wait_until(lambda: http_get_json(port, "/health")["camera_connected"], 30.0)
    back_s = time.monotonic() - restarted
    tracking = wait_until(lambda: tracks(port) > 0, 30.0)
    return {
        "outage_s": pause,
        **seen,
        "reconnected_s": back_s if back else None,
        "tracking_again_s": time.monotonic() - restarted if tracking else None,
        "reconnects": (last := http_get_json(port, "/stats"))["reconnects"] - before,
        "runs": (runs_before, last["runs"], last["new_run_reason"]),
    }


def serve_check(args) -> None:
    clip = Path(args.clip) if args.clip else default_media()
    if clip is None or not clip.exists():
        raise SystemExit("no clip: give --clip, or set APPLIANCE_MEDIA / APPLIANCE_SHARED")
    port = free_udp_port()
    sender = ClipSender(clip, port, args.reencode)
    with tempfile.TemporaryDirectory() as tmp:
        results = [measure("file", str(clip), args.seconds, Path(tmp) / "file.log")]
        print(f"file: {results[0]}", flush=True)
        sender.start()
        try:
            assert sender.proc is not None
            pid, cpu0, t0 = sender.proc.pid, cpu_seconds(sender.proc.pid), time.monotonic()
            time.sleep(5.0)
            sender_cpu = 100 * (cpu_seconds(pid) - cpu0) / (time.monotonic() - t0)  # before the outage restarts it
            results.append(measure("udp", f"udp://127.0.0.1:{port}", args.seconds, Path(tmp) / "udp.log", (sender, args.outage)))
        finally:
            sender.stop()
    file_r, udp_r = results
    cpus = os.cpu_count()
    print(
        f"clip {clip.name}; sender: ffmpeg {'x264 veryfast, 1 s keyframes' if args.reencode else '-c copy (the clip H.264)'}; {cpus} cores"
    )
    rows = [
        ("source", "file (paced)", f"udp://127.0.0.1:{port}"),
        ("start -> ready (s)", f"{file_r['ready_s']:.1f}", f"{udp_r['ready_s']:.1f}"),
        ("start -> first track (s)", f"{file_r['first_track_s']:.1f}", f"{udp_r['first_track_s']:.1f}"),
        ("capture->publish p50 / p95 (ms)", *(f"{r['latency_p50']:.0f} / {r['latency_p95']:.0f}" for r in results)),
        ("camera fps", *(f"{r['camera_fps']:.1f}" for r in results)),
        ("processed fps", *(f"{r['processed_fps']:.1f}" for r in results)),
        ("detector calls per second", *(f"{r['detect_per_s']:.1f}" for r in results)),
        ("daemon CPU (% of one core)", *(f"{r['cpu_pct']:.0f}" for r in results)),
    ]
    for name, a, b in rows:
        print(f"  {name:34s} {a:>16s}   {b}")
    print(f"  sender ffmpeg CPU (% of one core): {sender_cpu:.0f}")
    o = udp_r
    fmt = lambda v: "never" if v is None else f"{v:.1f} s"  # noqa: E731
    print(
        f"outage: sender stopped for {o['outage_s']:.0f} s: /health camera_connected false after {fmt(o.get('stalled_s'))}, "
        f"the source failed after {fmt(o.get('error_s'))} ({o.get('error', '')!r}); after the restart the daemon reconnected in "
        f"{fmt(o['reconnected_s'])} and had a track again in {fmt(o['tracking_again_s'])} ({o['reconnects']} reconnects counted); "
        f"run {o['runs'][0]} -> {o['runs'][1]} ({o['runs'][2]})"
    )


# -- latency: stamped frames through ffmpeg and the decoder -----------------------------------------------------------

W, H, BITS, CELL = 1280, 640, 40, 32


def stamp(img, t: float) -> None:
    v = int(t * 1e6) & ((1 << BITS) - 1)
    for i in range(BITS):
        img[0:CELL, i * CELL : (i + 1) * CELL] = 255 if (v >> i) & 1 else 0


def read_stamp(img) -> float:
    v = 0
    for i in range(BITS):
        if img[4 : CELL - 4, i * CELL + 4 : (i + 1) * CELL - 4].mean() > 127:
            v |= 1 << i
    return v / 1e6


def stamped_sender(output: str, seconds: float, fps: float) -> None:
    """Frames stamped with time.monotonic() (microseconds, in 40 black or white cells) into ffmpeg, in real time."""
    import numpy as np

    cmd = [ffmpeg_binary(install=True), "-hide_banner", "-loglevel", "error", "-f", "rawvideo", "-pix_fmt", "bgr24", "-s", f"{W}x{H}"]
    cmd += ["-r", f"{fps:g}", "-i", "pipe:0", "-c:v", "libx264", "-preset", "ultrafast", "-tune", "zerolatency", "-g", f"{int(fps)}"]
    cmd += ["-pix_fmt", "yuv420p", "-f", "mpegts", output]
    enc = subprocess.Popen(cmd, stdin=subprocess.PIPE)
    assert enc.stdin is not None
    base = np.random.default_rng(0).integers(60, 190, (H, W, 3), dtype=np.uint8)
    t0, n = time.monotonic(), 0
    while time.monotonic() - t0 < seconds:
        delay = t0 + n / fps - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        img = np.roll(base, n * 8, axis=1)
        stamp(img, time.monotonic())
        try:
            enc.stdin.write(img.tobytes())
        except BrokenPipeError:
            break
        n += 1
    enc.stdin.close()
    enc.wait()


def latency_run(kind: str, threads: int, seconds: float, fps: float) -> dict:
    from appliance.camera.stream import StreamSource

    if kind == "udp":
        port = free_udp_port()
        output, url, listener = f"udp://127.0.0.1:{port}?pkt_size=1316", f"udp://127.0.0.1:{port}", False
    else:  # the sender listens, the appliance calls; SRT's own latency 20 ms (its 120 ms default is for the Internet)
        port = free_udp_port()
        output, url, listener = f"srt://127.0.0.1:{port}?mode=listener&latency=20000", f"srt://127.0.0.1:{port}?latency=20000", True
    # its own process (this file run as a module, not as the script): the CPU measured below is the reader's
    code = f"import runpy; runpy.run_path({str(Path(__file__).resolve())!r})['stamped_sender']({output!r}, {seconds}, {fps})"
    sender = subprocess.Popen([sys.executable, "-c", code])
    lat: list[float] = []
    result: dict = {}

    def read() -> None:
        src = StreamSource(url, read_timeout=2.0, threads=threads)
        c0 = time.process_time()
        try:
            for frame in src:
                lat.append(1e3 * (time.monotonic() - read_stamp(frame.image)))
        except Exception:  # the sender's end: a lost stream
            pass
        result["cpu_ms"] = 1e3 * (time.process_time() - c0) / max(1, len(lat))

    if listener:
        time.sleep(0.7)
    reader = threading.Thread(target=read)
    reader.start()
    sender.wait()
    reader.join(15)
    lat = sorted(lat[int(fps) :])  # past the first second: the start
    return {"p50": statistics.median(lat), "p95": lat[int(0.95 * (len(lat) - 1))], "frames": len(lat), **result}


def latency_check(args) -> None:
    print(f"stamped {W}x{H} at {args.fps:g} fps, x264 ultrafast zerolatency, {args.seconds:g} s each; {os.cpu_count()} cores")
    print("the figures include the encoder's own latency (the same in every row)")
    for kind, threads, what in (
        ("udp", 1, "1 thread"),
        ("udp", 0, "OpenCV's default (one per core)"),
        ("srt", 1, "1 thread, via the relay"),
    ):
        r = latency_run(kind, threads, args.seconds, args.fps)
        print(
            f"  {kind} decoder {what:32s} sender->decoded frame p50 {r['p50']:5.1f} ms p95 {r['p95']:5.1f} ms, "
            f"reader CPU {r['cpu_ms']:.1f} ms/frame ({r['frames']} frames)",
            flush=True,
        )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", nargs="?", choices=["serve", "latency"], default="serve")
    ap.add_argument("--seconds", type=float, default=None, help="measurement window (serve: 20, latency: 12 each)")
    ap.add_argument("--outage", type=float, default=8.0, help="how long the sender is stopped (serve)")
    ap.add_argument("--clip", default=None, help="the footage (default: the shared meeting clip)")
    ap.add_argument("--reencode", action="store_true", help="x264 with 1 s keyframes instead of the clip's own H.264")
    ap.add_argument("--fps", type=float, default=30.0, help="latency: the stamped frames' rate")
    args = ap.parse_args()
    if args.what == "latency":
        args.seconds = args.seconds or 12.0
        latency_check(args)
    else:
        args.seconds = args.seconds or 20.0
        serve_check(args)
    return 0


if __name__ == "__main__":
    sys.exit(main())
