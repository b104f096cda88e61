"""The API's render pool: bounded, below the loop's priority, one rendering per picture."""

from __future__ import annotations

import os
import threading

import pytest
from fastapi.testclient import TestClient
from service_helpers import fast_config, fast_service, wait_for

from appliance.service.api import create_app
from appliance.service.renders import RenderPool


def test_a_full_pool_refuses_and_frees_its_places_when_done():
    pool = RenderPool(workers=1, queue=1, nice=0)
    gate = threading.Event()
    try:
        first = pool.submit("a", lambda: gate.wait(10) and b"a")
        second = pool.submit("b", lambda: b"b")
        assert first is not None and second is not None
        assert pool.submit("c", lambda: b"c") is None  # one running, one waiting: full
        assert pool.submit("a", lambda: b"other") is first  # the same picture in the making is shared, not refused
        assert pool.refused == 1 and pool.shared == 1
        gate.set()
        assert first.result(10) == b"a" and second.result(10) == b"b"
        assert wait_for(lambda: pool.busy == 0, timeout=5)
        third = pool.submit("c", lambda: b"c")
        assert third is not None and third.result(10) == b"c"
        again = pool.submit("a", lambda: b"made twice")
        assert again is not None and again.result(1) == b"a"  # kept: not made again
        assert pool.rendered == 3
    finally:
        gate.set()
        pool.close()


def test_a_failed_picture_is_not_kept_and_the_error_reaches_the_caller():
    pool = RenderPool(workers=1, queue=0, nice=0)
    try:

        def broken() -> bytes:
            raise ValueError("bad frame")

        f = pool.submit("x", broken)
        assert f is not None
        with pytest.raises(ValueError, match="bad frame"):
            f.result(5)
        assert wait_for(lambda: pool.busy == 0, timeout=5)
        g = pool.submit("x", lambda: b"ok")
        assert g is not None and g.result(5) == b"ok"
    finally:
        pool.close()


@pytest.mark.skipif(not hasattr(os, "getpriority"), reason="thread priorities are a POSIX feature")
def test_render_threads_run_below_the_loop():
    pool = RenderPool(workers=1, queue=0, nice=12)
    try:
        f = pool.submit("p", lambda: str(os.getpriority(os.PRIO_PROCESS, threading.get_native_id())).encode())
        assert f is not None
        assert int(f.result(5)) == max(12, os.getpriority(os.PRIO_PROCESS, 0))
    finally:
        pool.close()


@pytest.mark.parametrize("workers,queue", [(0, 1), (1, -1)])
def test_bad_pool_sizes_are_refused(workers, queue):
    with pytest.raises(ValueError, match="render pool"):
        RenderPool(workers=workers, queue=queue)


def test_past_the_pool_a_view_is_503_with_retry_after():
    cfg = fast_config(views={"render_workers": 1, "render_queue": 0})
    svc = fast_service(cfg)
    with TestClient(create_app(svc)) as client:
        assert wait_for(lambda: svc.published is not None, timeout=20)
        pool: RenderPool = client.app.state.renders
        gate = threading.Event()
        blocker = pool.submit("held", lambda: gate.wait(10) and b"")
        try:
            r = client.get("/view.jpg?yaw=10&w=64&h=48")
            assert r.status_code == 503 and r.headers["retry-after"] == "1"
            assert "try again" in r.json()["detail"]
            assert client.get("/stats").json()["renders_refused"] >= 1
        finally:
            gate.set()
        assert blocker is not None and blocker.result(10) is not None
        assert wait_for(lambda: pool.busy == 0, timeout=5)
        r = client.get("/view.jpg?yaw=10&w=64&h=48")
        assert r.status_code == 200 and r.headers["content-type"] == "image/jpeg"
        snap = client.get("/snapshot.jpg?raw=1")
        assert snap.status_code == 200 and int(snap.headers["x-seq"]) >= 1 and int(snap.headers["x-frame"]) >= 0


def test_bad_render_settings_are_a_config_error():
    from appliance.errors import ConfigError

    with pytest.raises(ConfigError, match="views.render_workers"):
        fast_config(views={"render_workers": 0})
