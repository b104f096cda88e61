"""The CPU account by part: the kernel's per-thread counters grouped by thread name, per processed frame."""

from __future__ import annotations

import threading
import time

import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_service, wait_for

from appliance.service.api import create_app
from appliance.service.cpu import CpuAccount, _schedstat_wait_seconds, part_of, process_seconds

pytestmark = pytest.mark.skipif(process_seconds() is None, reason="no /proc here: the account needs Linux")


def test_threads_count_for_their_part_by_name():
    assert part_of("processing") == "loop"
    assert part_of("sections_3") == "detection" and part_of("reid_0") == "detection"
    assert part_of("render_1") == "pictures"
    assert part_of("MainThread") == "http" and part_of("AnyIO worker thread") == "http"
    assert part_of("paho-mqtt-client-appliance-7") == "mqtt" and part_of("mqtt") == "mqtt"
    assert part_of("foxglove-server") == "foxglove" and part_of("foxglove-record") == "record"
    assert part_of("renderer") == "other" and part_of("Thread-3") == "other"


def _spin(seconds: float, done: threading.Event, release: threading.Event) -> None:
    end = time.thread_time() + seconds
    while time.thread_time() < end:
        pass
    done.set()
    release.wait(10)


def test_a_busy_thread_is_counted_for_its_part_and_kept_after_it_ends():
    account = CpuAccount(every_s=0.0)
    done, release = threading.Event(), threading.Event()
    worker = threading.Thread(target=_spin, args=(0.3, done, release), name="detection")
    worker.start()
    account.sample(frames=0)
    assert done.wait(10)
    account.sample(frames=5)
    release.set()
    worker.join()
    account.sample(frames=10)  # the thread has ended: its time stays with detection
    per_frame = account.per_frame_ms()
    assert per_frame["detection"] == pytest.approx(30.0, abs=8.0)  # about 0.3 s over 10 frames
    # the process's and the threads' counters are read in clock ticks (10 ms) apart: one tick over the 10 frames
    assert per_frame["total"] >= per_frame["detection"] - 1.01
    before = account.totals()
    account.sample(frames=20)
    after = account.totals()
    assert after["detection"] >= before["detection"] > 0.2  # a counter: never goes back
    assert list(per_frame)[-1] == "total"


def _spin_wall(seconds: float, busy: list[float], release: threading.Event, go: threading.Event) -> None:
    go.wait(30)  # asleep until the first sample is taken: spinning, the three could starve the main thread past it
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        pass
    busy.append(time.perf_counter() - t0)
    release.wait(10)  # alive until sampled: a thread's last reading is what it keeps once ended


needs_schedstat = pytest.mark.skipif(
    _schedstat_wait_seconds("/proc/self/schedstat") is None, reason="this kernel keeps no scheduler statistics (schedstat)"
)


@needs_schedstat
def test_a_loop_that_shares_the_interpreter_lock_is_seen_waiting_for_it():
    """Three Python threads that never sleep share one lock: the loop's wall time is split into on a core,
    waiting for a core and waiting for the lock, and the three add up to it."""
    busy: list[float] = []
    account = CpuAccount(every_s=0.0, loop_busy=lambda: busy[0] if busy else 0.0)
    release, go = threading.Event(), threading.Event()
    names = ("processing", "detection", "render_0")
    threads = [threading.Thread(target=_spin_wall, args=(1.0, busy if n == "processing" else [], release, go), name=n) for n in names]
    for t in threads:
        t.start()
    account.sample(frames=0)
    go.set()
    assert wait_for(lambda: len(busy) > 0, timeout=30, step=0.001)  # the loop's thread has spun its second
    account.sample(frames=10)
    release.set()
    for t in threads:
        t.join()
    loop = account.loop_ms_per_frame()
    waits = account.wait_ms_per_frame()
    assert set(loop) == {"wall", "on_core", "waiting_for_core", "waiting_for_lock"}
    assert loop["wall"] == pytest.approx(100.0, abs=10.0)  # the whole spin (1 s) over 10 frames
    assert loop["on_core"] < 0.8 * loop["wall"]  # it held the lock for about a third of the time
    assert loop["waiting_for_core"] + loop["waiting_for_lock"] > 0.2 * loop["wall"]
    assert loop["on_core"] + loop["waiting_for_core"] + loop["waiting_for_lock"] >= 0.95 * loop["wall"]
    assert waits["loop"] == pytest.approx(loop["waiting_for_core"], abs=0.01)
    assert account.wait_totals()["loop"] >= 0


def test_samples_are_taken_at_most_once_a_period():
    account = CpuAccount(every_s=60.0)
    assert account.sample(frames=0) is not None
    assert account.sample(frames=5) is None
    assert account.per_frame_ms() == {}  # one sample: no span yet


def test_the_service_reports_cpu_per_frame_by_part():
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: len(c.get("/stats").json()["cpu_ms_per_frame"]) > 0, timeout=30, step=0.3)
        stats = c.get("/stats").json()
        per_frame, cores = stats["cpu_ms_per_frame"], stats["cpu_cores"]
        assert per_frame["loop"] > 0 and per_frame["capture"] >= 0
        parts = sum(v for k, v in per_frame.items() if k != "total")
        assert per_frame["total"] == pytest.approx(parts, rel=0.05, abs=0.05)
        assert 0 < cores["total"] <= 2.5  # a share of a core per part; this machine has few
        metrics = c.get("/metrics").text
        assert 'appliance_cpu_seconds_total{part="loop"}' in metrics
        if _schedstat_wait_seconds("/proc/self/schedstat") is not None:
            assert 'appliance_cpu_wait_seconds_total{part="loop"}' in metrics
            assert "loop" in stats["wait_ms_per_frame"]
            assert set(stats["loop_ms_per_frame"]) == {"wall", "on_core", "waiting_for_core", "waiting_for_lock"}
            assert stats["loop_ms_per_frame"]["wall"] > 0
