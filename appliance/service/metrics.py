"""Prometheus metrics of the service (GET /metrics, the text exposition format).

Rates, counts and states are read from the service when Prometheus scrapes; only the
per-stage latency histograms are observed on the loop (a microsecond each). Each
Service has its own registry: no process-wide state.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import TYPE_CHECKING, Protocol

from prometheus_client import CollectorRegistry, Histogram, ProcessCollector, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric
from prometheus_client.registry import Collector

if TYPE_CHECKING:
    from ..pipeline import FrameTimes
    from .stats import ServiceStats

#: seconds: from a few ms (tracking) to past a frame budget (a slow detector)
STAGE_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.02, 0.033, 0.05, 0.075, 0.1, 0.15, 0.25, 0.5, 1.0)

GAUGES = {
    "camera_fps": "frames per second from the camera",
    "processed_fps": "frames per second the loop processes",
    "published_fps": "updates per second published",
    "tracks": "tracks in the latest update",
    "ws_clients": "WebSocket clients",
    "detect_interval": "the loop detects every k-th frame",
}
COUNTERS = {
    "frames_captured": "frames read from the camera",
    "frames_processed": "frames processed",
    "frames_skipped": "frames left out (loop busy or over the target rate)",
    "frames_not_detected": "frames carried on the prediction without detection",
    "frames_corrupt": "frames that could not be decoded",
    "detections_above": "boxes dropped for lying above detection.max_pitch_deg in the world",
    "reconnects": "times the camera was reopened",
    "runs": "continuous stretches of input: a loop, a camera back after a long gap or a new frame size begins the next",
    "updates_published": "updates published",
}
#: the outlets' figures, where the outlet is configured: metric name -> (the outlet's field, help)
MQTT_GAUGES = {
    "mqtt_connected": ("connected", "1 while connected to the MQTT broker"),
    "mqtt_queue": ("queue", "MQTT events waiting to be sent or acknowledged"),
}
MQTT_COUNTERS = {
    "mqtt_messages_sent": ("messages_sent", "MQTT messages sent"),
    "mqtt_events_dropped": ("events_dropped", "MQTT events dropped while the broker was away (oldest first)"),
}
HISTORY_GAUGES = {
    "history_queue": ("queue", "updates waiting for the history writer"),
    "history_bytes": ("bytes", "size of the history database"),
}
HISTORY_COUNTERS = {
    "history_rows_written": ("rows_written", "rows written to the history"),
    "history_dropped": ("dropped", "updates the history writer could not take"),
}


class ServiceFigures(Protocol):
    """What is read at scrape time: loop.Service is one (a protocol, so that loop, which builds this, stays above)."""

    def stats(self) -> ServiceStats: ...

    def health(self) -> dict: ...

    def cpu_totals(self) -> tuple[dict[str, float], dict[str, float]]: ...


class ServiceMetrics(Collector):
    """The service's figures for Prometheus, plus the latency histograms the loop feeds."""

    def __init__(self, service: ServiceFigures):
        self.service = service
        self.registry = CollectorRegistry(auto_describe=True)
        self.stage = Histogram(
            "appliance_stage_seconds", "time per frame by stage", ["stage"], buckets=STAGE_BUCKETS, registry=self.registry
        )
        self.latency = Histogram(
            "appliance_capture_to_publish_seconds", "from capture to publication", buckets=STAGE_BUCKETS, registry=self.registry
        )
        self.registry.register(self)
        # the process's own figures, with the names every Prometheus exporter uses (process_resident_memory_bytes,
        # process_cpu_seconds_total, process_open_fds, ...), read from /proc at scrape time
        ProcessCollector(registry=self.registry)

    def observe(self, times: FrameTimes, detected: bool, latency_s: float) -> None:
        if detected:
            self.stage.labels("detect").observe(times.detect_ms / 1e3)
            self.stage.labels("reid").observe(times.reid_ms / 1e3)
        self.stage.labels("track").observe(times.track_ms / 1e3)
        self.latency.observe(max(0.0, latency_s))

    def describe(self) -> list[Metric]:
        """Nothing up front: the figures are read at scrape time (and the service may not be built yet)."""
        return []

    def collect(self) -> Iterator[Metric]:
        st = self.service.stats()
        for key, doc in GAUGES.items():
            yield GaugeMetricFamily(f"appliance_{key}", doc, value=float(getattr(st, key) or 0.0))
        for key, doc in COUNTERS.items():
            yield CounterMetricFamily(f"appliance_{key}", doc, value=float(getattr(st, key) or 0))
        for outlet, gauges, counters in ((st.mqtt, MQTT_GAUGES, MQTT_COUNTERS), (st.history, HISTORY_GAUGES, HISTORY_COUNTERS)):
            if outlet is None:  # not configured
                continue
            for name, (field, doc) in gauges.items():
                if (value := getattr(outlet, field)) is not None:
                    yield GaugeMetricFamily(f"appliance_{name}", doc, value=float(value))
            for name, (field, doc) in counters.items():
                yield CounterMetricFamily(f"appliance_{name}", doc, value=float(getattr(outlet, field)))
        if st.view_boxes_dropped:  # beyond the band: what the rules and the second look dropped, by rule
            dropped = CounterMetricFamily(
                "appliance_view_boxes_dropped", "view boxes beyond the band dropped as no person, by rule", labels=["rule"]
            )
            for rule, n in st.view_boxes_dropped.items():
                dropped.add_metric([rule], float(n))
            yield dropped
            yield CounterMetricFamily("appliance_zoomed_views", "view boxes looked at again, zoomed in", value=float(st.zoomed_views))
        cpu, waits = self.service.cpu_totals()
        if cpu:  # by part, so that rate() gives each part's cores and rate() / rate(frames_processed) its CPU per frame
            seconds = CounterMetricFamily("appliance_cpu_seconds", "CPU seconds by part of the daemon (service/cpu.py)", labels=["part"])
            for part, value in cpu.items():
                if part != "total":  # process_cpu_seconds_total is the total
                    seconds.add_metric([part], value)
            yield seconds
        if waits:  # runnable with no core free: beside the CPU, whether the machine is short of cores (service/cpu.py)
            waited = CounterMetricFamily(
                "appliance_cpu_wait_seconds", "seconds the daemon's threads waited for a free core, by part", labels=["part"]
            )
            for part, value in waits.items():
                waited.add_metric([part], value)
            yield waited
        health = self.service.health()
        yield GaugeMetricFamily("appliance_up", "1 when healthy, 0 when degraded", value=1.0 if health["status"] == "ok" else 0.0)
        yield GaugeMetricFamily("appliance_camera_connected", "1 while frames come", value=1.0 if health["camera_connected"] else 0.0)

    def exposition(self) -> bytes:
        return generate_latest(self.registry)
