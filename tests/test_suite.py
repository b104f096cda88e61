import numpy as np
import pytest

from appliance.cli import main
from appliance.evaluation.simulate import SimulatedDetector, basic360, ground_truth
from appliance.evaluation.suite import SuiteParams, run_suite


def test_generator_is_seeded_and_parameterised():
    a = basic360(frames=60, seed=3, people=4)
    b = basic360(frames=60, seed=3, people=4)
    assert [s.name for s in a] == ["boundary", "back", "distance", "jump", "overlap", "run", "sit"]
    assert all(len(s.people) == 4 and s.frames == 60 for s in a)
    for sa, sb in zip(a, b):
        np.testing.assert_array_equal(ground_truth(sa), ground_truth(sb))
    big = basic360(frames=60, width=3840, height=1920)[0]
    g = ground_truth(big)
    assert (g[:, 2] < 3840).all() and g[:, 5].max() > 100


def test_scenarios_do_what_their_names_say():
    sc = {s.name: s for s in basic360(frames=240)}
    gt = {n: ground_truth(s) for n, s in sc.items()}

    def seam(g):
        return ((g[:, 2] + g[:, 4]) > 1280).any()

    assert seam(gt["boundary"]) and seam(gt["run"]) and seam(gt["back"])
    assert not seam(gt["distance"]) and not seam(gt["sit"])
    assert gt["distance"][:, 5].max() > 3 * gt["sit"][:, 5].max()  # near and large vs far and small
    # run goes all the way round
    yaw = sc["run"].people[0].yaw
    assert yaw.max() - yaw.min() >= 360


def test_simulated_detector_misses_jitter_false_positives():
    sc = basic360(frames=200)[0]
    gt = ground_truth(sc)
    clean = SimulatedDetector(miss_rate=0.0, jitter=0.0, false_positives=0.0).run(sc, gt)
    assert sum(len(f.boxes) for f in clean) == len(gt)
    noisy = SimulatedDetector(miss_rate=0.2, jitter=0.05, false_positives=1.0, seed=1).run(sc, gt)
    n_true = sum(int((f.gt_ids > 0).sum()) for f in noisy)
    n_fp = sum(int((f.gt_ids == 0).sum()) for f in noisy)
    assert 0.7 * len(gt) < n_true < 0.9 * len(gt)
    assert 150 < n_fp < 250
    # embeddings: one per identity plus noise, so the same person is nearer itself than the other
    f = noisy[50]
    same = [f.features[i] @ SimulatedDetector(seed=1).identity_embedding(pid) for i, pid in enumerate(f.gt_ids) if pid]
    assert min(same) > 0.8


def test_plain_detector_cuts_the_seam():
    sc = basic360(frames=240)[0]  # boundary
    dets = SimulatedDetector(miss_rate=0, jitter=0, false_positives=0, plain=True).run(sc)
    assert all(((f.boxes[:, 0] + f.boxes[:, 2]) <= 1280 + 1e-9).all() for f in dets)
    assert any(len(f.boxes) > len(set(f.gt_ids)) for f in dets)  # someone seen as two parts


@pytest.fixture(scope="module")
def suite():
    return run_suite(SuiteParams(frames=200))


def test_proposed_beats_baseline_where_the_paper_says(suite):
    baseline, proposed, scenarios = suite
    for s in scenarios:
        b, p = baseline[s.name]["IDSW"], proposed[s.name]["IDSW"]
        if s.crosses_seam:
            assert p < b, f"{s.name}: proposed {p} IDSW, baseline {b}"
        else:
            assert p <= b, f"{s.name}: proposed {p} IDSW, baseline {b}"
    assert proposed["Total"]["MOTA"] > baseline["Total"]["MOTA"] + 10


def test_cli_eval_suite_prints_tables_and_writes_chart(tmp_path, capsys):
    chart = tmp_path / "suite.png"
    assert main(["eval-suite", "--frames", "90", "--chart", str(chart)]) == 0
    out = capsys.readouterr().out
    assert "The baseline method" in out and "The proposed method" in out and "dIDSW" in out
    assert chart.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
