#!/usr/bin/env python3
"""Faults the daemon is designed to survive, each against the real `appliance serve` on loopback; PASS/FAIL per check.

    python tools/fault_check.py broker [--down 30]    # Mosquitto stopped for 30 s, then restarted on the same port
    python tools/fault_check.py disk [--size 2m]      # the history on a small tmpfs, filled, then the space given back
    python tools/fault_check.py camera [--down 30]    # an MJPEG camera (served by this tool) gone for 30 s, then back
    python tools/fault_check.py kill [--cycles 3]     # SIGKILL under a supervisor that restarts it (Restart=on-failure)
    python tools/fault_check.py all

Each mode prints what it measured and one PASS or FAIL line per check (what the
design promises: nothing lost that it says it keeps), and exits 1 if a check
failed. It starts what it needs (the daemon, mosquitto, a camera server, a
tmpfs mount: `disk` needs root) and stops, unmounts and removes it at the end,
also on failure. Every loop is bounded in count and time.
"""

from __future__ import annotations

import argparse
import errno
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from appliance.devkit import (
    Broker,
    Daemon,
    Subscriber,
    WsClients,
    compare_events,
    daemon_env,
    free_port,
    health_ready,
    history_events,
    http_get_json,
    integrity,
    serve_command,
    wait_until,
    write_toml,
)
from appliance.resources import PROJECT_ROOT as ROOT

DEFAULT_CLIP = str(ROOT.parent / "shared" / "media" / "app360_meeting.mp4")


class Checks:
    """PASS / FAIL lines, printed as they are decided."""

    def __init__(self) -> None:
        self.results: list[tuple[str, str, bool]] = []

    def check(self, mode: str, name: str, ok: bool, detail: str = "") -> bool:
        self.results.append((mode, name, bool(ok)))
        print(f"{'PASS' if ok else 'FAIL'} [{mode}] {name}" + (f": {detail}" if detail else ""), flush=True)
        return bool(ok)

    def note(self, mode: str, text: str) -> None:
        print(f"NOTE [{mode}] {text}", flush=True)

    @property
    def failed(self) -> int:
        return sum(1 for *_, ok in self.results if not ok)


class Poller(threading.Thread):
    """/stats and /health every ``period`` seconds: (wall time, stats or None, health or None), kept in order."""

    def __init__(self, port: int, period: float = 0.5):
        super().__init__(name="poller", daemon=True)
        self.port, self.period = port, period
        self.samples: list[tuple[float, dict | None, dict | None]] = []
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.period):
            st = _get(self.port, "/stats")
            hl = _get(self.port, "/health")
            self.samples.append((time.time(), st, hl))

    def stop(self) -> None:
        self._halt.set()
        self.join(10)

    def last(self) -> dict:
        for _, st, _ in reversed(self.samples):
            if st is not None:
                return st
        return {}

    def first_after(self, t: float, predicate) -> tuple[float, dict, dict] | None:
        for when, st, hl in self.samples:
            if when >= t and st is not None and predicate(st, hl or {}):
                return when, st, hl or {}
        return None

    def stats_at(self, t: float) -> dict:
        """The first /stats polled at or after wall time ``t``."""
        found = self.first_after(t, lambda st, hl: True)
        return found[1] if found else self.last()


def _get(port: int, path: str) -> dict | None:
    try:
        return http_get_json(port, path)
    except (OSError, ValueError):
        return None


def share(a: dict, b: dict) -> tuple[float, float]:
    """Processed fps and the share of captured frames processed between two /stats."""
    dt = max(b["uptime_s"] - a["uptime_s"], 1e-9)
    processed = b["frames_processed"] - a["frames_processed"]
    return processed / dt, processed / max(b["frames_captured"] - a["frames_captured"], 1)


# -- broker: Mosquitto away for 30 s ---------------------------------------------------------------------


def broker(args, checks: Checks) -> None:
    mode = "broker"
    with tempfile.TemporaryDirectory(prefix="fault-broker-") as tmp:
        folder = Path(tmp)
        mq = Broker(folder, persistent=True).start()
        sub = Subscriber(mq.port, "appliance/+/events", persistent=True, client_id=f"service-check-{os.getpid()}")
        db = folder / "history.db"
        cfg = write_toml(
            folder / "appliance.toml",
            {
                "source": {"uri": args.source, "paced": True, "loop": True},
                "mqtt": {"enabled": True, "host": "127.0.0.1", "port": mq.port, "device": "fault"},
                "history": {"path": str(db)},
            },
        )
        daemon = Daemon(args.source, config=cfg, log=folder / "daemon.log").start()
        port = daemon.port
        poll, ws = Poller(port), WsClients(port, 1)
        try:
            poll.start()
            ws.start()
            time.sleep(args.warmup)
            t_down = time.time()
            mq.stop()
            print(f"broker stopped; down for {args.down:.0f} s", flush=True)
            time.sleep(args.down)
            t_up = time.time()
            mq.start()
            print("broker restarted on the same port", flush=True)
            wait_until(lambda: poll.first_after(t_up, lambda st, hl: st.get("mqtt_connected")) is not None, args.reconnect_wait, 0.2)
            wait_until(lambda: poll.last().get("mqtt_connected") and poll.last().get("mqtt_queue") == 0, 60, 0.2)
            time.sleep(args.after)
            final = http_get_json(port, "/stats")
        finally:
            ws.stop()
            poll.stop()
            daemon.stop()
            time.sleep(3.0)  # what the broker still holds reaches the subscriber
            got = sub.events()
            sub.close()
            mq.stop()
        off = poll.first_after(t_down, lambda st, hl: st.get("mqtt_connected") is False)
        on = poll.first_after(t_up, lambda st, hl: st.get("mqtt_connected") is True)
        hist = history_events(db)
        arrival = {(round(float(e["time"]), 6), e["type"], int(e["id"])): when for e, when in reversed(got) if "time" in e}
        t_on = on[0] if on else time.time()
        during = [(round(t, 6), k, i) for t, k, i in hist if t_down <= t < t_on]
        delivered = [e for e in during if e in arrival]
        after_up = [e for e in delivered if arrival[e] >= t_up]
        cmp = compare_events(hist, got)
        seqs_in_arrival: list[int] = []
        for e, _ in got:
            if "seq" in e and int(e["seq"]) not in seqs_in_arrival[-200:]:
                seqs_in_arrival.append(int(e["seq"]))
        in_order = all(b > a for a, b in zip(seqs_in_arrival, seqs_in_arrival[1:]))
        a, b = poll.stats_at(t_down + 1.0), poll.stats_at(t_up)
        fps, frac = share(a, b)
        print(
            f"history: {len(hist)} events of this invocation; subscriber: {cmp['received']} received, {cmp['distinct']} distinct event_ids; "
            f"published while disconnected (by the history's times, from the stop to {t_on - t_down:.1f} s after it): {len(during)}; "
            f"mqtt_events_sent {final.get('mqtt_events_sent')}, mqtt_events_dropped {final.get('mqtt_events_dropped')}, "
            f"mqtt_connects {final.get('mqtt_connects')}, subscriber connects {sub.connects}"
        )
        checks.check(
            mode,
            "/stats mqtt_connected goes false while the broker is away",
            off is not None and off[0] < t_up,
            f"{off[0] - t_down:.1f} s after the stop" if off else "never false",
        )
        checks.check(
            mode,
            "/stats mqtt_connected true again after the restart",
            on is not None,
            f"{on[0] - t_up:.1f} s after the restart (paho's backoff: reconnect_min_s 1 doubling to reconnect_max_s 60)" if on else "never",
        )
        checks.check(mode, "the loop kept its rate while the broker was away", frac >= 0.97, f"{fps:.1f} fps, {frac:.4f} of camera frames")
        checks.check(
            mode,
            "every event published during the outage reached the subscriber after the restart",
            len(during) > 0 and len(after_up) == len(during),
            f"{len(during)} published during the outage, {len(delivered)} delivered, {len(after_up)} of them after the restart"
            + ("" if during else " (none published: inconclusive)"),
        )
        checks.check(
            mode,
            "every event of the invocation (per the history) reached the subscriber",
            cmp["missing"] == 0 and cmp["history"] > 0,
            f"{cmp['history']} in the history, {cmp['missing']} missing {cmp['missing_first']}",
        )
        checks.check(mode, "no event delivered twice (by event_id)", cmp["duplicates"] == 0, f"{cmp['duplicates']} duplicates")
        checks.check(mode, "events arrived in order (seq)", in_order, f"{len(seqs_in_arrival)} distinct")
        checks.check(
            mode,
            "no event dropped by the daemon",
            final.get("mqtt_events_dropped") == 0,
            f"mqtt_events_dropped {final.get('mqtt_events_dropped')}",
        )


# -- disk: the history's filesystem full -----------------------------------------------------------------


def mount_small(folder: Path, size: str) -> tuple[Path, list[str]]:
    """A filesystem of ``size`` at folder/small: tmpfs, else an ext4 image file on a loop device. Returns it and how
    to unmount it."""
    mnt = folder / "small"
    mnt.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(mnt)], capture_output=True, text=True)
    if r.returncode == 0:
        return mnt, ["umount", str(mnt)]
    print(f"tmpfs mount refused ({r.stderr.strip()}); trying a loop-mounted image", flush=True)
    image = folder / "small.img"
    subprocess.run(["truncate", "-s", size, str(image)], check=True)
    subprocess.run(["mkfs.ext4", "-q", "-F", str(image)], check=True, capture_output=True)
    r = subprocess.run(["mount", "-o", "loop", str(image), str(mnt)], capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"cannot mount a small filesystem: {r.stderr.strip()} (needs root)")
    return mnt, ["umount", str(mnt)]


def fill(path: Path) -> int:
    """Writes ``path`` until the filesystem is full; returns the bytes written."""
    written = 0
    with open(path, "wb", buffering=0) as f:
        for chunk in (65536, 4096, 512):
            block = b"\0" * chunk
            for _ in range(1_000_000):  # bounded: far more than any small filesystem holds
                try:
                    written += f.write(block)
                except OSError as e:
                    if e.errno != errno.ENOSPC:
                        raise
                    break
        try:
            os.fsync(f.fileno())
        except OSError:
            pass
    return written


def free_bytes(path: Path) -> int:
    st = os.statvfs(path)
    return st.f_bavail * st.f_frsize


def file_size(path: Path) -> int:
    try:
        return path.stat().st_size
    except OSError:
        return 0


def disk(args, checks: Checks) -> None:
    mode = "disk"
    if os.geteuid() != 0:
        checks.check(mode, "mount a small filesystem", False, "needs root")
        return
    tmp = Path(tempfile.mkdtemp(prefix="fault-disk-"))
    unmount: list[str] = []
    daemon: Daemon | None = None
    try:
        mnt, unmount = mount_small(tmp, args.size)
        db = mnt / "history.db"
        wal = Path(f"{db}-wal")
        cfg = write_toml(
            tmp / "appliance.toml", {"source": {"uri": args.source, "paced": True, "loop": True}, "history": {"path": str(db)}}
        )
        daemon = Daemon(args.source, config=cfg, log=tmp / "daemon.log").start()
        port = daemon.port
        poll, ws = Poller(port), WsClients(port, 1)
        try:
            poll.start()
            ws.start()
            time.sleep(args.warmup)
            a = http_get_json(port, "/stats")
            print(
                f"before: {args.size} filesystem, {free_bytes(mnt) / 1024:.0f} KiB free; history file {file_size(db) / 1024:.0f} KiB, "
                f"WAL {file_size(wal) / 1024:.0f} KiB; history_error {a.get('history_error')}, rows written {a['history_rows_written']}",
                flush=True,
            )
            early = poll.first_after(0, lambda st, hl: st.get("history_error"))
            if early:
                checks.note(mode, f"the history failed before the filesystem was filled: {early[1]['history_error']}")
            t_full = time.time()
            filler = mnt / "filler"
            n = fill(filler)
            print(f"filled: {n / 1024:.0f} KiB of filler, {free_bytes(mnt)} bytes free", flush=True)
            wait_until(lambda: poll.first_after(t_full, lambda st, hl: st.get("history_error")) is not None, args.full, 0.2)
            err = poll.first_after(t_full, lambda st, hl: st.get("history_error"))
            time.sleep(max(0.0, t_full + args.full - time.time()))
            b = http_get_json(port, "/stats")
            health_full = http_get_json(port, "/health")
            t_free = time.time()
            filler.unlink()
            print(f"filler deleted: {free_bytes(mnt) / 1024:.0f} KiB free", flush=True)
            wait_until(
                lambda: (
                    poll.first_after(
                        t_free, lambda st, hl: st.get("history_error") is None and st["history_batches"] > b["history_batches"]
                    )
                    is not None
                ),
                args.recover_wait,
                0.2,
            )
            back = poll.first_after(t_free, lambda st, hl: st.get("history_error") is None and st["history_batches"] > b["history_batches"])
            t_back = back[0] if back else time.time()
            wal_sizes = []
            for _ in range(int(args.after // 5) + 1):  # bounded: the --after seconds, in steps of 5
                if time.time() >= t_back + args.after:
                    break
                time.sleep(min(5.0, max(0.0, t_back + args.after - time.time())))
                wal_sizes.append((time.time() - t_back, file_size(wal), free_bytes(mnt)))
            c = http_get_json(port, "/stats")
            again = poll.first_after(t_back + 0.5, lambda st, hl: st.get("history_error"))
        finally:
            ws.stop()
            poll.stop()
            daemon.stop()  # SIGTERM: the history writes what it holds
        hist = history_events(db)
        check = integrity(db)
        fps_before, frac_before = share(poll.stats_at(t_full - args.warmup / 2), a)
        fps_full, frac_full = share(poll.stats_at(t_full + 1.0), b)
        print(
            f"while full ({args.full:.0f} s): history_error {err[1]['history_error'] if err else None!r}, batches {a['history_batches']} -> "
            f"{b['history_batches']}, history_queue {b['history_queue']}, history_dropped {b['history_dropped']}; /health: status "
            f"{health_full.get('status')}, fields {sorted(k for k in health_full if 'hist' in k) or 'none about the history'}"
        )
        print(
            f"after: batches {c['history_batches']}, rows written {c['history_rows_written']}, history_dropped {c['history_dropped']}, "
            f"history file {file_size(db) / 1024:.0f} KiB; {len(hist)} events in the history"
        )
        checks.check(
            mode,
            "the write error is reported in /stats history_error",
            err is not None,
            f"{err[0] - t_full:.1f} s after filling: {err[1]['history_error']}" if err else "not within the full period",
        )
        if not any("hist" in k for k in health_full):
            checks.note(mode, f"/health says nothing about the history while it cannot be written (status {health_full.get('status')})")
        checks.check(
            mode,
            "the loop kept its rate while the disk was full",
            frac_full >= 0.97,
            f"{fps_full:.1f} fps = {frac_full:.4f} of camera frames (before: {fps_before:.1f} fps = {frac_before:.4f})",
        )
        checks.check(
            mode,
            "writing resumes when space returns",
            back is not None,
            f"{back[0] - t_free:.1f} s after the filler was deleted" if back else f"not within {args.recover_wait:.0f} s",
        )
        print(
            "after recovering: WAL "
            + ", ".join(f"{w / 1024:.0f} KiB ({f / 1024:.0f} free) at {t:.0f} s" for t, w, f in wal_sizes)
            + f"; the history's file system {args.size}"
        )
        checks.check(
            mode,
            f"the history goes on being written after recovering ({args.after:.0f} s)",
            again is None,
            f"failed again {again[0] - t_back:.1f} s after recovering: {again[1]['history_error']} (WAL {wal_sizes[-1][1] / 1024:.0f} KiB)"
            if again
            else f"batches {b['history_batches']} -> {c['history_batches']}",
        )
        checks.check(mode, "PRAGMA integrity_check", check == "ok", check)
        al = _ws_in_history(hist, ws.recorded)
        checks.check(
            mode,
            "every event the WebSocket client saw is in the history, in order",
            al[0] == al[1] and al[1] > 0,
            f"{al[0]} of {al[1]} (client gaps {ws.clients[0]['gaps']})",
        )
        checks.check(
            mode, "no update or event dropped by the history", c["history_dropped"] == 0, f"history_dropped {c['history_dropped']}"
        )
    finally:
        if daemon is not None and daemon.proc is not None and daemon.proc.poll() is None:
            daemon.proc.kill()
            daemon.proc.wait(10)
        if unmount:
            for _ in range(10):
                if subprocess.run(unmount, capture_output=True).returncode == 0:
                    break
                time.sleep(0.5)
            else:
                subprocess.run(["umount", "-l", unmount[-1]], capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


def _ws_in_history(hist: list[tuple[float, str, int]], recorded: list[tuple]) -> tuple[int, int]:
    """How many of the WebSocket client's events are found, in order, in the history's."""
    ws = [(ev["type"], int(ev["id"])) for _, _, _, evs, _ in recorded for ev in evs]
    h = [(k, i) for _, k, i in hist]
    j = found = 0
    for e in ws:
        while j < len(h) and h[j] != e:
            j += 1
        if j < len(h):
            found, j = found + 1, j + 1
    return found, len(ws)


# -- camera: an MJPEG camera away for 30 s ---------------------------------------------------------------------


class MjpegCamera:
    """The clip's frames as an MJPEG stream (multipart/x-mixed-replace) at the clip's frame rate, from a server
    that ``down`` takes away (connections closed, new ones refused) and ``up`` brings back on the same port."""

    def __init__(self, clip: str, quality: int = 85):
        import cv2

        cap = cv2.VideoCapture(clip)
        self.fps = float(cap.get(cv2.CAP_PROP_FPS) or 30.0)
        self.frames: list[bytes] = []
        for _ in range(2000):  # the clip's frames (449), bounded
            ok, img = cap.read()
            if not ok:
                break
            self.frames.append(cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])[1].tobytes())
        cap.release()
        if not self.frames:
            raise SystemExit(f"cannot read frames from {clip}")
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}/stream.mjpg"
        self.served = 0
        self.connected_at: list[float] = []  # wall times of the streams opened
        self._listener: socket.socket | None = None
        self._conns: set[socket.socket] = set()
        self._lock = threading.Lock()
        self._down = threading.Event()

    def up(self) -> None:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(8)
        self._listener = s
        self._down.clear()
        threading.Thread(target=self._accept, args=(s,), name="camera-accept", daemon=True).start()

    def down(self) -> None:
        """Closes the listening socket (a connect is refused) and every stream."""
        self._down.set()
        if self._listener is not None:
            try:  # wakes the accept() blocked on it (close alone leaves it waiting, and it would take one more connection)
                self._listener.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            self._listener.close()
            self._listener = None
        with self._lock:
            conns, self._conns = list(self._conns), set()
        for c in conns:
            try:
                c.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            c.close()

    def _accept(self, listener: socket.socket) -> None:
        while not self._down.is_set():
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            with self._lock:
                self._conns.add(conn)
            self.connected_at.append(time.time())
            threading.Thread(target=self._serve, args=(conn,), name="camera-stream", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        try:
            conn.settimeout(5)
            request = b""
            while b"\r\n\r\n" not in request and len(request) < 16384:
                chunk = conn.recv(4096)
                if not chunk:
                    return
                request += chunk
            conn.sendall(b"HTTP/1.0 200 OK\r\nContent-Type: multipart/x-mixed-replace; boundary=frame\r\nCache-Control: no-store\r\n\r\n")
            t0, k = time.monotonic(), 0
            while not self._down.is_set():
                jpeg = self.frames[k % len(self.frames)]
                conn.sendall(b"--frame\r\nContent-Type: image/jpeg\r\nContent-Length: %d\r\n\r\n" % len(jpeg) + jpeg + b"\r\n")
                self.served += 1
                k += 1
                delay = t0 + k / self.fps - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                elif delay < -1.0:  # fell behind (a stalled reader): go on from now
                    t0, k = time.monotonic(), 0
        except OSError:
            pass
        finally:
            with self._lock:
                self._conns.discard(conn)
            conn.close()


def camera(args, checks: Checks) -> None:
    mode = "camera"
    cam = MjpegCamera(args.source)
    print(f"camera: {len(cam.frames)} frames of {args.source} as MJPEG at {cam.fps:.2f} fps on {cam.url}", flush=True)
    cam.up()
    with tempfile.TemporaryDirectory(prefix="fault-camera-") as tmp:
        folder = Path(tmp)
        db = folder / "history.db"
        cfg = write_toml(folder / "appliance.toml", {"source": {"uri": cam.url}, "history": {"path": str(db)}})
        daemon = Daemon(cam.url, config=cfg, log=folder / "daemon.log").start()
        port = daemon.port
        poll, ws = Poller(port), WsClients(port, 1)
        try:
            poll.start()
            ws.start()
            time.sleep(args.warmup)
            a = http_get_json(port, "/stats")
            tracks_a = http_get_json(port, "/tracks")
            t_down = time.time()
            cam.down()
            print(f"camera down for {args.down:.0f} s (connections closed, new ones refused)", flush=True)
            time.sleep(args.down / 2)
            tracks_mid = http_get_json(port, "/tracks")
            time.sleep(max(0.0, t_down + args.down - time.time()))
            b = http_get_json(port, "/stats")
            t_up = time.time()
            cam.up()
            print("camera back", flush=True)
            wait_until(lambda: poll.first_after(t_up, lambda st, hl: hl.get("status") == "ok") is not None, args.recover_wait, 0.2)
            time.sleep(args.after)
            c = http_get_json(port, "/stats")
            tracks_c = http_get_json(port, "/tracks")
        finally:
            ws.stop()
            poll.stop()
            daemon.stop()
            cam.down()
        hist = history_events(db)
        degraded = poll.first_after(t_down, lambda st, hl: hl.get("status") == "degraded" and not hl.get("camera_connected"))
        ok = poll.first_after(t_up, lambda st, hl: hl.get("status") == "ok")
        frames_back = poll.first_after(t_up, lambda st, hl: st["frames_captured"] > b["frames_captured"])
        print(
            f"before: run {tracks_a.get('run')}, {len(tracks_a['tracks'])} tracks, reconnects {a['reconnects']}; during: /tracks kept "
            f"{len(tracks_mid['tracks'])} tracks, age_s {tracks_mid.get('age_s')}; after: run {tracks_c.get('run')}, "
            f"{len(tracks_c['tracks'])} tracks, runs {c['runs']}, new_run_reason {c.get('new_run_reason')!r}, reconnects {c['reconnects']}; "
            f"camera streams opened at {', '.join(f'{t - t_down:+.1f}' for t in cam.connected_at)} s from the outage; first frame again {frames_back[0] - t_up:.1f} s after the camera came back"
            if frames_back
            else "no frame after the camera came back"
        )
        checks.check(
            mode,
            "/health degraded while the camera is away",
            degraded is not None and degraded[0] < t_up,
            f"{degraded[0] - t_down:.1f} s after it went (stall_s 2; source_error {degraded[2].get('source_error')!r})"
            if degraded
            else "never",
        )
        checks.check(
            mode,
            "/health ok again after it is back",
            ok is not None,
            f"{ok[0] - t_up:.1f} s after it came back (the capture's backoff: reconnect_initial_s 0.5 doubling to 10)" if ok else "never",
        )
        checks.check(
            mode,
            "/tracks keeps the last tracks during the outage and says how old they are",
            tracks_mid.get("age_s") is not None and tracks_mid["age_s"] > args.down / 2 - 3,
            f"age_s {tracks_mid.get('age_s')}",
        )
        ra, rc = tracks_a.get("run"), tracks_c.get("run")
        checks.check(
            mode,
            "a new run begins (run in /tracks increments by one)",
            ra is not None and rc == ra + 1,
            f"{ra} -> {rc}, new_run_reason {c.get('new_run_reason')!r}",
        )
        old_ids = {t["id"] for t in (tracks_mid["tracks"] or tracks_a["tracks"])}
        lost_ws = {int(e["id"]) for _, run, _, evs, _ in ws.recorded if run == rc for e in evs if e["type"] == "lost"}
        lost_hist = {i for t, k, i in hist if k == "lost" and t >= t_up}
        checks.check(
            mode,
            "every track of the old run ends with a lost event (WebSocket and history)",
            bool(old_ids) and old_ids <= lost_ws and old_ids <= lost_hist,
            f"old run's tracks {sorted(old_ids)}, lost in the new run's updates {sorted(lost_ws & old_ids)}, in the history {sorted(lost_hist & old_ids)}",
        )
        checks.check(mode, "reconnects counted", c["reconnects"] > a["reconnects"], f"{a['reconnects']} -> {c['reconnects']}")
        checks.check(mode, "no frame failed", c["frames_failed"] == 0, f"frames_failed {c['frames_failed']}")


# -- kill: SIGKILL under a supervisor -------------------------------------------------------------------------------


class Supervisor(threading.Thread):
    """Runs the daemon and starts it again when it dies with a failure, as systemd's Restart=on-failure does
    (RestartSec=100ms, systemd's default); at most ``max_starts`` starts. ``on_death`` runs before a restart."""

    def __init__(self, cmd: list[str], log: Path, on_death=None, restart_s: float = 0.1, max_starts: int = 10):
        super().__init__(name="supervisor", daemon=True)
        self.cmd, self.log, self.on_death, self.restart_s, self.max_starts = cmd, log, on_death, restart_s, max_starts
        self.proc: subprocess.Popen | None = None
        self.starts: list[float] = []
        self.deaths: list[tuple[float, int]] = []
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set() and len(self.starts) < self.max_starts:
            with self.log.open("ab") as err:
                self.proc = subprocess.Popen(self.cmd, env=daemon_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=err)
            self.starts.append(time.time())
            rc = self.proc.wait()
            self.deaths.append((time.time(), rc))
            if self._halt.is_set() or rc == 0:
                return
            if self.on_death is not None:
                self.on_death(rc)
            time.sleep(self.restart_s)

    def stop(self) -> None:
        self._halt.set()
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.join(20)


def copy_db(db: Path, dest: Path) -> Path:
    """The history file with its WAL and shared-memory files as they are on disk now."""
    dest.mkdir(parents=True, exist_ok=True)
    for suffix in ("", "-wal", "-shm"):
        src = Path(f"{db}{suffix}")
        if src.exists():
            shutil.copyfile(src, dest / (db.name + suffix))
    return dest / db.name


def last_invocation(db: Path) -> int | None:
    """The history's newest invocation (one start of the daemon); None while the file cannot be read."""
    import sqlite3

    try:
        con = sqlite3.connect(f"{db.resolve().as_uri()}?mode=ro", uri=True, timeout=2)
        try:
            return con.execute("SELECT max(id) FROM invocations").fetchone()[0]
        finally:
            con.close()
    except sqlite3.Error:
        return None


def newest_row(db: Path, invocation: int) -> float | None:
    """The latest last_seen of the invocation's track rows: how far the file at death reaches."""
    import sqlite3

    con = sqlite3.connect(db)
    try:
        return con.execute("SELECT max(last_seen) FROM tracks WHERE invocation_id = ?", (invocation,)).fetchone()[0]
    finally:
        con.close()


def kill(args, checks: Checks) -> None:
    mode = "kill"
    with tempfile.TemporaryDirectory(prefix="fault-kill-") as tmp:
        folder = Path(tmp)
        db = folder / "history.db"
        cfg = write_toml(
            folder / "appliance.toml", {"source": {"uri": args.source, "paced": True, "loop": True}, "history": {"path": str(db)}}
        )
        port = free_port()
        copies: list[Path] = []
        sup = Supervisor(
            serve_command(args.source, port, cfg),
            folder / "daemon.log",
            on_death=lambda rc: copies.append(copy_db(db, folder / f"at-death-{len(copies)}")),
        )
        sup.start()
        try:
            if not wait_until(lambda: health_ready(port), 120, 0.05):
                raise SystemExit(f"the daemon did not become ready: {(folder / 'daemon.log').read_text()[-1500:]}")
            for cycle in range(args.cycles):
                ws = WsClients(port, 1)
                ws.start()
                time.sleep(args.run)
                invocation_before = last_invocation(db)  # this process's (its first batch opened the file)
                st = http_get_json(port, "/stats")
                pid = sup.proc.pid
                t_kill = time.time()
                os.kill(pid, signal.SIGKILL)
                ws.stop()
                serving = ready = healthy = None
                deadline = time.monotonic() + 120
                while time.monotonic() < deadline and healthy is None:
                    hl = _get(port, "/health") if sup.proc is not None and sup.proc.pid != pid else None
                    now = time.time()
                    if hl is not None:
                        serving = serving or now
                        if hl.get("ready"):
                            ready = ready or now
                        if hl.get("status") == "ok":
                            healthy = now
                    time.sleep(0.05)
                time.sleep(2.0)  # the new process's first batches
                invocation_after = last_invocation(db)
                copy = copies[-1] if len(copies) > cycle else None
                killed_ok = integrity(copy) if copy else "no copy"
                hist = history_events(copy, invocation_before) if copy and invocation_before else []
                unwritten, matched = _unwritten(hist, ws.recorded)
                late = [t_kill - when for when in unwritten]
                newest = newest_row(copy, invocation_before) if copy and invocation_before else None
                reach = None if newest is None else t_kill - newest
                print(
                    f"cycle {cycle + 1}: killed pid {pid} after {args.run:.0f} s (history_rows_written {st.get('history_rows_written')}, "
                    f"batches {st.get('history_batches')}); {len(hist)} events of invocation {invocation_before} on disk, the WebSocket client saw "
                    f"{sum(len(r[3]) for r in ws.recorded)}, {len(unwritten)} of them not on disk "
                    f"(received {', '.join(f'{x:.2f}' for x in late) or '-'} s before the kill); kill -> serving "
                    f"{_dt(serving, t_kill)}, -> ready {_dt(ready, t_kill)}, -> ok {_dt(healthy, t_kill)}; history invocation {invocation_before} -> {invocation_after}; "
                    f"the newest track row on disk was seen {reach if reach is None else round(reach, 2)} s before the kill",
                    flush=True,
                )
                checks.check(mode, f"cycle {cycle + 1}: restarted and ready", ready is not None, f"{_dt(ready, t_kill)} after the SIGKILL")
                checks.check(mode, f"cycle {cycle + 1}: the file at death passes PRAGMA integrity_check", killed_ok == "ok", killed_ok)
                checks.check(
                    mode,
                    f"cycle {cycle + 1}: the file at death reaches to within one batch of the kill (tracks' last_seen)",
                    reach is not None and reach <= args.batch_s + 0.5,
                    f"{reach:.2f} s (batch_s {args.batch_s})" if reach is not None else "no track rows",
                )
                checks.check(
                    mode,
                    f"cycle {cycle + 1}: at most the last batch of events lost",
                    matched and all(x <= args.batch_s + 0.5 for x in late),
                    f"{len(unwritten)} events not written, received at most {max(late, default=0):.2f} s before the kill (batch_s {args.batch_s})"
                    if matched
                    else "the history's events are not the WebSocket's",
                )
                checks.check(
                    mode,
                    f"cycle {cycle + 1}: the new process is a new invocation in the history",
                    invocation_before is not None and invocation_after == invocation_before + 1,
                    f"{invocation_before} -> {invocation_after}",
                )
        finally:
            sup.stop()
        final = integrity(db)
        checks.check(mode, "the history after a clean stop passes PRAGMA integrity_check", final == "ok", final)
        print(f"supervisor: {len(sup.starts)} starts, deaths {[rc for _, rc in sup.deaths]}")


def _dt(t: float | None, since: float) -> str:
    return "never" if t is None else f"{t - since:.2f} s"


def _unwritten(hist: list[tuple[float, str, int]], recorded: list[tuple]) -> tuple[list[float], bool]:
    """The WebSocket's events that are not in the history, by their arrival time; the history should be the events
    before the client connected, then the client's from its first on, minus a tail (the batch not yet written)."""
    ws = [((ev["type"], int(ev["id"])), when) for _, _, _, evs, when in recorded for ev in evs]
    h = [(k, i) for _, k, i in hist]
    if not ws:
        return [], True
    for start in range(len(h) + 1):  # the history's tail from `start` is the head of the WebSocket's
        tail = h[start:]
        if len(tail) <= len(ws) and [e for e, _ in ws[: len(tail)]] == tail:
            return [when for _, when in ws[len(tail) :]], True
    return [when for _, when in ws], False


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--source", default=DEFAULT_CLIP, help="the clip (camera: served as MJPEG)")
    common.add_argument("--warmup", type=float, default=20.0, help="seconds before the fault")
    common.add_argument("--after", type=float, default=None, help="seconds measured after recovering (default 10; disk: 120)")
    common.add_argument("--json", action="store_true", help="the PASS/FAIL results as JSON at the end")
    b = sub.add_parser("broker", parents=[common])
    b.add_argument("--down", type=float, default=30.0)
    b.add_argument("--reconnect-wait", type=float, default=120.0)
    d = sub.add_parser("disk", parents=[common])
    d.add_argument("--size", default="2m")
    d.add_argument("--full", type=float, default=30.0, help="seconds the filesystem stays full")
    d.add_argument("--recover-wait", type=float, default=30.0)
    c = sub.add_parser("camera", parents=[common])
    c.add_argument("--down", type=float, default=30.0)
    c.add_argument("--recover-wait", type=float, default=60.0)
    k = sub.add_parser("kill", parents=[common])
    k.add_argument("--cycles", type=int, default=3)
    k.add_argument("--run", type=float, default=15.0, help="seconds each process runs before the SIGKILL")
    k.add_argument("--batch-s", type=float, default=1.0, help="history.batch_s (the default config's)")
    a = sub.add_parser("all", parents=[common])
    for opt in ("--down", "--full"):
        a.add_argument(opt, type=float, default=30.0)
    a.add_argument("--size", default="2m")
    a.add_argument("--reconnect-wait", type=float, default=120.0)
    a.add_argument("--recover-wait", type=float, default=60.0)
    a.add_argument("--cycles", type=int, default=3)
    a.add_argument("--run", type=float, default=15.0)
    a.add_argument("--batch-s", type=float, default=1.0)
    args = p.parse_args()
    checks = Checks()
    modes = {"broker": broker, "disk": disk, "camera": camera, "kill": kill}
    for name in modes if args.mode == "all" else [args.mode]:
        print(f"\n== {name} ==", flush=True)
        mode_args = argparse.Namespace(**vars(args))
        if mode_args.after is None:
            mode_args.after = 120.0 if name == "disk" else 10.0
        try:
            modes[name](mode_args, checks)
        except SystemExit as exc:
            checks.check(name, "ran to the end", False, str(exc))
        except Exception as exc:  # a failure of this tool (or a daemon that stopped answering) is a FAIL, the other modes still run
            import traceback

            traceback.print_exc()
            checks.check(name, "ran to the end", False, f"{type(exc).__name__}: {exc}")
    print(f"\n{len(checks.results) - checks.failed} passed, {checks.failed} failed")
    if args.json:
        print(json.dumps([{"mode": m, "check": n, "pass": ok} for m, n, ok in checks.results]))
    sys.exit(1 if checks.failed else 0)


if __name__ == "__main__":
    main()
