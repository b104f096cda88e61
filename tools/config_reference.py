#!/usr/bin/env python3
"""The shipped configuration, config/appliance.toml, written from the config model.

    python tools/config_reference.py            # rewrite config/appliance.toml
    python tools/config_reference.py --check    # exit 1, saying so, when config/appliance.toml is not what it would write

Every key of ``ApplianceConfig`` (appliance/config/), in the order the model declares it, set to its default under
its description (``Field(description=...)``) as comments wrapped at 100 columns; each section ``[name]`` opens with
its class docstring. A key with an example (``json_schema_extra={TOML_EXAMPLE: ...}``) is shown by the example,
commented out, instead: an optional key without a default, a list of tables (zones, tripwires, privacy sectors), whose
keys are listed with their defaults and descriptions first. Before anything is written the text is checked: it loads
to ``ApplianceConfig()``, and every example is valid. So the file changes only with the model, where its words live.
"""

from __future__ import annotations

import argparse
import difflib
import inspect
import sys
import textwrap
import typing
from pathlib import Path
from typing import Any

import tomli_w
from pydantic import BaseModel, TypeAdapter, ValidationError
from pydantic.fields import FieldInfo

from appliance.config import TOML_EXAMPLE, ApplianceConfig, tomllib

ROOT = Path(__file__).resolve().parent.parent

OUTPUT = ROOT / "config" / "appliance.toml"
WIDTH = 100  # columns of a comment line, "# " included

TITLE = "Default configuration of the 360-degree people-tracking appliance."
NOTE = (
    "This file is written by `python tools/config_reference.py` from appliance/config/, where each key's "
    "description lives: edit them there, not here (`python tools/config_reference.py --check` fails when this file "
    "is stale, and the test suite runs that check). A copy of it elsewhere, given with --config or "
    "$APPLIANCE_CONFIG, is yours to edit."
)


# -- words ---------------------------------------------------------------------------------
def comment(text: str, first: str = "# ", rest: str = "# ") -> list[str]:
    """``text`` as comment lines of at most WIDTH columns (a word longer than that stays whole)."""
    return textwrap.wrap(
        " ".join(text.split()), WIDTH, initial_indent=first, subsequent_indent=rest, break_long_words=False, break_on_hyphens=False
    )


def intro(model: type[BaseModel]) -> list[str]:
    """A model's docstring as comment lines, a paragraph at a time."""
    doc = model.__dict__.get("__doc__")
    if not doc or not doc.strip():
        raise ValueError(f"{model.__name__} has no docstring: it is the introduction of its table in the file")
    return [line for para in inspect.cleandoc(doc).split("\n\n") for line in comment(para)]


def description(model: type[BaseModel], name: str) -> str:
    text = model.model_fields[name].description
    if not text or not text.strip():
        raise ValueError(f"{model.__name__}.{name} has no description: give it Field(description=...)")
    return text


def example(field: FieldInfo) -> str | None:
    extra = field.json_schema_extra
    text = extra.get(TOML_EXAMPLE) if isinstance(extra, dict) else None
    return text if isinstance(text, str) else None


def commented(text: str) -> list[str]:
    return [f"# {line}".rstrip() for line in text.rstrip("\n").splitlines()]


# -- values --------------------------------------------------------------------------------
def value(v: Any) -> str:
    """A value as JSON gives it, as inline TOML: an array on one line, as a person writes it."""
    if isinstance(v, list):
        return "[" + ", ".join(value(x) for x in v) + "]"
    if isinstance(v, dict) or v is None:
        raise TypeError(f"no inline TOML for {v!r}")
    return tomli_w.dumps({"v": v}).removeprefix("v = ").rstrip("\n")


def json_default(field: FieldInfo) -> Any:
    """A field's default as JSON gives it (a tuple as a list)."""
    kind: Any = field.annotation
    return TypeAdapter(kind).dump_python(field.default, mode="json")


# -- kinds of field ------------------------------------------------------------------------
def table_model(field: FieldInfo) -> type[BaseModel] | None:
    """The model of a field that is a table of its own (a section), else None."""
    kind = field.annotation
    return kind if isinstance(kind, type) and issubclass(kind, BaseModel) else None


def array_model(field: FieldInfo) -> type[BaseModel] | None:
    """The model of the items of a field that is a list of tables (``[[zones]]``), else None."""
    if typing.get_origin(field.annotation) is not list:
        return None
    (item,) = typing.get_args(field.annotation)
    return item if isinstance(item, type) and issubclass(item, BaseModel) else None


def check_example(model: type[BaseModel], path: list[str], text: str) -> None:
    """An example must be valid TOML that sets this one key, to what the model takes."""
    where = ".".join(path)
    try:
        data: Any = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"the example of {where} is not valid TOML: {exc}") from None
    for key in path[:-1]:
        if not isinstance(data, dict) or list(data) != [key]:
            raise ValueError(f"the example of {where} must set {where} and nothing else")
        data = data[key]
    if not isinstance(data, dict) or list(data) != [path[-1]]:
        raise ValueError(f"the example of {where} must set {where} and nothing else")
    item = array_model(model.model_fields[path[-1]])
    try:
        if item is not None:
            for entry in data[path[-1]]:
                item.model_validate(entry)
        else:
            model.model_validate(data)
    except ValidationError as exc:
        raise ValueError(f"the example of {where} is not valid: {exc}") from None


# -- the file ------------------------------------------------------------------------------
def table(model: type[BaseModel], path: list[str], values: dict[str, Any]) -> list[str]:
    """A table's keys (its plain keys, then its tables, then its lists of tables), ``values`` its defaults."""
    fields = model.model_fields
    plain = [n for n, f in fields.items() if table_model(f) is None and array_model(f) is None]
    tables = [n for n, f in fields.items() if table_model(f) is not None]
    arrays = [n for n, f in fields.items() if array_model(f) is not None]
    out: list[str] = []
    for name in plain:
        out += comment(description(model, name))
        text = example(fields[name])
        if text is not None:
            check_example(model, [*path, name], text)
            out += commented(text)
        elif values[name] is None:
            raise ValueError(
                f"{'.'.join([*path, name])} has no default to write: give it an example (json_schema_extra={{TOML_EXAMPLE: ...}})"
            )
        else:
            out.append(f"{name} = {value(values[name])}")
    for name in tables:
        sub = table_model(fields[name])
        assert sub is not None
        out += ["", f"[{'.'.join([*path, name])}]", *intro(sub), *table(sub, [*path, name], values[name])]
    for name in arrays:
        item = array_model(fields[name])
        assert item is not None
        text = example(fields[name])
        if text is None:
            raise ValueError(f"{'.'.join([*path, name])} is a list of tables: give it an example (json_schema_extra={{TOML_EXAMPLE: ...}})")
        check_example(model, [*path, name], text)
        out += [""] if not path else []
        out += [*comment(description(model, name)), *intro(item)]
        for key, field in item.model_fields.items():
            note = " (required)" if field.is_required() else "" if field.default is None else f" (default {value(json_default(field))})"
            out += comment(f"{key}{note}: {description(item, key)}", first="# - ", rest="#   ")
        out += commented(text)
    return out


def render() -> str:
    """The text of config/appliance.toml; ValueError when the model lacks a word or an example, or the text would not load."""
    lines = [*comment(TITLE), *intro(ApplianceConfig), *comment(NOTE), ""]
    lines += table(ApplianceConfig, [], ApplianceConfig().model_dump(mode="json"))
    text = "\n".join(lines).rstrip("\n") + "\n"
    try:
        loaded = ApplianceConfig.model_validate(tomllib.loads(text))
    except (tomllib.TOMLDecodeError, ValidationError) as exc:
        raise ValueError(f"the written file would not load: {exc}") from None
    if loaded != ApplianceConfig():
        raise ValueError("the written file would not load to the model's defaults")
    return text


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when the file is not what would be written")
    ap.add_argument("--path", type=Path, default=OUTPUT, help="the configuration file (default: config/appliance.toml)")
    args = ap.parse_args(argv)
    text = render()
    shown = args.path.resolve()
    shown_name = shown.relative_to(ROOT).as_posix() if shown.is_relative_to(ROOT) else str(shown)
    if not args.check:
        args.path.write_text(text, encoding="utf-8")
        print(f"wrote {shown_name}")
        return 0
    if not args.path.exists():
        print(f"{shown_name} is missing: run `python tools/config_reference.py` to write it", file=sys.stderr)
        return 1
    current = args.path.read_text(encoding="utf-8")
    if current == text:
        return 0
    diff = list(difflib.unified_diff(current.splitlines(), text.splitlines(), shown_name, "from the model now", lineterm="", n=1))
    print(
        f"{shown_name} is stale: it is not what appliance/config/ gives. Run `python tools/config_reference.py` to rewrite it "
        "(and edit the descriptions and defaults in appliance/config/, not in the file).",
        file=sys.stderr,
    )
    print("\n".join(diff[:60] + ([f"... ({len(diff) - 60} more lines of difference)"] if len(diff) > 60 else [])), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
