import logging
import subprocess
import sys

import pytest

from appliance.config import RENAMED_DETECTION_KEYS, ApplianceConfig, load_config, parse_config
from appliance.errors import ConfigError
from appliance.resources import default_config_path


def test_shipped_config_is_the_default():
    # The documented file and the model's defaults must not drift apart.
    assert default_config_path().is_file()
    assert load_config(default_config_path()) == ApplianceConfig()


@pytest.mark.parametrize(
    "data,key,words",
    [
        ({"detection": {"sectionz": 6}}, "detection.sectionz", "unknown key"),
        ({"detection": {"band": {"sections": "six"}}}, "detection.band.sections", "integer"),
        ({"detection": {"band": {"sections": 0}}}, "detection.band.sections", "greater than"),
        ({"detector": {"score_threshold": 1.5}}, "detector.score_threshold", "less than"),
        ({"detector": {"input_width": 400}}, "detector.input_width", "multiple of 32"),
        ({"nonsense": 1}, "nonsense", "unknown key"),
        ({"detection": {"band": {"section_stride": 100}}}, "detection.band", "must cover resize_width"),
    ],
)
def test_errors_name_the_key(data, key, words):
    with pytest.raises(ConfigError) as exc:
        parse_config(data, "test.toml")
    msg = str(exc.value)
    assert f"{key}:" in msg or f"{key}" in msg.split("\n")[1]
    assert words in msg


def test_bad_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("[detection\nmode = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(p)


def test_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(tmp_path / "nope.toml")


def test_cli_reports_config_error_without_traceback(tmp_path):
    p = tmp_path / "c.toml"
    p.write_text("[detection.band]\nkeep_fraction = 2.0\n")
    r = subprocess.run(
        [sys.executable, "-m", "appliance.cli", "detect", "--config", str(p), "--source", "synthetic", "--output", str(tmp_path / "d.txt")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "detection.band.keep_fraction" in r.stderr
    assert "Traceback" not in r.stderr


#: a value other than the default for each flat detection key of earlier versions, valid with the others' defaults
#: or with the flat keys of EXTRA_FLAT_KEYS
FLAT_DETECTION_VALUES = {
    "band_pitch_top": 35.0,
    "band_pitch_bottom": -35.0,
    "resize_width": 2400,
    "resize_height": 600,
    "sections": 7,
    "section_width": 900,
    "section_stride": 400,
    "keep_fraction": 0.6,
    "merge_iou": 0.4,
    "views": 6,
    "view_pitch_deg": -45.0,
    "view_fov_deg": 80.0,
    "pole_fov_deg": 100.0,
    "pole_rotations": 4,
    "view_size": 384,
    "pole_view_size": 256,
    "parallel": "batch",
    "tiles_per_call": 5,
    "sections_per_call": 4,
    "scan_period_s": 0.7,
    "track_period_s": 0.3,
    "person_rules": False,
    "view_min_score": 0.5,
    "zoom_below_deg": 10.0,
    "zoom_fill": 0.5,
    "zoom_size": 320,
    "zoom_min_score": 0.5,
}

#: the band's layout is checked as a whole: these keys change only together with another
EXTRA_FLAT_KEYS = {"section_width": "keep_fraction = 0.6\n", "section_stride": "sections = 8\n"}


def toml_value(value) -> str:
    return str(value).lower() if isinstance(value, bool) else f'"{value}"' if isinstance(value, str) else repr(value)


def test_every_flat_detection_key_of_earlier_versions_is_listed():
    assert set(FLAT_DETECTION_VALUES) == set(RENAMED_DETECTION_KEYS)


@pytest.mark.parametrize("old", sorted(RENAMED_DETECTION_KEYS))
def test_a_flat_detection_key_still_loads_into_its_table_with_a_warning_that_names_it(old, tmp_path, caplog):
    table, key = RENAMED_DETECTION_KEYS[old]
    value = FLAT_DETECTION_VALUES[old]
    path = tmp_path / "old.toml"
    path.write_text(f"[detection]\n{old} = {toml_value(value)}\n{EXTRA_FLAT_KEYS.get(old, '')}")
    with caplog.at_level(logging.WARNING, logger="appliance.config"):
        cfg = load_config(path)
    assert getattr(getattr(cfg.detection, table), key) == value
    assert getattr(getattr(ApplianceConfig().detection, table), key) != value
    assert f"detection.{old} is deprecated, it is now detection.{table}.{key}" in caplog.text


def test_a_flat_key_and_its_new_name_together_are_refused(tmp_path):
    path = tmp_path / "both.toml"
    path.write_text("[detection]\nzoom_size = 320\n[detection.zoom]\nsize = 320\n")
    with pytest.raises(ConfigError, match="zoom_size is the old name of zoom.size: give only zoom.size"):
        load_config(path)


def test_the_views_table_is_not_taken_for_the_old_count_of_views():
    cfg = parse_config({"detection": {"coverage": "below", "views": {"count": 6}}})
    assert cfg.detection.views.count == 6 and len(cfg.detection.view_aims()) == 6 + 6
    with pytest.raises(ConfigError, match="detection.views"):
        parse_config({"detection": {"views": "eight"}})
