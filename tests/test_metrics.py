"""GET /metrics: Prometheus's text format, parsed by Prometheus's own parser; the same token rules."""

from __future__ import annotations

from fastapi.testclient import TestClient
from prometheus_client.parser import text_string_to_metric_families
from service_helpers import fast_service, wait_for

from appliance.service.api import create_app


def scrape(c, **kw) -> dict:
    r = c.get("/metrics", **kw)
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    return {
        s.name + "".join(f"{{{k}={v}}}" for k, v in sorted(s.labels.items())): s.value
        for fam in text_string_to_metric_families(r.text)
        for s in fam.samples
    }


def test_metrics_in_the_exposition_format():
    svc = fast_service()
    with TestClient(create_app(svc)) as c:
        assert wait_for(lambda: svc.figures.frames_processed > 10, timeout=10)
        m = scrape(c)
        assert m["appliance_frames_processed_total"] >= 10
        assert m["appliance_processed_fps"] > 0
        # the process's own figures, by prometheus-client's process collector, and /stats' RSS from the same
        assert m["process_resident_memory_bytes"] > 10e6 and m["process_open_fds"] > 0 and m["process_cpu_seconds_total"] > 0
        assert 10 < c.get("/stats").json()["rss_mb"] < 1e5
        assert m["appliance_stage_seconds_count{stage=track}"] >= 10
        assert m["appliance_capture_to_publish_seconds_count"] >= 10
        assert m["appliance_up"] == 0.0  # the synthetic scene and the motion fallback: degraded, said
        later = scrape(c)
        assert later["appliance_frames_processed_total"] >= m["appliance_frames_processed_total"]


def test_metrics_need_the_token():
    svc = fast_service()
    with TestClient(create_app(svc, token="s3cret")) as c:
        assert c.get("/metrics").status_code == 401
        assert "appliance_up" in scrape(c, headers={"Authorization": "Bearer s3cret"})


def test_what_the_views_drop_is_counted_in_stats_and_metrics():
    """coverage "below" with the red stand-in: a red floor fills the nadir's views, boxes no person can be."""
    from service_helpers import fast_config

    from appliance.devkit.blobs import frame_with_red, red_detector

    cfg = fast_config(detection={"coverage": "below"})
    det = red_detector(cfg)
    svc = fast_service(cfg, detector=det)
    floor = frame_with_red([(0, 610, 1280, 110)])  # below pitch -65: every nadir view is red from edge to edge
    for k in range(3):
        svc.pipeline.process(floor, k, k / 15.0)
    st = svc.stats()
    assert st.view_boxes_dropped["size"] > 0 and st.view_boxes_dropped == det.rejected
    body = svc.stats().as_dict()
    assert body["view_boxes_dropped"]["size"] == st.view_boxes_dropped["size"] and body["zoomed_views"] == det.zoomed
    with TestClient(create_app(svc)) as c:
        m = scrape(c)
    assert m["appliance_view_boxes_dropped_total{rule=size}"] >= st.view_boxes_dropped["size"]
    assert "appliance_zoomed_views_total" in m and "appliance_detections_above_total" in m


def test_the_band_reports_no_view_boxes():
    st = fast_service().stats()
    assert st.view_boxes_dropped == {} and st.zoomed_views == 0
