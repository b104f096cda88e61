"""The lens model: the radial polynomial's round trip, full rotations, the field of view on the circle."""

import math

import numpy as np
import pytest

from appliance.camera.lens import focal_px, fov_for_focal, project, radial, radial_inverse, unproject
from appliance.camera.profiles import Lens
from appliance.errors import ConfigError


def random_dirs(n, seed=0):
    v = np.random.default_rng(seed).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("k1,k2", [(0.0, 0.0), (0.03, -0.004), (-0.05, 0.006)])
@pytest.mark.parametrize("yaw,pitch,roll", [(0, 0, 0), (181.5, 1.2, -0.7), (180, 0, 90), (-30, -60, -90)])
def test_polynomial_round_trip(k1, k2, yaw, pitch, roll):
    lens = Lens(center_x=1.3, center_y=0.45, radius=0.44, fov_deg=200, yaw_deg=yaw, pitch_deg=pitch, roll_deg=roll, k1=k1, k2=k2)
    d = random_dirs(500)
    x, y, theta = project(d, lens, 1080)
    seen = theta < math.radians(100)
    back, theta2 = unproject(x[seen], y[seen], lens, 1080)
    assert np.abs(back - d[seen]).max() < 1e-9
    assert np.abs(theta2 - theta[seen]).max() < 1e-9


def test_field_of_view_edge_is_on_the_circle():
    lens = Lens(center_x=0.5, center_y=0.5, radius=0.49, fov_deg=187, k1=0.02)
    edge = np.array([math.sin(math.radians(93.5)), 0.0, math.cos(math.radians(93.5))])
    x, y, _ = project(edge, lens, 1000)
    assert math.hypot(x - 500, y - 500) == pytest.approx(490)
    assert fov_for_focal(lens, focal_px(lens, 1.0)) == pytest.approx(187)
    assert radial_inverse(radial(np.array([1.2]), 0.02, 0.0), 0.02, 0.0)[0] == pytest.approx(1.2)


def test_roll_turns_the_picture():
    """A lens rolled by +90 deg shows world up toward its image's right (Theta S lenses are mounted rolled)."""
    lens = Lens(center_x=0.5, center_y=0.5, radius=0.5, fov_deg=190, roll_deg=90)
    up = np.array([0.0, math.sin(math.radians(30)), math.cos(math.radians(30))])
    x, y, _ = project(up, lens, 1000)
    assert x > 500 + 100 and abs(y - 500) < 1e-6


def test_a_polynomial_that_folds_back_is_refused(tmp_path):
    from appliance.camera.profiles import load_profile

    bad = tmp_path / "fold.toml"
    bad.write_text(
        'name = "x"\nlayout = "dual_fisheye"\n'
        + "".join(f"[[lenses]]\ncenter_x = {cx}\ncenter_y = 0.5\nradius = 0.5\nfov_deg = 200.0\nk1 = -0.4\n" for cx in (0.5, 1.5))
    )
    with pytest.raises(ConfigError, match="stops growing"):
        load_profile(str(bad))
