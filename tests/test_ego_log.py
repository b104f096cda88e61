"""pipeline.ego_log: the camera's motion per frame as CSV (``appliance track --ego-out``)."""

from __future__ import annotations

import csv

import pytest

from appliance.cli import main
from appliance.pipeline import EgoMotion
from appliance.pipeline.ego_log import EGO_CSV_COLUMNS, EGO_CSV_HEADER, ego_csv_log, ego_csv_row
from appliance.rotation import ypr_to_matrix


def test_a_row_has_the_turn_the_orientation_and_a_reason_without_commas():
    ego = EgoMotion(
        rotation=ypr_to_matrix(1.5),
        orientation=ypr_to_matrix(30.0, 2.0, -1.0),
        source="image",
        reliable=True,
        reason="few features, blurred",
        rate_dps=45.0,
        estimate_ms=3.25,
    )
    row = ego_csv_row(7, ego)
    assert row.endswith("\n")
    values = dict(zip(EGO_CSV_COLUMNS, row.rstrip("\n").split(",")))
    assert len(row.split(",")) == len(EGO_CSV_COLUMNS)
    assert values["frame"] == "7" and values["source"] == "image" and values["reliable"] == "1"
    assert float(values["d_yaw"]) == pytest.approx(1.5, abs=1e-4) and float(values["d_pitch"]) == pytest.approx(0.0, abs=1e-4)
    assert [float(values[k]) for k in ("yaw", "pitch", "roll")] == pytest.approx([30.0, 2.0, -1.0], abs=1e-3)
    assert values["rate_dps"] == "45.00" and values["estimate_ms"] == "3.25" and values["reason"] == "few features; blurred"


def test_the_log_writes_a_header_then_a_row_per_frame(tmp_path):
    path = tmp_path / "sub" / "ego.csv"
    with ego_csv_log(path) as write:
        write(1, EgoMotion())
        write(2, EgoMotion(rotation=ypr_to_matrix(-2.0), orientation=ypr_to_matrix(-2.0), source="external"))
    text = path.read_text()
    assert text.startswith(EGO_CSV_HEADER)
    rows = list(csv.DictReader(text.splitlines()))
    assert [r["frame"] for r in rows] == ["1", "2"] and rows[0]["source"] == "off" and rows[0]["reliable"] == "0"
    assert float(rows[1]["yaw"]) == pytest.approx(-2.0, abs=1e-3) and rows[1]["reason"] == ""


def test_without_a_path_the_log_does_nothing(tmp_path):
    with ego_csv_log(None) as write:
        write(1, EgoMotion())
    with ego_csv_log("") as write:
        write(1, EgoMotion())
    assert list(tmp_path.iterdir()) == []


def test_track_writes_the_ego_csv(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[source]\nuri = "synthetic"\n[detector]\nbackend = "motion"\n[reid]\nenabled = false\n')
    out = tmp_path / "ego.csv"
    args = ["track", "--config", str(cfg), "--source", "synthetic", "--max-frames", "5", "--output", str(tmp_path / "t.txt")]
    assert main([*args, "--ego-out", str(out)]) == 0
    rows = list(csv.DictReader(out.read_text().splitlines()))
    assert [r["frame"] for r in rows] == ["1", "2", "3", "4", "5"] and list(rows[0]) == list(EGO_CSV_COLUMNS)
    assert f"-> {out}" in capsys.readouterr().out
