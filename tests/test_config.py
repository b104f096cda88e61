import subprocess
import sys

import pytest

from appliance.config import ApplianceConfig, load_config, parse_config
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
        ({"detection": {"sections": "six"}}, "detection.sections", "integer"),
        ({"detection": {"sections": 0}}, "detection.sections", "greater than"),
        ({"detector": {"score_threshold": 1.5}}, "detector.score_threshold", "less than"),
        ({"detector": {"input_width": 400}}, "detector.input_width", "multiple of 32"),
        ({"nonsense": 1}, "nonsense", "unknown key"),
        ({"detection": {"section_stride": 100}}, "detection", "must cover resize_width"),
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
    p.write_text("[detection]\nkeep_fraction = 2.0\n")
    r = subprocess.run(
        [sys.executable, "-m", "appliance.cli", "detect", "--config", str(p), "--source", "synthetic", "--output", str(tmp_path / "d.txt")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == 2
    assert "detection.keep_fraction" in r.stderr
    assert "Traceback" not in r.stderr
