"""The benchmarks run and report what they say (figures are for people to read, not asserted)."""

import json

from appliance.cli import main


def run_json(capsys, args):
    assert main(args) == 0
    out = capsys.readouterr().out
    return json.loads(out[out.index("{") :])


def test_bench_detect(capsys, yolox_path, meeting_clip):
    r = run_json(capsys, ["bench", "detect", "--frames", "4", "--json"])
    assert set(r["variants"]) == {"sequential", "batch", "threads", "baseline (whole band)"}
    v = r["variants"]["threads"]
    assert v["total_ms"] > 0 and v["inference_ms"] > 0 and v["speedup_vs_sequential"] > 0
    assert r["variants"]["sequential"]["speedup_vs_sequential"] == 1.0


def test_bench_detect_compares_coverages(capsys, yolox_path, meeting_clip):
    r = run_json(capsys, ["bench", "detect", "--frames", "3", "--coverage", "below", "--json"])
    assert list(r["variants"]) == ["band", "below"]  # the band is always the baseline
    band, below = r["variants"]["band"], r["variants"]["below"]
    assert band["inputs"] == 6 and below["inputs"] == 20 and band["cost_vs_band"] == 1.0 and below["cost_vs_band"] > 1.0
    assert main(["bench", "detect", "--coverage", "everywhere"]) == 2
    assert "choose from band, below, sphere" in capsys.readouterr().err


def test_bench_track(capsys):
    r = run_json(capsys, ["bench", "track", "--people", "5", "--frames", "40", "--reid-repeats", "1", "--json"])
    t = r["tracker"]["5"]
    assert t["ours_mean_ms"] > 0 and 0 < t["embedded_fraction"] <= 1


def test_bench_stitch(capsys):
    r = run_json(capsys, ["bench", "stitch", "--frames", "2", "--repeats", "1", "--json"])
    assert set(r) == {"1440x720 -> 1280x720", "3840x1920 -> 3840x1920"}
    assert all(v["ours_nearest_ms"] > 0 and v["ours_blended_ms"] > 0 for v in r.values())
