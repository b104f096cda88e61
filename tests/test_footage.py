"""The footage suite (evaluation/footage.py): the subsets by region and distance, ghosts, time to a track, and a
real annotated clip tracked end to end."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import need_shared

from appliance.cli import main
from appliance.config import ApplianceConfig
from appliance.evaluation import footage

W, H = 1280, 640  # 0.28125 degrees a pixel both ways


def rows(*boxes):
    """MOT rows (frame, id, x, y, w, h, conf) from (frame, id, x, y, w, h)."""
    return np.array([(*b, 1.0) for b in boxes], dtype=np.float64).reshape(-1, 7)


def test_regions_by_the_box_centre_pitch():
    # centres at pitch +60 (row 53), 0 (row 320) and -60 (row 587) of a 640-row panorama
    boxes = np.array([[0, 33, 10, 40], [0, 300, 10, 40], [0, 567, 10, 40]], dtype=float)
    assert list(footage.box_regions(boxes, H, 40.0, -40.0)) == ["above", "level", "below"]


def test_distances_by_angular_height():
    heights_deg = np.array([40.0, 29.0, 20.0, 14.0])
    boxes = np.stack([np.zeros(4), np.full(4, 100.0), np.full(4, 20.0), heights_deg / 180.0 * H], axis=1)
    assert list(footage.box_distances(boxes, H)) == ["near", "mid", "mid", "far"]


def test_matching_is_one_to_one_and_wraps_the_seam():
    gt = np.array([[1270.0, 300, 40, 80], [600, 300, 40, 80]])
    res = np.array([[-8.0, 300, 40, 80], [603, 302, 40, 80], [605, 300, 40, 80]])
    m = footage.match_frame(gt, res, W)
    assert m[0] == 0  # across the seam
    assert sorted(m[1:].tolist()) == [-1, 1]  # one of the two near copies is the person's, the other matches nobody


def test_a_box_across_the_seam_is_scored_by_its_part_on_the_annotated_side():
    # the person spans 1255..1300 (wrapping to 20); the annotation boxed only the left edge's part, 1..20
    gt = rows((1, 1, 1, 309, 19, 43), (2, 1, 1, 309, 19, 43))
    res = rows((1, 5, 1255, 309, 45, 43), (2, 5, -25, 309, 45, 43))
    assert footage.match_frame(gt[:1, 2:6], res[:1, 2:6], W)[0] == -1  # whole, the box does not match (IoU 0.42)
    cut = footage.cut_at_seam(gt, res, W)
    assert cut[:, 2:6].tolist() == [[0.0, 309, 20, 43], [0.0, 309, 20, 43]]
    clip = footage.Clip("t", Path("video.mp4"), Path("gt.txt"), 25.0)
    by, *_ = footage.score_clip(clip, gt, res, (W, H), 2, (40.0, -40.0))
    row = footage._row(by["all"])
    assert row is not None and row["MOTA"] == pytest.approx(100.0)
    # with the annotation at the right edge, the other part; with none at an edge, the box stays whole
    right = rows((1, 1, 1258, 309, 22, 43))
    assert footage.cut_at_seam(right, res[:1], W)[0, 2:6].tolist() == [1255, 309, 25, 43]
    inside = rows((1, 1, 600, 309, 22, 43))
    assert footage.cut_at_seam(inside, res, W)[:, 2:6].tolist() == res[:, 2:6].tolist()


def test_a_false_box_below_the_band_counts_against_below_only():
    gt = rows((1, 1, 100, 300, 40, 80), (2, 1, 100, 300, 40, 80))
    res = rows((1, 7, 101, 300, 40, 80), (2, 7, 101, 300, 40, 80), (2, 9, 700, 560, 40, 60))
    lab = footage.label(gt, res, W, H, 40.0, -40.0)
    g_level, r_level = footage.subset_rows(lab, "level")
    g_below, r_below = footage.subset_rows(lab, "below")
    assert len(g_level) == 2 and len(r_level) == 2
    assert len(g_below) == 0 and len(r_below) == 1 and r_below[0, 1] == 9
    assert footage.ghost_frames(lab) == 1
    clip = footage.Clip("t", Path("video.mp4"), Path("gt.txt"), 25.0)
    by, counts, ghosts, _ = footage.score_clip(clip, gt, res, (W, H), 2, (40.0, -40.0))
    assert by["level"] is not None and by["below"] is not None and by["above"] is None
    level, below = footage._row(by["level"]), footage._row(by["below"])
    assert level is not None and level["MOTA"] == pytest.approx(100.0) and level["FP"] == 0
    assert below is not None and below["FP"] == 1 and counts["below"] == 0 and ghosts == 1


def test_a_person_keeps_one_distance_class_over_the_clip():
    # one person whose box hovers around the near boundary (29 and 31 degrees): all their boxes are one class
    h29, h31 = 29.0 / 180.0 * H, 31.0 / 180.0 * H
    gt = rows(*[(f, 1, 100, 250, 40, h29 if f % 2 else h31) for f in range(1, 8)])
    lab = footage.label(gt, gt.copy(), W, H, 40.0, -40.0)
    assert len(set(lab.gt_labels["distance"])) == 1
    g_near, _ = footage.subset_rows(lab, "near")
    g_mid, _ = footage.subset_rows(lab, "mid")
    assert len(g_near) + len(g_mid) == 7 and min(len(g_near), len(g_mid)) == 0


def test_time_to_track_counts_from_the_first_box():
    gt = rows(*[(f, 1, 100, 300, 40, 80) for f in range(1, 11)], *[(f, 2, 600, 300, 40, 80) for f in range(1, 11)])
    res = rows(*[(f, 5, 100, 300, 40, 80) for f in range(4, 11)])  # person 1 from frame 4, person 2 never
    lab = footage.label(gt, res, W, H, 40.0, -40.0)
    assert footage.time_to_track(lab, 10.0) == [pytest.approx(0.3), None]


def test_clip_folders_are_read_and_bad_ones_named(tmp_path):
    (tmp_path / "ok").mkdir()
    (tmp_path / "ok" / "gt.txt").write_text("1,1,10,10,20,40,1,1,1\n")
    (tmp_path / "ok" / "video.mp4").write_bytes(b"")
    (tmp_path / "ok" / "seqinfo.ini").write_text("[Sequence]\nname=ok\nframeRate=12.5\n")
    (tmp_path / "no_gt").mkdir()
    clips = footage.find_clips(tmp_path)
    assert [(c.name, c.fps) for c in clips] == [("ok", 12.5)]
    (tmp_path / "novideo").mkdir()
    (tmp_path / "novideo" / "gt.txt").write_text("1,1,10,10,20,40,1,1,1\n")
    with pytest.raises(footage.FootageError, match="novideo.*no video"):
        footage.find_clips(tmp_path)
    (tmp_path / "novideo" / "video.mp4").write_bytes(b"")
    (tmp_path / "novideo" / "seqinfo.ini").write_text("[Sequence]\nframeRate=-3\n")
    with pytest.raises(footage.FootageError, match="frameRate"):
        footage.find_clips(tmp_path)
    with pytest.raises(footage.FootageError, match="no such folder"):
        footage.find_clips(tmp_path / "absent")


def test_cli_errors_are_one_line(tmp_path, capsys):
    assert main(["eval-footage", "--media", str(tmp_path)]) == 2
    assert "no annotated clip" in capsys.readouterr().err
    assert main(["eval-footage", "--media", str(tmp_path / "absent")]) == 2
    assert "no such folder" in capsys.readouterr().err


def test_a_real_clip_tracked_and_scored(capsys):
    """The first frames of a real annotated clip through the whole pipeline (real models): the table and its
    figures. A floor, not a target: the people at the table are found and keep their ids."""
    need_shared("models/yolox_nano_416.onnx")
    media = need_shared("media/panoramic_meeting_a").parent
    assert main(["eval-footage", "--media", str(media), "--clip", "panoramic_meeting_a", "--max-frames", "30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    clip = out["band"]["clips"]["panoramic_meeting_a"]
    assert clip["frames"] == 30 and clip["people"] >= 12
    every = clip["subsets"]["all"]
    assert every["boxes"] == sum(clip["subsets"][r]["boxes"] for r in footage.REGIONS if clip["subsets"][r])
    assert every["Rcll"] > 75.0 and every["Prcn"] > 75.0 and every["IDSW"] <= 1
    assert clip["subsets"]["below"] is None and clip["ghost_track_frames"] == 0  # a table-top camera: everyone level
    assert clip["never_tracked"] <= 2 and clip["time_to_track_s"]["median"] < 0.5


def test_the_person_across_the_seam_keeps_one_id():
    """Clip a's person at the seam (ground truth id 11, boxed at the left edge only) has one track through the first
    100 frames. With the 4-degree gate their own track, seen the frame before, was gated out by one detection 36
    pixels high after 29 (the detector's jitter: 25 to 41 over the clip), and the track of another person, unseen
    for 15 frames and 2.4 times larger, whose gate had grown, took them over at frame 88."""
    need_shared("models/yolox_nano_416.onnx")
    clip = footage.read_clip(need_shared("media/panoramic_meeting_a"))
    gt = footage.load_mot(clip.gt, True)
    res, (width, height), frames, *_ = footage.track_clip(ApplianceConfig(), clip, max_frames=100)
    res = footage.cut_at_seam(gt, res, float(width))
    lab = footage.label(gt[gt[:, 0] <= frames], res, width, height, 40.0, -40.0)
    theirs = np.flatnonzero(lab.gt[:, 1] == 11)
    ids = {int(res[r, 1]) for r in np.flatnonzero(np.isin(lab.res_match, theirs))}
    matched = int(np.isin(lab.res_match, theirs).sum())
    assert matched >= 40, f"the seam person is matched in {matched} of {len(theirs)} frames"
    assert len(ids) == 1, f"the seam person is tracked as {sorted(ids)}"
