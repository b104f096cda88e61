#!/usr/bin/env python3
"""Measure the running daemon on loopback: latency and memory over time (soak), or behaviour under load.

    python tools/service_check.py soak --duration 600      # the clip looped, paced at its 30 fps
    python tools/service_check.py soak --duration 600 --outlets   # ... with every outlet on (below)
    python tools/service_check.py load --rps 500 --ws 50    # GET /tracks load + WebSocket clients
    python tools/service_check.py load --rps 500 --ws 50 --outlets
    python tools/service_check.py views --clients 40 --rounds 5   # big /view.jpg requests at once
    python tools/service_check.py load --rps 500 --ws 50 --outlets --profile /tmp/load.txt  # ... sampled by py-spy

Each starts `appliance serve` on 127.0.0.1 with the given source (default: the
shared meeting clip), talks to it only over loopback, and stops it at the end.
``--outlets``: a real Mosquitto on a free loopback port (started here) with a
paho subscriber to the events, the track history in a temp folder, /metrics
scraped every 5 s, ``--ws`` WebSocket clients, 4 follow streams (reopened on
another person when theirs is lost) and the dashboard in headless Chromium; at
the end every event the history holds is looked for at the subscriber and in
the WebSocket messages. Every loop here is bounded in count and time.
"""

from __future__ import annotations

import argparse
import asyncio
import http.client
import json
import os
import shutil
import socket
import statistics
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
    chromium_driver,
    compare_events,
    cpu_seconds,
    frame_share,
    history_events,
    http_get_json,
    integrity,
    pct,
    stats_delta,
    wait_until,
    write_toml,
)
from appliance.resources import PROJECT_ROOT as ROOT

# -- outlets: everything a unit of a fleet has on at once ---------------------------------------------


def proc_usage(pid: int) -> tuple[float, int]:
    """A process's resident memory (MB, VmRSS) and its open file descriptors (entries of /proc/PID/fd)."""
    rss = float("nan")
    with open(f"/proc/{pid}/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                rss = int(line.split()[1]) / 1024
    return rss, len(os.listdir(f"/proc/{pid}/fd"))


class MetricsScraper(threading.Thread):
    """GET /metrics every ``period`` seconds, as Prometheus would."""

    def __init__(self, port: int, period: float = 5.0):
        super().__init__(name="scraper", daemon=True)
        self.port, self.period = port, period
        self.ok, self.failed, self.ms = 0, 0, []
        self._halt = threading.Event()  # not _stop: threading.Thread has a method of that name

    def run(self) -> None:
        import urllib.request

        while not self._halt.wait(self.period):
            t0 = time.perf_counter()
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/metrics", timeout=10) as r:
                    body = r.read()
                self.ok += int(b"appliance_up" in body)
                self.failed += int(b"appliance_up" not in body)
            except OSError:
                self.failed += 1
            self.ms.append((time.perf_counter() - t0) * 1e3)

    def stop(self) -> None:
        self._halt.set()
        self.join(15)


class FollowStreams:
    """``n`` follow streams (/tracks/{id}/stream.mjpeg), each of a person no other stream follows; when a stream ends
    (its person lost: the last part says X-Follow-State: lost) it is opened again on another person."""

    def __init__(self, port: int, n: int = 4, size: tuple[int, int] = (320, 240)):
        self.port, self.n, self.size = port, n, size
        self.opened = self.parts = self.ended_lost = self.ended_other = self.refused = self.not_found = self.errors = 0
        self.following: set[int] = set()
        self.other_ends: list[str] = []  # streams that ended without their person lost
        self._conns: dict[int, http.client.HTTPConnection] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads = [threading.Thread(target=self._follow, args=(k,), name=f"follow{k}", daemon=True) for k in range(n)]

    def start(self) -> None:
        for t in self._threads:
            t.start()

    def _pick(self) -> int | None:
        try:
            ids = [t["id"] for t in http_get_json(self.port, "/tracks")["tracks"]]
        except (OSError, ValueError):
            return None
        with self._lock:
            free = [i for i in ids if i not in self.following]
            if not free:
                return None
            self.following.add(free[0])
            return free[0]

    def _follow(self, k: int) -> None:
        while not self._stop.is_set():
            tid = self._pick()
            if tid is None:
                self._stop.wait(0.5)
                continue
            conn = http.client.HTTPConnection("127.0.0.1", self.port, timeout=15)
            with self._lock:
                self._conns[k] = conn
            try:
                conn.request("GET", f"/tracks/{tid}/stream.mjpeg?w={self.size[0]}&h={self.size[1]}")
                resp = conn.getresponse()
                if resp.status != 200:
                    self.refused += resp.status == 503
                    self.not_found += resp.status == 404
                    self.errors += resp.status not in (503, 404)
                    resp.read()
                    self._stop.wait(1.0 if resp.status == 503 else 0.2)
                    continue
                self.opened += 1
                before = self.parts
                state = self._read_parts(resp)
                if state == "lost":
                    self.ended_lost += 1
                elif not self._stop.is_set():
                    self.ended_other += 1
                    self.other_ends.append(f"#{tid}: {self.parts - before} frames, last state {state or '-'}")
            except (OSError, http.client.HTTPException, ValueError):
                if not self._stop.is_set():
                    self.errors += 1
                    self._stop.wait(0.5)
            finally:
                conn.close()
                with self._lock:
                    self.following.discard(tid)
                    self._conns.pop(k, None)

    def _read_parts(self, resp) -> str:
        """Reads parts until the stream ends; returns the last X-Follow-State."""
        state = ""
        while not self._stop.is_set():
            line = resp.readline()
            if not line:
                return state
            if not line.startswith(b"--"):
                continue
            length = 0
            while (h := resp.readline()) not in (b"\r\n", b""):
                name, _, v = h.decode("latin-1").partition(":")
                if name.lower() == "content-length":
                    length = int(v)
                elif name.lower() == "x-follow-state":
                    state = v.strip()
            if len(resp.read(length)) == length and length:
                self.parts += 1
        return state

    def stop(self) -> None:
        self._stop.set()
        with self._lock:
            conns = list(self._conns.values())
        for conn in conns:
            try:
                if conn.sock is not None:
                    conn.sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        for t in self._threads:
            t.join(20)

    def summary(self) -> str:
        return (
            f"{self.n} follow streams: opened {self.opened} times, {self.parts} frames received, {self.ended_lost} ended with "
            f"their person lost (then reopened on another), {self.ended_other} ended otherwise, {self.refused} refused (503), "
            f"{self.not_found} 404, {self.errors} errors"
            + (f"; ended otherwise: {'; '.join(self.other_ends[:5])}" if self.other_ends else "")
        )


class Dashboard:
    """The dashboard (/) in headless Chromium, driven by selenium as tests/test_dashboard.py does."""

    def __init__(self, port: int):
        self.driver = chromium_driver()  # a HarnessError (a SystemExit) says how to install it where it is missing
        self.driver.get(f"http://127.0.0.1:{port}/")
        self.samples = self.live = 0
        if not wait_until(lambda: self.state()[0] == "live", 30, 0.5):
            raise SystemExit(f"the dashboard did not go live within 30 s: {self.state()}")

    def state(self) -> tuple[str, int]:
        """The page's connection state and the number of tracks it lists."""
        conn, rows = self.driver.execute_script(
            "return [document.getElementById('connection').textContent, document.querySelectorAll('#tracks tr').length];"
        )
        return conn, int(rows)

    def sample(self) -> tuple[str, int]:
        st = self.state()
        self.samples += 1
        self.live += st[0] == "live"
        return st

    def close(self) -> None:
        self.driver.quit()


class Outlets:
    """Every outlet at once, in a temp folder: a broker and its event subscriber, the history and a config that turns
    MQTT and the history on (``prepare``, before the daemon starts); /metrics scraped, WebSocket clients, follow
    streams and the dashboard (``attach``, once it serves). ``close`` ends all of it, whatever happened."""

    def __init__(self, ws: int = 50, streams: int = 4, browser: bool = True, scrape_s: float = 5.0, extra: dict | None = None):
        self.n_ws, self.n_streams, self.browser, self.scrape_s = ws, streams, browser, scrape_s
        self.extra = extra or {}
        self._tmp = tempfile.TemporaryDirectory(prefix="service-check-")
        self.folder = Path(self._tmp.name)
        self.history = self.folder / "history.db"
        self.log = self.folder / "daemon.log"
        self.broker: Broker | None = None
        self.subscriber: Subscriber | None = None
        self.scraper: MetricsScraper | None = None
        self.ws: WsClients | None = None
        self.streams: FollowStreams | None = None
        self.dashboard: Dashboard | None = None
        self._attached: list = []  # what detach closes, in reverse
        self.keep_log: Path | None = None  # where the daemon's log is copied at the end

    def __enter__(self) -> Outlets:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def prepare(self, source: str | None = None) -> Path:
        self.broker = Broker(self.folder, persistent=True).start()
        # every unit's events at QoS 1 in a persistent session: what it misses while it or the broker is away, it gets after
        self.subscriber = Subscriber(self.broker.port, "appliance/+/events", persistent=True, client_id=f"service-check-{os.getpid()}")
        sections = {
            "source": {"paced": True, "loop": True, **({"uri": source} if source else {})},
            "mqtt": {"enabled": True, "host": "127.0.0.1", "port": self.broker.port, "device": "check"},
            "history": {"path": str(self.history)},
        }
        for name, keys in self.extra.items():
            sections.setdefault(name, {}).update(keys)
        return write_toml(self.folder / "appliance.toml", sections)

    def attach(self, port: int) -> None:
        self.scraper = MetricsScraper(port, self.scrape_s)
        self.scraper.start()
        self._attached.append(self.scraper)
        if self.n_ws:
            self.ws = WsClients(port, self.n_ws)
            self._attached.append(self.ws)
            self.ws.start()
        if self.n_streams:
            self.streams = FollowStreams(port, self.n_streams)
            self._attached.append(self.streams)
            self.streams.start()
        if self.browser:
            self.dashboard = Dashboard(port)
            self._attached.append(self.dashboard)

    def detach(self) -> None:
        """Closes the clients (the daemon goes on)."""
        parts, self._attached = self._attached, []
        for part in reversed(parts):
            try:
                (part.close if isinstance(part, Dashboard) else part.stop)()
            except Exception as exc:
                print(f"closing {type(part).__name__}: {exc}", flush=True)

    def close(self) -> None:
        self.detach()
        if self.subscriber is not None:
            self.subscriber.close()
            self.subscriber = None
        if self.broker is not None:
            self.broker.stop()
        if self.keep_log is not None and self.log.exists():
            shutil.copyfile(self.log, self.keep_log)
        self._tmp.cleanup()


def align_ws_events(history: list[tuple[float, str, int]], recorded: list[tuple]) -> dict:
    """Client 0's WebSocket events (in the order received) found as one unbroken stretch of the history's events."""
    ws = [(ev["type"], int(ev["id"])) for _, _, _, evs, _ in recorded for ev in evs]
    hist = [(k, i) for _, k, i in history]
    if not ws:
        return {"ws_events": 0, "matched": 0, "offset": None}
    for off in range(0, max(1, len(hist) - len(ws) + 1)):
        if hist[off : off + len(ws)] == ws:
            return {"ws_events": len(ws), "matched": len(ws), "offset": off}
    # no exact stretch: how much of it is there in order
    best, j = 0, 0
    for e in ws:
        while j < len(hist) and hist[j] != e:
            j += 1
        if j < len(hist):
            best, j = best + 1, j + 1
    return {"ws_events": len(ws), "matched": best, "offset": None}


def run_changes(recorded: list[tuple]) -> dict:
    """At each change of ``run`` in client 0's messages that it received right after the old run's last frame (no gap
    in seq): did every track of that last frame get its lost event in the new run's first frame?"""
    runs, changes, seen, clean, bad = set(), 0, 0, 0, []
    prev = None
    for seq, run, ids, events, _ in recorded:
        runs.add(run)
        if prev is not None and run != prev[1]:
            changes += 1
            if seq == prev[0] + 1:
                seen += 1
                lost = {int(e["id"]) for e in events if e["type"] == "lost"}
                missing = sorted(set(prev[2]) - lost)
                clean += not missing
                if missing:
                    bad.append((run, missing))
        prev = (seq, run, ids)
    return {"runs_seen": len(runs), "changes": changes, "changes_seen": seen, "all_lost_at_change": clean, "not_lost": bad[:5]}


def descendants(pid: int) -> list[int]:
    """Every process below ``pid`` (Chromium's, under chromedriver, under this tool)."""
    children: dict[int, list[int]] = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            children.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


class CpuShare:
    """CPU used between two calls by the server, by this tool and by the other processes it started (the broker,
    chromedriver, Chromium), in % of one core; and the machine's idle share and the share a virtual machine's host
    took for others (steal, /proc/stat)."""

    def __init__(self, server_pid: int):
        self.server_pid = server_pid
        self._a = self._read()

    def _read(self) -> tuple[float, float, float, list[int]]:
        kids = [p for p in descendants(os.getpid()) if p != self.server_pid]
        with open("/proc/stat") as f:
            ticks = list(map(int, f.readline().split()[1:9]))
        return time.monotonic(), cpu_seconds(self.server_pid), cpu_seconds(os.getpid()), kids, ticks, {p: cpu_seconds(p) for p in kids}

    def report(self) -> str:
        t0, srv0, me0, _, ticks0, kids0 = self._a
        t1, srv1, me1, _, ticks1, kids1 = self._read()
        dt = max(t1 - t0, 1e-9)
        others = sum(v - kids0.get(p, 0.0) for p, v in kids1.items())
        d = [b - a for a, b in zip(ticks0, ticks1)]
        idle = 100 * (d[3] + d[4]) / max(sum(d), 1) * (os.cpu_count() or 1)
        steal = 100 * d[7] / max(sum(d), 1) * (os.cpu_count() or 1)
        return (
            f"CPU (% of one core, {os.cpu_count()} cores): server {100 * (srv1 - srv0) / dt:.0f}%, this tool {100 * (me1 - me0) / dt:.0f}%, "
            f"the broker, chromedriver and Chromium {100 * others / dt:.0f}%, idle {idle:.0f}%, stolen by the host {steal:.0f}%"
        )


def cpu_account_line(stats: dict) -> str:
    """The daemon's own CPU account (/stats cpu_ms_per_frame, service/cpu.py): ms of CPU per processed frame by part."""
    per_frame = stats.get("cpu_ms_per_frame") or {}
    if not per_frame:
        return "CPU per frame: not reported"
    parts = ", ".join(f"{part} {ms:.1f}" for part, ms in per_frame.items() if part != "total" and ms >= 0.05)
    line = f"CPU per processed frame (ms, last 10 s): {parts}; total {per_frame.get('total', float('nan')):.1f}"
    waits = ", ".join(f"{part} {ms:.1f}" for part, ms in (stats.get("wait_ms_per_frame") or {}).items() if ms >= 0.05)
    if waits:
        line += f"\n  waiting for a free core per frame (ms): {waits}"
    loop = stats.get("loop_ms_per_frame") or {}
    if loop:
        line += (
            f"\n  the loop's wall time in its steps per frame: {loop['wall']:.1f} ms = {loop['on_core']:.1f} on a core "
            f"+ {loop['waiting_for_core']:.1f} waiting for one + {loop['waiting_for_lock']:.1f} waiting for the interpreter lock"
        )
    return line


class Profiler:
    """py-spy sampling the daemon (it reads the process from outside: nothing in it changes) for ``seconds``,
    its raw collapsed stacks written to ``path``; ``summary`` the functions with the most samples on top.

    py-spy needs ptrace rights over the daemon (root, or kernel.yama.ptrace_scope = 0 for the same user)."""

    def __init__(self, pid: int, seconds: float, path: Path, rate: int = 100):
        exe = shutil.which("py-spy") or str(Path(sys.executable).parent / "py-spy")
        self.path = path
        self.cmd = [exe, "record", "--pid", str(pid), "--duration", str(int(seconds)), "--rate", str(rate)]
        self.cmd += ["--format", "raw", "--threads", "--nonblocking", "--output", str(path)]
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(self.cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

    def wait(self) -> str:
        assert self.proc is not None
        try:
            _, err = self.proc.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            return "py-spy did not finish"
        if self.proc.returncode != 0:
            return f"py-spy failed: {err.decode(errors='replace').strip()[-300:]}"
        return self.summary()

    def summary(self, top: int = 15) -> str:
        """The leaf functions (self time) and the threads with the most samples, as shares of all samples."""
        leaves: dict[str, int] = {}
        threads: dict[str, int] = {}
        total = 0
        for line in self.path.read_text().splitlines():
            stack, _, count = line.rpartition(" ")
            if not count.isdigit():
                continue
            n = int(count)
            frames = stack.split(";")
            total += n
            threads[frames[0]] = threads.get(frames[0], 0) + n
            leaves[frames[-1]] = leaves.get(frames[-1], 0) + n
        if not total:
            return "py-spy: no samples"
        rows = [f"py-spy: {total} samples ({self.path}); self time, % of samples:"]
        rows += [f"  {100 * n / total:5.1f}%  {name}" for name, n in sorted(leaves.items(), key=lambda kv: -kv[1])[:top]]
        rows.append("by thread:")
        rows += [f"  {100 * n / total:5.1f}%  {name}" for name, n in sorted(threads.items(), key=lambda kv: -kv[1])[:8]]
        return "\n".join(rows)


# -- soak --------------------------------------------------------------------------------------------


async def ws_latency(port: int, seconds: float) -> tuple[list[float], int]:
    import websockets

    lat, n = [], 0
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks") as ws:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 5))
            lat.append((time.time() - msg["timestamp"]) * 1e3)
            n += 1
    return lat, n


def soak(args) -> None:
    if args.outlets:
        soak_outlets(args)
        return
    daemon = Daemon(args.source, config=settings_config(args)).start()
    port = daemon.port
    samples = []
    try:
        t0 = time.monotonic()
        while time.monotonic() - t0 < args.duration:
            lat, n = asyncio.run(ws_latency(port, min(args.interval, args.duration)))
            st = http_get_json(port, "/stats")
            samples.append(
                {
                    "t": time.monotonic() - t0,
                    "rss_mb": st["rss_mb"],
                    "processed_fps": st["processed_fps"],
                    "published_fps": st["published_fps"],
                    "ws_p50": pct(lat, 50),
                    "ws_p95": pct(lat, 95),
                    "updates": n,
                    "svc_p50": st["latency_ms_p50"],
                    "svc_p95": st["latency_ms_p95"],
                }
            )
            s = samples[-1]
            print(
                f"t={s['t']:6.0f}s rss={s['rss_mb']:.0f} MB processed={s['processed_fps']:.1f} fps published={s['published_fps']:.1f}/s "
                f"latency capture->client p50={s['ws_p50']:.0f} p95={s['ws_p95']:.0f} ms",
                flush=True,
            )
        final = http_get_json(port, "/stats")
    finally:
        daemon.stop()
    print("\n/stats at the end:")
    print(json.dumps(final, indent=2))
    rss = [s["rss_mb"] for s in samples]
    half = len(rss) // 2
    print(
        f"\nsummary over {args.duration:.0f} s: latency capture->WebSocket client p50 {statistics.median([s['ws_p50'] for s in samples]):.0f} ms, "
        f"p95 {statistics.median([s['ws_p95'] for s in samples]):.0f} ms (median of {len(samples)} windows); "
        f"updates published {statistics.fmean([s['published_fps'] for s in samples]):.1f}/s; "
        f"RSS first {rss[0]:.0f} MB, max {max(rss):.0f} MB, last {rss[-1]:.0f} MB, "
        f"mean of 2nd half - 1st half {statistics.fmean(rss[half:]) - statistics.fmean(rss[:half] or rss):+.1f} MB"
    )


def soak_outlets(args) -> None:
    """The soak with every outlet on; RSS and open fds of the server from /proc; every event looked for at the end."""
    with Outlets(ws=args.ws, streams=args.streams, browser=not args.no_browser, extra=parse_settings(args.set)) as out:
        out.keep_log = args.log
        cfg = out.prepare(args.source)
        daemon = Daemon(args.source, config=cfg, log=out.log).start()
        port, proc = daemon.port, daemon.proc
        samples: list[dict] = []
        try:
            out.attach(port)
            first, t0 = http_get_json(port, "/stats"), time.monotonic()
            cpu = CpuShare(proc.pid)
            rss0, fds0 = proc_usage(proc.pid)
            print(
                f"t=     0s rss={rss0:.0f} MB fds={fds0} (outlets attached: {args.ws} WebSocket clients, {args.streams} streams)",
                flush=True,
            )
            while time.monotonic() - t0 < args.duration and proc.poll() is None:
                time.sleep(max(0.0, min(args.interval, args.duration - (time.monotonic() - t0))))
                st = http_get_json(port, "/stats")
                rss, fds = proc_usage(proc.pid)
                lat = out.ws.take_latencies() if out.ws else []
                dash = out.dashboard.sample() if out.dashboard else ("-", 0)
                s = {
                    "t": time.monotonic() - t0,
                    "rss_mb": rss,
                    "fds": fds,
                    "processed_fps": st["processed_fps"],
                    "camera_fps": st["camera_fps"],
                    "ws_p50": pct(lat, 50),
                    "ws_p95": pct(lat, 95),
                    "runs": st["runs"],
                    "mqtt_connected": st.get("mqtt_connected"),
                    "history_error": st.get("history_error"),
                }
                samples.append(s)
                print(
                    f"t={s['t']:6.0f}s rss={rss:.0f} MB fds={fds} processed={s['processed_fps']:.1f} camera={s['camera_fps']:.1f} fps "
                    f"capture->client p50={s['ws_p50']:.0f} p95={s['ws_p95']:.0f} ms runs={s['runs']} mqtt={s['mqtt_connected']} "
                    f"history_error={s['history_error']} dashboard={dash[0]} ({dash[1]} rows)",
                    flush=True,
                )
            last, t1 = http_get_json(port, "/stats"), time.monotonic()
            cpu_line = cpu.report()
            out.detach()
            tail_stats = http_get_json(port, "/stats")
        finally:
            daemon.stop()  # SIGTERM: MQTT sends what it holds, the history writes its last batch
        if proc.returncode != 0:
            print(f"the server exited with {proc.returncode}: {out.log.read_text()[-1500:]}")
        time.sleep(3.0)  # the subscriber receives the last events
        report_outlets(out, first, last, tail_stats, t1 - t0, samples, (rss0, fds0))
        print(cpu_line)


def report_outlets(out: Outlets, first: dict, last: dict, tail: dict, seconds: float, samples: list[dict], start: tuple) -> None:
    dt = last["uptime_s"] - first["uptime_s"]
    processed = last["frames_processed"] - first["frames_processed"]
    captured = last["frames_captured"] - first["frames_captured"]
    print(f"\nover {seconds:.0f} s with every outlet on:")
    print(
        f"processed {processed / dt:.2f} fps, camera {captured / dt:.2f} fps: {processed / max(captured, 1):.4f} of camera frames "
        f"({last['frames_skipped_busy'] - first['frames_skipped_busy']} skipped busy, {last['frames_failed'] - first['frames_failed']} failed); "
        f"detections {(last['frames_detected'] - first['frames_detected']) / dt:.1f}/s"
    )
    lat = out.ws.all_latencies if out.ws else []
    if samples:
        print(
            f"capture->WebSocket client over all {len(lat)} messages of all clients: p50 {pct(lat, 50):.1f} ms, p95 {pct(lat, 95):.1f} ms "
            f"(windows: median p50 {statistics.median([s['ws_p50'] for s in samples]):.1f}, median p95 {statistics.median([s['ws_p95'] for s in samples]):.1f} ms)"
        )
        rss = [s["rss_mb"] for s in samples]
        fds = [s["fds"] for s in samples]
        half = len(rss) // 2
        print(
            f"server RSS {start[0]:.0f} MB at the start, {max(rss):.0f} MB at most, {rss[-1]:.0f} MB at the end "
            f"(mean of the 2nd half - 1st half {statistics.fmean(rss[half:]) - statistics.fmean(rss[:half] or rss):+.1f} MB); "
            f"open fds {start[1]} at the start, {max(fds)} at most, {fds[-1]} at the end"
        )
    if out.ws:
        w = out.ws.summary()
        published = last["updates_published"] - first["updates_published"]
        print(
            f"WebSocket: {w['clients']} clients received {w['received_min']}..{w['received_max']} updates each ({published} published "
            f"between the first and last /stats); seq gaps {w['gaps_total']} in {w['clients_with_gaps']} clients, {w['backwards']} out of order; "
            f"the server dropped {tail['ws_dropped'] - first['ws_dropped']} for slow clients; client errors {w['errors'][:3]}"
        )
    if out.scraper:
        print(
            f"/metrics scraped every {out.scrape_s:.0f} s: {out.scraper.ok} ok, {out.scraper.failed} failed, p50 {pct(out.scraper.ms, 50):.1f} ms, max {max(out.scraper.ms or [0]):.1f} ms"
        )
    if out.streams:
        print(out.streams.summary())
    if out.browser:
        d = out.dashboard
        print(f"dashboard: 'live' at {getattr(d, 'live', '?')} of {getattr(d, 'samples', '?')} samples" if d else "dashboard: closed")
    hist = history_events(out.history)
    mq = compare_events(hist, out.subscriber.events() if out.subscriber else [])
    print(
        f"events: the history holds {mq['history']} of this invocation (integrity_check {integrity(out.history)}); the MQTT subscriber got "
        f"{mq['received']} ({mq['distinct']} distinct event_ids, {mq['duplicates']} duplicates, {mq['seq_holes']} holes in seq): "
        f"{mq['missing']} of the history's missing there {mq['missing_first']}; mqtt_events_dropped {last.get('mqtt_events_dropped')}, "
        f"history_dropped {last.get('history_dropped')}"
    )
    if out.ws:
        al = align_ws_events(hist, out.ws.recorded)
        rc = run_changes(out.ws.recorded)
        print(
            f"WebSocket client 0's {al['ws_events']} events (of the updates it got): {al['matched']} found in order in the history; "
            f"runs: {last['runs']} by /stats at the end, {rc['runs_seen']} seen by client 0, {rc['changes']} changes of run, "
            f"{rc['changes_seen']} received without a gap: at {rc['all_lost_at_change']} of those every track of the old run's last frame "
            f"got its lost event in the new run's first {rc['not_lost']}"
        )


# -- load --------------------------------------------------------------------------------------------


async def http_worker(port: int, interval: float, end: float, latencies: list[float], errors: list[str]) -> None:
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    request = b"GET /tracks HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n"
    next_at = time.monotonic()
    try:
        while time.monotonic() < end:
            next_at += interval
            t0 = time.perf_counter()
            writer.write(request)
            head = await reader.readuntil(b"\r\n\r\n")
            length = 0
            for line in head.split(b"\r\n"):
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":")[1])
            await reader.readexactly(length)
            if not head.startswith(b"HTTP/1.1 200"):
                errors.append(head.split(b"\r\n")[0].decode())
            latencies.append((time.perf_counter() - t0) * 1e3)
            delay = next_at - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
    finally:
        writer.close()


async def ws_client(port: int, end: float, counts: list[int], frames: list[set]) -> None:
    """Counts the updates received; ``seq`` numbers every published update, so gaps show."""
    import websockets

    seen = set()
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks", max_queue=64) as ws:
        while time.monotonic() < end:
            try:
                msg = await asyncio.wait_for(ws.recv(), max(0.1, end - time.monotonic()))
            except asyncio.TimeoutError:
                break
            seen.add(json.loads(msg)["seq"])
    counts.append(len(seen))
    frames.append(seen)


async def load_phase(port: int, seconds: float, rps: float, connections: int, ws: int):
    latencies, errors, counts, frames = [], [], [], []
    end = time.monotonic() + seconds
    tasks = [ws_client(port, end + 0.5, counts, frames) for _ in range(ws)]
    tasks += [http_worker(port, connections / rps, end, latencies, errors) for _ in range(connections)] if rps else []
    await asyncio.gather(*tasks)
    return latencies, errors, counts, frames


def load(args) -> None:
    if args.outlets:
        load_outlets(args)
        return
    daemon = Daemon(args.source, config=settings_config(args)).start()
    port = daemon.port
    try:
        time.sleep(5)  # settle: sessions warm, the detect interval found
        quiet = stats_delta(port, args.duration)
        loaded = stats_delta(port, during=lambda: asyncio.run(load_phase(port, args.duration, args.rps, args.connections, args.ws)))
    finally:
        daemon.stop()
    latencies, errors, counts, frames = loaded.result
    quiet_fps, loaded_fps = quiet["frames_processed"] / quiet["uptime_s"], loaded["frames_processed"] / loaded["uptime_s"]
    b = loaded.after
    print(
        f"GET /tracks: {len(latencies)} requests in {args.duration:.0f} s = {len(latencies) / args.duration:.0f} req/s over {args.connections} "
        f"connections; latency p50 {pct(latencies, 50):.2f} ms, p99 {pct(latencies, 99):.2f} ms, max {max(latencies):.1f} ms; errors {len(errors)}"
    )
    if counts:
        missing = [max(f) - min(f) + 1 - len(f) for f in frames if f]
        print(
            f"WebSocket: {args.ws} clients, updates received per client min {min(counts)}, median {statistics.median(counts):.0f}; "
            f"updates missed between a client's first and last: max {max(missing)} "
            f"(server dropped {loaded['ws_dropped']} for slow clients)"
        )
    print(f"processed fps: {quiet_fps:.2f} without load, {loaded_fps:.2f} under load ({100 * (loaded_fps / quiet_fps - 1):+.1f}%)")
    print(f"under load: {cpu_account_line(b)}")


def load_outlets(args) -> None:
    """GET /tracks load with every outlet on; the share of camera frames the loop keeps, without load and under it."""
    with Outlets(ws=args.ws, streams=args.streams, browser=not args.no_browser, extra=parse_settings(args.set)) as out:
        out.keep_log = args.log
        cfg = out.prepare(args.source)
        daemon = Daemon(args.source, config=cfg, log=out.log).start()
        port, proc = daemon.port, daemon.proc
        try:
            out.attach(port)
            time.sleep(5)  # settle: sessions warm, the clients connected
            quiet = stats_delta(port, args.duration)
            a, b = quiet.before, quiet.after
            cpu = CpuShare(proc.pid)
            profiler = Profiler(proc.pid, args.duration, args.profile) if args.profile else None
            if profiler is not None:
                profiler.start()
            latencies, errors, _, _ = asyncio.run(load_phase(port, args.duration, args.rps, args.connections, 0))
            c = http_get_json(port, "/stats")
            cpu_line = cpu.report()
            profile = profiler.wait() if profiler is not None else None
            out.detach()
            tail = http_get_json(port, "/stats")
        finally:
            daemon.stop()
        time.sleep(3.0)
        q_fps, q_share, q_skipped = frame_share(a, b)
        l_fps, l_share, l_skipped = frame_share(b, c)
        rps = len(latencies) / (c["uptime_s"] - b["uptime_s"])
        p99 = pct(latencies, 99)
        print(
            f"\nGET /tracks: {len(latencies)} requests = {rps:.0f} req/s over {args.connections} connections (asked {args.rps:.0f}); "
            f"latency p50 {pct(latencies, 50):.2f} ms, p99 {p99:.2f} ms, max {max(latencies):.1f} ms; errors {len(errors)}; "
            f"p99 <= 20 ms: {'yes' if p99 <= 20 else 'NO'}"
        )
        print(
            f"loop: without load processed {q_fps:.2f} fps = {q_share:.4f} of camera frames ({q_skipped} skipped); under load "
            f"{l_fps:.2f} fps = {l_share:.4f} ({l_skipped} skipped); >= 0.97 under load: {'yes' if l_share >= 0.97 else 'NO'}"
        )
        print(
            f"server dropped {c['ws_dropped'] - b['ws_dropped']} WebSocket updates for slow clients under load, {b['ws_dropped'] - a['ws_dropped']} without"
        )
        report_outlets(out, a, c, tail, c["uptime_s"] - a["uptime_s"], [], (float("nan"), 0))
        print(f"under load: {cpu_line}")
        print(f"without load: {cpu_account_line(b)}")
        print(f"under load: {cpu_account_line(c)}")
        if profile is not None:
            print(profile)


# -- views ---------------------------------------------------------------------------------------------


async def view_rounds(port: int, clients: int, rounds: int, size: str) -> tuple[list[int], list[float]]:
    """``rounds`` times, ``clients`` /view.jpg requests at once (each in another direction), each round once all came back."""
    import httpx

    w, h = size.split("x")
    codes, latencies = [], []
    async with httpx.AsyncClient(base_url=f"http://127.0.0.1:{port}", timeout=60, limits=httpx.Limits(max_connections=clients)) as client:

        async def one(k: int) -> None:
            t0 = time.perf_counter()
            r = await client.get(f"/view.jpg?yaw={(k * 37) % 360 - 180}&pitch={(k % 7) * 10 - 30}&fov=90&w={w}&h={h}")
            codes.append(r.status_code)
            latencies.append((time.perf_counter() - t0) * 1e3)

        for r in range(rounds):
            await asyncio.gather(*(one(r * clients + k) for k in range(clients)))
    return codes, latencies


async def latency_during(port: int, work) -> tuple[list[float], object]:
    """Capture->WebSocket latencies received while ``work`` runs, and its result."""
    import websockets

    lat: list[float] = []
    async with websockets.connect(f"ws://127.0.0.1:{port}/ws/tracks") as ws:

        async def listen() -> None:
            while True:
                msg = json.loads(await ws.recv())
                lat.append((time.time() - msg["timestamp"]) * 1e3)

        listener = asyncio.create_task(listen())
        try:
            result = await work
        finally:
            listener.cancel()
    return lat, result


def views(args) -> None:
    daemon = Daemon(args.source, config=settings_config(args)).start()
    port = daemon.port
    try:
        time.sleep(5)  # settle
        a = http_get_json(port, "/stats")
        quiet_lat, _ = asyncio.run(latency_during(port, asyncio.sleep(args.quiet)))
        b = http_get_json(port, "/stats")
        loaded_lat, (codes, view_ms) = asyncio.run(latency_during(port, view_rounds(port, args.clients, args.rounds, args.size)))
        c = http_get_json(port, "/stats")
    finally:
        daemon.stop()
    q_fps, q_share, q_skipped = frame_share(a, b)
    l_fps, l_share, l_skipped = frame_share(b, c)
    by_code = {k: codes.count(k) for k in sorted(set(codes))}
    print(
        f"without views ({args.quiet:.0f} s): processed {q_fps:.1f} fps, {100 * q_share:.1f}% of captured frames, {q_skipped} skipped, "
        f"capture->WebSocket p50 {pct(quiet_lat, 50):.0f} ms p95 {pct(quiet_lat, 95):.0f} ms"
    )
    print(
        f"{args.rounds} rounds of {args.clients} views {args.size} at once ({c['uptime_s'] - b['uptime_s']:.1f} s): processed {l_fps:.1f} fps, "
        f"{100 * l_share:.1f}% of captured frames, {l_skipped} skipped, capture->WebSocket p50 {pct(loaded_lat, 50):.0f} ms "
        f"p95 {pct(loaded_lat, 95):.0f} ms; answers {by_code}; view latency p50 {pct(view_ms, 50):.0f} ms p95 {pct(view_ms, 95):.0f} ms; "
        f"renders {c.get('renders')} shared {c.get('renders_shared')} refused {c.get('renders_refused')}"
    )
    print(f"ratio loaded/quiet processed fps {l_fps / q_fps:.3f}")


def parse_settings(items: list[str] | None) -> dict[str, dict]:
    """``--set section.key=value`` (repeated) as config sections; true/false, integers and numbers are typed."""
    sections: dict[str, dict] = {}
    for item in items or []:
        key, sep, raw = item.partition("=")
        section, dot, name = key.partition(".")
        if not (sep and dot and section and name):
            raise SystemExit(f"--set {item!r}: give section.key=value")
        value: object = raw
        if raw.lower() in ("true", "false"):
            value = raw.lower() == "true"
        else:
            for kind in (int, float):
                try:
                    value = kind(raw)
                    break
                except ValueError:
                    pass
        sections.setdefault(section, {})[name] = value
    return sections


_SETTINGS_DIRS: list[tempfile.TemporaryDirectory] = []  # removed at exit


def settings_config(args) -> Path | None:
    """A config file with the ``--set`` values (None without any), in a temp folder removed when the tool exits."""
    sections = parse_settings(getattr(args, "set", None))
    if not sections:
        return None
    folder = tempfile.TemporaryDirectory(prefix="service-check-")
    _SETTINGS_DIRS.append(folder)
    return write_toml(Path(folder.name) / "appliance.toml", sections)


def add_outlet_options(p: argparse.ArgumentParser, ws: bool = True) -> None:
    p.add_argument(
        "--outlets",
        action="store_true",
        help="MQTT to a real broker, the history, /metrics, WebSocket clients, follow streams, the dashboard",
    )
    if ws:
        p.add_argument("--ws", type=int, default=50, help="with --outlets: WebSocket clients")
    p.add_argument("--streams", type=int, default=4, help="with --outlets: follow streams")
    p.add_argument("--no-browser", action="store_true", help="with --outlets: no dashboard in Chromium")
    p.add_argument("--log", type=Path, help="with --outlets: copy the daemon's log (WARNING and above) here at the end")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="mode", required=True)
    default_source = str(ROOT.parent / "shared" / "media" / "app360_meeting.mp4")
    s = sub.add_parser("soak")
    s.add_argument("--source", default=default_source)
    s.add_argument("--duration", type=float, default=600.0)
    s.add_argument("--interval", type=float, default=20.0)
    add_outlet_options(s)
    s.set_defaults(func=soak)
    ld = sub.add_parser("load")
    ld.add_argument("--source", default=default_source)
    ld.add_argument("--duration", type=float, default=30.0)
    ld.add_argument("--rps", type=float, default=500.0)
    ld.add_argument("--connections", type=int, default=8)
    ld.add_argument("--ws", type=int, default=50)
    add_outlet_options(ld, ws=False)
    ld.add_argument("--profile", type=Path, help="with --outlets: sample the daemon with py-spy under load, raw stacks to this file")
    ld.set_defaults(func=load)
    vw = sub.add_parser("views")
    vw.add_argument("--source", default=default_source)
    vw.add_argument("--clients", type=int, default=40)
    vw.add_argument("--rounds", type=int, default=5)
    vw.add_argument("--size", default="1920x1080")
    vw.add_argument("--quiet", type=float, default=10.0, help="seconds measured without views first")
    for sp in (s, ld, vw):
        sp.add_argument(
            "--set",
            action="append",
            metavar="SECTION.KEY=VALUE",
            help="a config value for the daemon, e.g. --set pipeline.detection=inline --set pipeline.target_fps=15 (the former defaults)",
        )
    vw.set_defaults(func=views)
    args = p.parse_args()
    args.func(args)


if __name__ == "__main__":
    main()
