import math
import random

import numpy as np
import pytest

from appliance import geometry
from appliance.config import ApplianceConfig
from appliance.vision.detect import SectionedDetector, band_sections
from appliance.vision.schedule import (
    TilePlan,
    TileScheduler,
    covered_by_subset,
    kept_by_subset,
    section_in_layout,
    section_of,
)

N = 6  # the default layout


def simulate(sched, calls, call_s, occupancy, interval_s=None, start=0.0):
    """Calls started every interval_s (default back to back), each taking call_s.

    occupancy(k) -> the occupied map for call k. Returns (max gap between two detections
    of a section, max age seen by ages() just before each done, detections per section, plans).
    """
    q = call_s if interval_s is None else interval_s
    last: list[float | None] = [None] * sched.n_tiles
    max_gap = max_age = 0.0
    counts = [0] * sched.n_tiles
    plans = []
    for k in range(calls):
        now = start + k * q
        plan = sched.plan(now, occupancy(k))
        plans.append(plan)
        end = now + call_s
        ages = sched.ages(end)
        if all(a is not None for a in ages):
            max_age = max(max_age, max(a for a in ages if a is not None))
        for i in plan.tiles:
            if last[i] is not None:
                max_gap = max(max_gap, end - last[i])
            last[i] = end
            counts[i] += 1
        sched.done(plan.tiles, end)
    return max_gap, max_age, counts, plans


def adversarial(n, seed):
    """Occupancy that changes every call, often with heavy weights on most sections."""
    rng = random.Random(seed)
    return lambda k: {i: rng.choice([0.0, 0.5, 5.0, 1e6]) for i in range(n) if rng.random() < 0.75}


def test_all_sections_every_call_when_per_call_is_n():
    s = TileScheduler(N, per_call=N)
    for k in range(5):
        plan = s.plan(k * 0.1, {2: 3.0} if k % 2 else {})
        assert plan.tiles == tuple(range(N))
        assert plan.reasons == dict.fromkeys(range(N), "all")
        s.done(plan.tiles, k * 0.1 + 0.1)
    assert s.worst_case_gap_s(0.1) == pytest.approx(0.1)
    assert s.worst_case_scan_s(0.1) == pytest.approx(0.2)


def test_first_calls_take_never_detected_sections_in_index_order():
    s = TileScheduler(N, per_call=2)
    _, _, _, plans = simulate(s, 3, 0.05, lambda k: {5: 10.0})
    assert [p.tiles for p in plans] == [(0, 1), (2, 3), (4, 5)]
    assert all(set(p.reasons.values()) == {"scan"} for p in plans)


@pytest.mark.parametrize("n, per_call", [(6, 1), (6, 2), (6, 3), (6, 4), (6, 5), (5, 2), (5, 3), (7, 3)])
@pytest.mark.parametrize("call_s", [0.02, 0.07, 0.2, 0.3])
def test_scan_guarantee_under_simulation(n, per_call, call_s):
    s = TileScheduler(n, per_call=per_call, scan_period_s=0.5, track_period_s=0.2)
    bound = s.worst_case_gap_s(call_s)
    assert bound == pytest.approx(max(0.5, math.ceil(n / per_call) * call_s))
    max_gap, max_age, counts, plans = simulate(s, 1000, call_s, adversarial(n, n * 100 + per_call * 10 + int(call_s * 100)))
    assert all(len(p.tiles) == per_call for p in plans)
    assert min(counts) > 0
    assert max_gap <= bound + 1e-9
    assert max_age <= bound + 1e-9
    if math.ceil(n / per_call) * call_s > 0.5:
        # the scan alone fills the calls: a plain round robin, whose longest gap is the bound itself
        assert max_gap == pytest.approx(bound)


def test_scan_guarantee_with_idle_time_between_calls():
    for interval in (0.1, 0.2):
        s = TileScheduler(N, per_call=2, scan_period_s=0.5)
        max_gap, _, _, _ = simulate(s, 1000, 0.05, adversarial(N, 7), interval_s=interval)
        assert max_gap <= s.worst_case_gap_s(0.05, interval) + 1e-9
    assert s.worst_case_gap_s(0.05, 0.2) == pytest.approx(0.6)


def test_tracked_sections_get_priority_but_empty_ones_do_not_starve():
    s = TileScheduler(N, per_call=2, scan_period_s=0.5, track_period_s=0.2)
    occupied = {1: 1.0, 4: 2.0}
    max_gap, _, counts, plans = simulate(s, 2000, 0.05, lambda k: occupied)
    empty = [i for i in range(N) if i not in occupied]
    assert min(counts[i] for i in occupied) > 3 * max(counts[i] for i in empty)
    assert min(counts[i] for i in empty) > 0
    assert max_gap <= 0.5 + 1e-9
    # each tracked section is re-detected within track_period_s: capacity allows it here
    for i in occupied:
        times = [k * 0.05 + 0.05 for k, p in enumerate(plans) if i in p.tiles]
        assert max(np.diff(times)) <= 0.2 + 1e-9
    reasons = {r for p in plans[N:] for r in p.reasons.values()}
    assert reasons <= {"scan", "tracked", "uncertain"} and "tracked" in reasons


def test_empty_sections_round_robin_oldest_first():
    s = TileScheduler(N, per_call=2, scan_period_s=100.0)
    s.done(range(N), 0.0)
    s.done([0, 1], 0.5)
    assert s.plan(1.0, {}).tiles == (2, 3)
    # with no deadline in reach, the round robin alone visits every section in turn
    s = TileScheduler(N, per_call=1, scan_period_s=100.0)
    _, _, counts, plans = simulate(s, 60, 0.05, lambda k: {})
    assert counts == [10] * N
    assert [p.tiles[0] for p in plans[:12]] == list(range(N)) * 2


def test_due_section_goes_first_whatever_the_tracks_say():
    s = TileScheduler(4, per_call=1, scan_period_s=0.5, track_period_s=0.2)
    s.done([0, 1, 2, 3], 0.0)
    s.done([3], 0.3)
    plan = s.plan(0.3, {3: 1e9})
    assert plan.tiles == (3,)  # nothing due yet: the tracked section
    s.done([3], 0.35)
    plan = s.plan(0.45, {3: 1e9})  # horizon: interval 0.15 + call 0.05, so sections 0..2 (age 0.45) would pass 0.5
    assert plan.tiles == (0,) and plan.reasons == {0: "scan"}


def test_occupied_sections_ordered_by_age_times_weight():
    s = TileScheduler(N, per_call=2, scan_period_s=10.0, track_period_s=10.0)
    s.done(range(N), 0.0)
    s.done([2], 0.6)
    # claims at 1.0: section 1: 1.0 * 1 = 1.0, section 2: 0.4 * 4 = 1.6, section 3: 1.0 * 1.5 = 1.5
    plan = s.plan(1.0, {1: 1.0, 2: 4.0, 3: 1.5})
    assert plan == TilePlan((2, 3), {2: "uncertain", 3: "uncertain"})
    # a fresh occupied section still comes before an old empty one
    assert s.plan(1.0, {2: 4.0}) == TilePlan((0, 2), {0: "scan", 2: "uncertain"})


def test_track_period_gives_tracked_reason_before_uncertain():
    s = TileScheduler(N, per_call=1, scan_period_s=10.0, track_period_s=0.2)
    s.done(range(N), 0.0)
    s.done([4], 0.25)
    # section 1 (age 0.3, weight 0.1) is past track_period_s; section 4 (age 0.05, weight 100) is not
    plan = s.plan(0.3, {1: 0.1, 4: 100.0})
    assert plan == TilePlan((1,), {1: "tracked"})


@pytest.mark.parametrize("per_call", [1, 2, 3, 5])
def test_new_person_in_empty_section_detected_within_bound(per_call):
    rng = random.Random(per_call)
    for _trial in range(40):
        call_s = rng.choice([0.02, 0.05, 0.09, 0.15])
        s = TileScheduler(N, per_call=per_call, scan_period_s=0.5, track_period_s=0.2)
        bound = s.worst_case_scan_s(call_s)
        walker = rng.randrange(N)
        appears = rng.uniform(0.0, 3.0)
        # the others host heavy tracks that would take every call if they could
        others = {i: rng.choice([1.0, 50.0]) for i in range(N) if i != walker and rng.random() < 0.8}
        detected_at = None
        k = 0
        while detected_at is None:
            now = k * call_s
            plan = s.plan(now, others)
            if walker in plan.tiles and now >= appears:  # the frame was taken after they appeared
                detected_at = now + call_s
            s.done(plan.tiles, now + call_s)
            k += 1
            assert now < appears + 10 * bound, "never detected"
        assert detected_at - appears <= bound + 1e-9


def test_ages_after_done():
    s = TileScheduler(N, per_call=2)
    assert s.ages(5.0) == [None] * N
    s.done([1, 3], 1.0)
    assert s.ages(1.25) == [None, pytest.approx(0.25), None, pytest.approx(0.25), None, None]
    s.done([3], 2.0)
    s.done([3], 1.5)  # a late report does not make it look older
    assert s.ages(2.5) == [None, pytest.approx(1.5), None, pytest.approx(0.5), None, None]
    assert s.ages(0.0)[1] == 0.0  # never negative


def test_deterministic_and_ties_by_index():
    def run():
        s = TileScheduler(N, per_call=2)
        _, _, _, plans = simulate(s, 300, 0.04, adversarial(N, 42))
        return plans

    assert run() == run()
    s = TileScheduler(N, per_call=3, scan_period_s=10.0, track_period_s=10.0)
    s.done(range(N), 0.0)
    assert s.plan(1.0, {}).tiles == (0, 1, 2)
    assert s.plan(1.0, {4: 1.0, 5: 1.0, 2: 1.0}).tiles == (2, 4, 5)
    assert s.plan(1.0, {4: 1.0, 5: 1.0, 2: 1.0, 1: 1.0}).tiles == (1, 2, 4)


def test_plan_is_sorted_with_a_reason_per_section():
    s = TileScheduler(N, per_call=3)
    _, _, _, plans = simulate(s, 200, 0.03, adversarial(N, 3))
    for p in plans:
        assert list(p.tiles) == sorted(set(p.tiles))
        assert set(p.reasons) == set(p.tiles)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"n_tiles": 0, "per_call": 1}, "n_tiles"),
        ({"n_tiles": 6, "per_call": 0}, "per_call"),
        ({"n_tiles": 6, "per_call": 7}, "per_call"),
        ({"n_tiles": 6, "per_call": 2, "scan_period_s": 0.0}, "scan_period_s"),
        ({"n_tiles": 6, "per_call": 2, "scan_period_s": -1.0}, "scan_period_s"),
        ({"n_tiles": 6, "per_call": 2, "track_period_s": 0.0}, "track_period_s"),
        ({"n_tiles": 6, "per_call": 2, "track_period_s": math.nan}, "track_period_s"),
    ],
)
def test_validation_errors(kwargs, match):
    n = kwargs.pop("n_tiles")
    with pytest.raises(ValueError, match=match):
        TileScheduler(n, **kwargs)


def test_call_validation_errors():
    s = TileScheduler(N, per_call=2)
    with pytest.raises(ValueError, match="tile index"):
        s.plan(0.0, {6: 1.0})
    with pytest.raises(ValueError, match="weight"):
        s.plan(0.0, {1: -1.0})
    with pytest.raises(ValueError, match="tile index"):
        s.done([-1], 0.0)
    with pytest.raises(ValueError, match="call_s"):
        s.worst_case_scan_s(0.0)
    with pytest.raises(ValueError, match="interval_s"):
        s.worst_case_gap_s(0.1, 0.05)
    for bad in ({"n": 0}, {"stride": 0.0}, {"keep_fraction": 0.0}, {"section_width": -1.0}):
        args = {"x": 10.0, "width": 2880.0, "n": 6, "stride": 480.0} | bad
        with pytest.raises(ValueError):
            section_of(**args)
    with pytest.raises(ValueError, match="no section"):
        section_of(200.0, 2880.0, 6, 480.0, keep_fraction=0.25)  # middles 240 wide at stride 480 leave gaps


@pytest.mark.parametrize(
    "x, owner",
    [
        (0.0, 5),  # section 5 keeps [2640, 3120): across the seam
        (239.999, 5),
        (240.0, 0),
        (-0.001, 5),
        (2880.0, 5),
        (2880.0 + 240.0, 0),
        (2879.999, 5),
        (2640.0, 5),
        (2639.999, 4),
        (719.999, 0),
        (720.0, 1),
        (1200.0, 2),
        (1199.999, 1),
        (480.0, 0),  # a section border is the middle of its neighbour's kept part
    ],
)
def test_section_of_at_seam_and_borders(x, owner):
    assert section_of(x, 2880.0, 6, 480.0) == owner
    assert section_of(x, 2880.0, 6, 480.0, section_width=960.0, keep_fraction=0.5) == owner


class _NoModel:
    name = "none"
    fixed_input_size = None
    provider = "cpu"

    def infer(self, images, intra_threads):
        raise AssertionError("not called")


@pytest.mark.parametrize("frame_w, frame_h", [(2880, 1440), (1280, 640), (3840, 1920)])
def test_section_of_matches_detector_layout(frame_w, frame_h):
    cfg = ApplianceConfig()
    c = cfg.detection.band
    lay = SectionedDetector(_NoModel(), cfg.detection, cfg.detector, "sequential", 1).layout_for(frame_w, frame_h)
    band_w = lay.band_size[0]
    for k, start in enumerate(lay.starts):  # batch index k is section k of the band layout
        assert start == pytest.approx((k * c.section_stride % c.resize_width) * band_w / c.resize_width, abs=1)
    fx = frame_w / c.resize_width
    xs = np.concatenate([np.linspace(0, frame_w, 2001), [0.0, 1e-6, frame_w - 1e-6]])
    for x in xs:
        k = section_in_layout(float(x), lay.sections, frame_w)
        keeps = [bool(geometry.in_keep_zone(np.array([x % frame_w]), s, frame_w)[0]) for s in lay.sections]
        assert keeps[k] and sum(keeps) == 1  # the default middles tile the circle: one owner, the one in_keep_zone picks
        band_x = float(x) / fx
        if min(abs(band_x - b) for b in range(0, c.resize_width + 1, c.section_stride // 2)) > 1e-6:
            # away from kept-middle borders, where scaling may round either way
            assert (
                section_of(
                    band_x, c.resize_width, c.sections, c.section_stride, section_width=c.section_width, keep_fraction=c.keep_fraction
                )
                == k
            )


def test_overlapping_middles_pick_the_nearest_centre():
    # keep_fraction 0.75: middles 720 wide at stride 480 overlap by 240; both neighbours keep a box there
    lay = geometry.section_layout(2880, 1440, 40.0, -40.0, 2880, 6, 960, 480, 0.75)
    for x in np.linspace(0, 2880, 577):
        k = section_in_layout(float(x), lay, 2880)
        assert geometry.in_keep_zone(np.array([x % 2880]), lay[k], 2880)[0]
        centre = lay[k].x0 + 480.0
        assert abs(geometry.circular_dx(x, centre, 2880)) <= 240.0 + 1e-9
    assert section_in_layout(700.0, lay, 2880) == 0 and section_in_layout(740.0, lay, 2880) == 1
    assert section_in_layout(720.0, lay, 2880) == 0  # equidistant: the lower index


# -- what a call on some of the sections keeps -------------------------------------------------------


def default_layout(w=1280, h=720):
    return band_sections(ApplianceConfig().detection, w, h)


def owner(x, layout, w):
    return [s.index for s in layout if geometry.in_keep_zone(np.array([x % w]), s, w)[0]][0]


def test_a_call_on_all_sections_keeps_each_box_in_its_own_section_only():
    layout, w = default_layout(), 1280.0
    xs = np.linspace(0, w, 97, endpoint=False)
    for k in range(N):
        kept = kept_by_subset(xs, np.full(len(xs), k), layout, range(N), w)
        np.testing.assert_array_equal(kept, geometry.in_keep_zone(xs, layout[k], w))


def test_a_section_looks_after_the_near_part_of_a_skipped_neighbour():
    """Keep middles of 1280 px: section 1 keeps 320..533; its extended middle reaches 266.7..586.7."""
    layout, w = default_layout(), 1280.0
    xs = np.array([300.0, 400.0, 560.0, 600.0, 900.0])
    # only section 1: its own middle, and 560 (section 2's, skipped) but not 600 (too near its picture's edge)
    assert kept_by_subset(xs, np.full(5, 1), layout, [1], w).tolist() == [True, True, True, False, False]
    # sections 1 and 2: 560 belongs to section 2, which the call takes: section 1 leaves it
    assert kept_by_subset(xs, np.full(5, 1), layout, [1, 2], w).tolist() == [True, True, False, False, False]
    assert kept_by_subset(xs, np.full(5, 2), layout, [1, 2], w).tolist() == [False, False, True, True, False]
    # a box reported by a section the call does not take is never kept
    assert not kept_by_subset(xs, np.full(5, 3), layout, [1, 2], w).any()


def test_no_box_is_kept_twice_and_every_kept_point_is_covered():
    layout, w = default_layout(), 1280.0
    xs = np.linspace(0, w, 640, endpoint=False)
    rng = random.Random(3)
    for _ in range(40):
        subset = rng.sample(range(N), rng.randint(1, N))
        per_section = np.stack([kept_by_subset(xs, np.full(len(xs), k), layout, subset, w) for k in range(N)])
        assert per_section.sum(axis=0).max() <= 1  # at most one section keeps a box at any x
        seen, kept = covered_by_subset(xs, layout, subset, w)
        np.testing.assert_array_equal(kept, per_section.any(axis=0))
        assert not (kept & ~seen).any()
        for x in xs[kept]:  # a kept point lies in the own middle of a chosen section or of a skipped neighbour
            assert owner(x, layout, w) in subset or any(abs((owner(x, layout, w) - k + 3) % N - 3) == 1 for k in subset)


def test_coverage_wraps_around_the_seam():
    layout, w = default_layout(), 1280.0
    # section 5 covers 1066.7..1493.3 (wrapping to 213.3), keeps 1173.3..1386.7 (wrapping to 106.7)
    seen, kept = covered_by_subset(np.array([20.0, 150.0, 200.0, 600.0, 1100.0]), layout, [5], w)
    assert seen.tolist() == [True, True, True, False, True]
    assert kept.tolist() == [True, True, False, False, False]
