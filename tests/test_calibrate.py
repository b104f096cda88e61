from test_stitch import texture

from appliance.camera.calibrate import calibrate, disagreement, profile_toml, shared_band_directions
from appliance.camera.profiles import Profile, load_profile
from appliance.camera.stitch import render_dual_fisheye


def test_calibration_recovers_a_misaligned_lens(tmp_path):
    nominal = load_profile("generic-dfe")
    lenses = [nominal.lenses[0].model_dump(), {**nominal.lenses[1].model_dump(), "center_x": 1.508, "yaw_deg": 181.5, "roll_deg": -1.0}]
    truth = Profile(**{**nominal.model_dump(), "lenses": lenses})
    frames = [render_dual_fisheye(texture(720, 360, seed=s), truth, (720, 360)) for s in (1, 2)]
    refined, before, after = calibrate(nominal, frames)
    assert after < 0.5 * before

    def err(p):
        return (abs(p.lenses[1].center_x - 1.508) * 360, abs(p.lenses[1].yaw_deg - 181.5), abs(p.lenses[1].roll_deg + 1.0))

    e0, e1 = err(nominal), err(refined)
    assert e1[1] < 0.5 * e0[1] and e1[2] < 0.5 * e0[2]  # closer to the truth than where it started
    # the written profile loads back as the refined one
    path = tmp_path / "mine.toml"
    path.write_text(profile_toml(refined))
    again = load_profile(str(path))
    assert again.lenses[1].yaw_deg == round(refined.lenses[1].yaw_deg, 6)


def test_disagreement_is_zero_for_a_perfect_profile():
    prof = load_profile("generic-dfe")
    frame = render_dual_fisheye(texture(720, 360), prof, (720, 360))
    d = disagreement(prof, [frame], shared_band_directions(prof))
    assert d < 5.0  # two bilinear resamplings of a detailed texture


def test_profile_toml_survives_quotes_and_backslashes(tmp_path):
    """A description with '"' and '\\' (a Windows path, a quoted model name) reads back unchanged."""
    import tomllib

    nominal = load_profile("generic-dfe")
    odd = Profile(**{**nominal.model_dump(), "description": 'Gear 360 "SM-C200" from C:\\cams\\unit 7', "name": 'my "cam"'})
    text = profile_toml(odd)
    assert tomllib.loads(text) == odd.model_dump()
    path = tmp_path / "odd.toml"
    path.write_text(text)
    assert load_profile(str(path)) == odd
