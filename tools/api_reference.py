#!/usr/bin/env python3
"""The API reference, docs/api.md, written from the app's OpenAPI schema.

    python tools/api_reference.py            # rewrite docs/api.md
    python tools/api_reference.py --check    # exit 1, saying so, when docs/api.md is not what it would write

The app is built over a Service with no camera and no model (the motion detector, no re-id) and is
never started: only ``app.openapi()`` is read. Every path and method, with its summary, parameters,
request body and responses; then every schema they use, each field with its type and description,
``$ref``s followed to their own sections. Paths, methods, status codes and schemas are sorted;
parameters and fields keep the order the code declares them in. Nothing in it depends on the
machine or the time (no host, path, token or version), so the file changes only with the API.
"""

from __future__ import annotations

import argparse
import difflib
import json
import logging
import re
import sys
from pathlib import Path
from typing import Any

from appliance.config import ApplianceConfig, with_overrides
from appliance.pipeline import Pipeline
from appliance.service.api.app import create_app
from appliance.service.loop import Service
from appliance.vision.motion import MotionDetector

ROOT = Path(__file__).resolve().parent.parent

OUTPUT = ROOT / "docs" / "api.md"
METHODS = ("get", "put", "post", "patch", "delete", "head", "options", "trace")
REF = "#/components/schemas/"

HEADER = """\
# API reference

Every HTTP endpoint of the daemon, from the app's OpenAPI schema (a running daemon serves it at
`/openapi.json`). This file is written by `python tools/api_reference.py`: do not edit it by hand;
`python tools/api_reference.py --check` fails when it is stale, and the test suite runs that check.
The WebSocket `/ws/tracks` is not part of an OpenAPI schema. With a token set, every data endpoint
needs `Authorization: Bearer <token>` or `?token=`. The endpoints in short:
[the README](../README.md#the-api).
"""


class _NoSource:
    """The Service needs a source factory; the reference never starts the service, so nothing is opened."""

    uri = "synthetic"

    def __call__(self):
        raise RuntimeError("the API reference builds the app only: no frame is captured")


def openapi_schema() -> dict[str, Any]:
    """The app's OpenAPI schema, from an app over a Service that needs no camera and no model."""
    cfg = with_overrides(
        ApplianceConfig(),
        source={"uri": "synthetic"},
        detector={"backend": "motion"},
        reid={"enabled": False},
        pipeline={"detection": "inline"},
    )
    # the service's start-up warnings (synthetic source, fallback detector) are true of this stand-in only
    logging.disable(logging.WARNING)
    try:
        service = Service(cfg, _NoSource(), Pipeline(cfg, detector=MotionDetector(cfg.detection), embedder=None))
        app = create_app(service, manage_service=False)
    finally:
        logging.disable(logging.NOTSET)
    try:
        return app.openapi()
    finally:
        app.state.renders.close()


def slug(heading: str) -> str:
    """The anchor GitHub gives a heading: lower case, punctuation other than - and _ dropped, spaces to -."""
    return re.sub(r"[^a-z0-9 _-]", "", heading.lower()).replace(" ", "-")


def cell(text: Any) -> str:
    """Text fit for one table cell."""
    return " ".join(str(text).split()).replace("|", "\\|")


def literal(value: Any) -> str:
    return f"`{json.dumps(value, sort_keys=True, ensure_ascii=False)}`"


class Reference:
    def __init__(self, schema: dict[str, Any]):
        self.schema = schema
        self.components: dict[str, Any] = schema.get("components", {}).get("schemas", {})
        self.used: set[str] = set()  # component schemas the endpoints reach
        self.inline: dict[str, dict[str, Any]] = {}  # objects declared in place, given sections of their own

    # -- types -----------------------------------------------------------------------------
    def type_of(self, s: dict[str, Any], hint: str) -> str:
        """A schema in a few words, with links to the sections of the models it names."""
        if "$ref" in s:
            name = s["$ref"].removeprefix(REF)
            self.use(name)
            return f"[`{name}`](#{slug(name)})"
        for key in ("anyOf", "oneOf"):
            if key in s:
                parts = [p for p in s[key] if p.get("type") != "null"]
                words = [self.type_of(p, hint) for p in parts]
                if len(parts) < len(s[key]):
                    words.append("null")
                return " or ".join(words) + self.bounds(s)
        if "allOf" in s:
            return " and ".join(self.type_of(p, hint) for p in s["allOf"]) + self.bounds(s)
        if "const" in s:
            return literal(s["const"])
        if "enum" in s:
            return "one of " + ", ".join(literal(v) for v in s["enum"])
        kind = s.get("type")
        if isinstance(kind, list):
            return " or ".join(self.type_of({**s, "type": k}, hint) for k in kind)
        if kind == "array":
            items = self.type_of(s["items"], hint) if s.get("items") else ""
            items = f"({items})" if " or " in items or " and " in items else items  # "array of (a or b)", not "(array of a) or b"
            return (f"array of {items}" if items else "array") + self.bounds(s)
        if kind == "object" or "properties" in s:
            if s.get("properties"):
                name = s.get("title") or hint
                self.inline.setdefault(name, s)
                return f"[`{name}`](#{slug(name)})"
            extra = s.get("additionalProperties")
            if isinstance(extra, dict) and extra:
                values = self.type_of(extra, hint)
                return f"object of ({values}) by key" if " or " in values else f"object of {values} by key"
            return "object"
        if kind is None:
            return "any"
        return str(kind) + (f" ({s['format']})" if "format" in s else "") + self.bounds(s)

    @staticmethod
    def bounds(s: dict[str, Any]) -> str:
        limits = [
            f"{word} {s[key]}"
            for key, word in (
                ("minimum", "≥"),
                ("exclusiveMinimum", ">"),
                ("maximum", "≤"),
                ("exclusiveMaximum", "<"),
                ("minLength", "length ≥"),
                ("maxLength", "length ≤"),
                ("minItems", "items ≥"),
                ("maxItems", "items ≤"),
            )
            if key in s
        ]
        if "pattern" in s:
            limits.append(f"matching `{s['pattern']}`")
        return f" ({', '.join(limits)})" if limits else ""

    def use(self, name: str) -> None:
        if name in self.used:
            return
        self.used.add(name)
        for field, prop in self.components.get(name, {}).get("properties", {}).items():
            self.type_of(prop, f"{name}.{field}")

    # -- sections --------------------------------------------------------------------------
    def operations(self) -> list[tuple[str, str, dict[str, Any]]]:
        paths = self.schema.get("paths", {})
        return [(path, method, paths[path][method]) for path in sorted(paths) for method in METHODS if method in paths[path]]

    def endpoint(self, path: str, method: str, op: dict[str, Any]) -> list[str]:
        out = [f"### `{method.upper()} {path}`", ""]
        if op.get("summary"):
            out += [op["summary"], ""]
        if op.get("description"):
            out += [" ".join(op["description"].split()), ""]
        params = op.get("parameters", [])
        if params:
            out += ["Parameters:", "", "| name | in | type | default | description |", "|---|---|---|---|---|"]
            for p in params:
                s = p.get("schema", {})
                default = "required" if p.get("required") else (literal(s["default"]) if "default" in s else "")
                kind = self.type_of(s, f"{method.upper()} {path} {p['name']}")
                description = p.get("description") or s.get("description", "")
                out.append(f"| `{p['name']}` | {p['in']} | {cell(kind)} | {cell(default)} | {cell(description)} |")
            out.append("")
        body = op.get("requestBody")
        if body:
            for media, content in sorted(body.get("content", {}).items()):
                need = "required" if body.get("required") else "optional"
                kind = self.type_of(content.get("schema", {}), f"{method.upper()} {path} body")
                out += [f"Request body (`{media}`, {need}): {kind}", ""]
        out += ["Responses:", ""]
        for status, response in sorted(op.get("responses", {}).items()):
            content = response.get("content", {})
            if not content:
                out.append(f"- `{status}` {response.get('description', '')}: no JSON schema")
            for media, c in sorted(content.items()):
                kind = self.type_of(c.get("schema", {}), f"{method.upper()} {path} {status}")
                out.append(f"- `{status}` {response.get('description', '')} (`{media}`): {kind}")
        return [*out, ""]

    def model(self, name: str, s: dict[str, Any]) -> list[str]:
        out = [f"### `{name}`", ""]
        if s.get("description"):
            out += [" ".join(s["description"].split()), ""]
        props = s.get("properties", {})
        if not props:
            return [*out, f"{self.type_of(s, name)}.", ""]
        required = set(s.get("required", []))
        out += ["| field | type | required | default | description |", "|---|---|---|---|---|"]
        for field, prop in props.items():
            kind = self.type_of(prop, f"{name}.{field}")
            default = literal(prop["default"]) if "default" in prop else ""
            need = "yes" if field in required else ""
            out.append(f"| `{field}` | {cell(kind)} | {need} | {cell(default)} | {cell(prop.get('description', ''))} |")
        return [*out, ""]

    def render(self) -> str:
        ops = self.operations()
        out = [HEADER, "## Endpoints", "", "| method | path | summary |", "|---|---|---|"]
        anchors = set()
        for path, method, op in ops:
            anchor = slug(f"{method.upper()} {path}")
            assert anchor not in anchors, f"two endpoints share the anchor {anchor}"
            anchors.add(anchor)
            out.append(f"| {method.upper()} | [`{path}`](#{anchor}) | {cell(op.get('summary', ''))} |")
        out.append("")
        for path, method, op in ops:
            out += self.endpoint(path, method, op)
        # each model's section may name more models: go on until no new one appears
        sections: dict[str, list[str]] = {}
        while True:
            todo = {n: self.components[n] for n in self.used if n in self.components} | self.inline
            todo = {n: s for n, s in todo.items() if n not in sections}
            if not todo:
                break
            for name, s in todo.items():
                sections[name] = self.model(name, s)
        out += ["## Schemas", ""]
        for name in sorted(sections):
            out += sections[name]
        return "\n".join(out).rstrip("\n") + "\n"


def render(schema: dict[str, Any] | None = None) -> str:
    return Reference(schema if schema is not None else openapi_schema()).render()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 when the file is not what would be written")
    ap.add_argument("--output", type=Path, default=OUTPUT, help="the reference's file (default: docs/api.md)")
    args = ap.parse_args(argv)
    text = render()
    shown = args.output.resolve()
    shown_name = shown.relative_to(ROOT).as_posix() if shown.is_relative_to(ROOT) else str(shown)
    if not args.check:
        args.output.write_text(text, encoding="utf-8")
        print(f"wrote {shown_name}")
        return 0
    if not args.output.exists():
        print(f"{shown_name} is missing: run `python tools/api_reference.py` to write it", file=sys.stderr)
        return 1
    current = args.output.read_text(encoding="utf-8")
    if current == text:
        return 0
    diff = list(difflib.unified_diff(current.splitlines(), text.splitlines(), shown_name, "from the schema now", lineterm="", n=1))
    print(f"{shown_name} is stale: the API changed. Run `python tools/api_reference.py` to rewrite it.", file=sys.stderr)
    print("\n".join(diff[:60] + ([f"... ({len(diff) - 60} more lines of difference)"] if len(diff) > 60 else [])), file=sys.stderr)
    return 1


if __name__ == "__main__":
    sys.exit(main())
