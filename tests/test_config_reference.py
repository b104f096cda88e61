"""config/appliance.toml is written from the config model (tools/config_reference.py): the model's descriptions are
its comments, the model's defaults its values, and the check fails on a file that is not what the model gives."""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import typing
from pathlib import Path

from pydantic import BaseModel

from appliance.config import ApplianceConfig, load_config, tomllib

ROOT = Path(__file__).resolve().parent.parent
TOOL = ROOT / "tools" / "config_reference.py"


def config_reference_tool():
    """tools/config_reference.py as a module (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location("config_reference", TOOL)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def models() -> list[type[BaseModel]]:
    """ApplianceConfig and every model its fields reach: the sections and the items of the lists of tables."""
    found: list[type[BaseModel]] = []
    todo: list[type[BaseModel]] = [ApplianceConfig]
    while todo:
        model = todo.pop(0)
        if model in found:
            continue
        found.append(model)
        for field in model.model_fields.values():
            for kind in (field.annotation, *typing.get_args(field.annotation)):
                if isinstance(kind, type) and issubclass(kind, BaseModel):
                    todo.append(kind)
    return found


def run_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, str(TOOL), *args], cwd=ROOT, capture_output=True, text=True, timeout=120)


def test_the_shipped_config_is_what_the_model_writes():
    done = run_tool("--check")
    assert done.returncode == 0, done.stderr


def test_every_field_of_every_section_has_a_description_and_every_section_an_introduction():
    reached = models()
    assert len(reached) >= 18, [m.__name__ for m in reached]  # the sections, zones, tripwires, privacy sectors
    missing = [
        f"{model.__name__}.{name}"
        for model in reached
        for name, field in model.model_fields.items()
        if not (field.description and field.description.strip())
        # a section's words are its class docstring
        and not (isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel))
    ]
    assert not missing, f"fields without Field(description=...): {', '.join(missing)}"
    undocumented = [m.__name__ for m in reached if not (m.__dict__.get("__doc__") or "").strip()]
    assert not undocumented, f"models without a docstring: {', '.join(undocumented)}"


def test_the_written_file_loads_to_the_defaults(tmp_path):
    path = tmp_path / "appliance.toml"
    path.write_text(config_reference_tool().render(), encoding="utf-8")
    assert load_config(path) == ApplianceConfig()


def test_every_key_and_description_is_in_the_file():
    text = config_reference_tool().render()
    lines = text.splitlines()
    assert max(len(line) for line in lines) <= 100
    flat = " ".join(line.removeprefix("#").strip() for line in lines)
    for model in models():
        for name, field in model.model_fields.items():
            if field.description:
                assert " ".join(field.description.split()) in flat, f"{model.__name__}.{name}"
    data = tomllib.loads(text)
    # every key is set but those shown by their examples (commented out)
    assert set(data) == set(ApplianceConfig.model_fields) - {"models_dir", "zones", "tripwires"}
    for name, field in ApplianceConfig.model_fields.items():
        if isinstance(field.annotation, type) and issubclass(field.annotation, BaseModel):
            assert f"\n[{name}]\n" in text
            assert set(data[name]) == set(field.annotation.model_fields) - ({"sectors"} if name == "privacy" else set())


def test_the_examples_uncommented_are_a_valid_config():
    """The commented-out examples (models_dir, privacy sectors, zones, tripwires) are real TOML the model takes."""
    tool = config_reference_tool()
    examples = [ex for model in models() for field in model.model_fields.values() if (ex := tool.example(field)) is not None]
    assert len(examples) == 4
    text = tool.render()
    for example in examples:
        assert "\n".join(f"# {line}".rstrip() for line in example.rstrip("\n").splitlines()) in text
    data = tomllib.loads(text)
    for example in examples:
        part = tomllib.loads(example)
        for key, value in part.items():
            if isinstance(value, dict):  # [[privacy.sectors]]
                data[key] = {**data.get(key, {}), **value}
            else:
                data[key] = value
    data["mount"]["height_m"] = 1.0  # the floor polygon zone needs it
    cfg = ApplianceConfig.model_validate(data)
    assert [z.name for z in cfg.zones] == ["door", "desk"] and [t.name for t in cfg.tripwires] == ["gate"]
    assert len(cfg.privacy.sectors) == 2 and cfg.models_dir == "/var/lib/appliance/models"


def test_the_check_names_a_stale_file(tmp_path):
    text = config_reference_tool().render()
    assert "\nport = 8080\n" in text
    stale = tmp_path / "appliance.toml"
    stale.write_text(text.replace("\nport = 8080\n", "\nport = 8081\n", 1), encoding="utf-8")
    done = run_tool("--check", "--path", str(stale))
    assert done.returncode == 1
    assert "is stale" in done.stderr and "python tools/config_reference.py" in done.stderr
    assert "-port = 8081" in done.stderr and "+port = 8080" in done.stderr
    absent = run_tool("--check", "--path", str(tmp_path / "absent.toml"))
    assert absent.returncode == 1 and "is missing" in absent.stderr
    # without --check it writes the file, which then passes
    assert run_tool("--path", str(stale)).returncode == 0
    assert stale.read_text(encoding="utf-8") == text
    assert run_tool("--check", "--path", str(stale)).returncode == 0


def test_the_check_fails_on_a_comment_changed_by_hand(tmp_path):
    text = config_reference_tool().render()
    stale = tmp_path / "appliance.toml"
    stale.write_text(text.replace("# JPEG quality of /snapshot.jpg.", "# JPEG quality of the snapshot.", 1), encoding="utf-8")
    assert config_reference_tool().main(["--check", "--path", str(stale)]) == 1
