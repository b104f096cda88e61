"""docs/architecture.md's code layout names every module of the package, each under its own subpackage."""

from __future__ import annotations

import importlib.util
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = ROOT / "appliance"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
HEADING = "## How the code is laid out"
NOT_MODULES = {"__init__.py", "__main__.py"}  # a package's own files, named by its folder
DIRECTORY = re.compile(r"([A-Za-z_]\w*)/(?=\s|$)")
MODULE = re.compile(r"\b([A-Za-z_]\w*\.py)\b")


def layout_block(text: str) -> list[str]:
    """The lines of the first fenced block after the layout heading."""
    after = text.split(HEADING, 1)[1]
    start = after.index("```")
    body = after[after.index("\n", start) + 1 :]
    return body[: body.index("```")].splitlines()


def named_modules(lines: list[str]) -> dict[str, set[str]]:
    """Folder (relative to the package, '' for its top) -> the file names its own lines mention.

    A line that starts with ``name/`` opens that folder; the lines indented deeper below it are
    its own, up to the next line at its indentation or less. A nested folder's lines count for it
    alone, not for the folder around it.
    """
    named: dict[str, set[str]] = {}
    stack: list[tuple[int, str]] = []  # (indentation, folder), innermost last
    for line in lines:
        text = line.strip()
        if not text:
            continue
        indent = len(line) - len(line.lstrip())
        while stack and indent <= stack[-1][0]:
            stack.pop()
        opened = DIRECTORY.match(text)
        if opened:
            name = opened.group(1)
            if stack:
                folder = f"{stack[-1][1]}/{name}".lstrip("/")
            else:  # the block's top: the package itself
                folder = "" if name == PACKAGE.name else name
            stack.append((indent, folder))
            text = text[opened.end() :]
        folder = stack[-1][1] if stack else ""
        named.setdefault(folder, set()).update(MODULE.findall(text))
    return named


def package_modules() -> list[tuple[str, str]]:
    """(folder relative to the package, file name) for every module of the package."""
    found = []
    for path in sorted(PACKAGE.rglob("*.py")):
        if path.name in NOT_MODULES:
            continue
        folder = path.parent.relative_to(PACKAGE).as_posix()
        found.append(("" if folder == "." else folder, path.name))
    return found


def where(folder: str) -> str:
    return f"appliance/{folder}/" if folder else "appliance/"


def test_the_layout_parser_keeps_nested_folders_apart():
    lines = [
        "appliance/",
        "  cli.py            the command line",
        "  service/          the daemon: loop.py,",
        "                    history.py",
        "    api/            history.py, app.py",
        "    mqtt.py",
        "  geometry.py",
    ]
    assert named_modules(lines) == {
        "": {"cli.py", "geometry.py"},
        "service": {"loop.py", "history.py", "mqtt.py"},
        "service/api": {"history.py", "app.py"},
    }


def test_the_architecture_layout_names_every_module():
    named = named_modules(layout_block(ARCHITECTURE.read_text(encoding="utf-8")))
    missing = [f"{where(folder)}{name}" for folder, name in package_modules() if name not in named.get(folder, set())]
    assert not missing, (
        f"docs/architecture.md's code layout ('{HEADING}') does not name these modules under their subpackage: "
        + ", ".join(missing)
        + ". Add each, with a few words on what it holds."
    )


def test_the_architecture_layout_names_no_module_that_is_gone():
    named = named_modules(layout_block(ARCHITECTURE.read_text(encoding="utf-8")))
    present = set(package_modules())
    stale = sorted(f"{where(folder)}{name}" for folder, names in named.items() for name in names if (folder, name) not in present)
    assert not stale, f"docs/architecture.md's code layout names modules that are not there: {', '.join(stale)}"


def api_reference_tool():
    """tools/api_reference.py as a module (tools/ is not a package)."""
    spec = importlib.util.spec_from_file_location("api_reference", ROOT / "tools" / "api_reference.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_api_reference_is_current(capsys):
    """docs/api.md is what tools/api_reference.py writes from the app's schema now."""
    assert api_reference_tool().main(["--check"]) == 0, capsys.readouterr().err


def test_the_api_reference_check_names_a_stale_file(tmp_path, capsys):
    stale = tmp_path / "api.md"
    stale.write_text("# API reference\n\nan old one\n", encoding="utf-8")
    assert api_reference_tool().main(["--check", "--output", str(stale)]) == 1
    err = capsys.readouterr().err
    assert "is stale" in err and "python tools/api_reference.py" in err and "an old one" in err
    assert api_reference_tool().main(["--check", "--output", str(tmp_path / "absent.md")]) == 1
    assert "is missing" in capsys.readouterr().err


def test_the_api_reference_covers_every_endpoint_and_model_and_nothing_of_the_machine():
    tool = api_reference_tool()
    schema = tool.openapi_schema()
    text = tool.render(schema)
    assert text == tool.render(tool.openapi_schema())  # the same every time
    for path, operations in schema["paths"].items():
        for method in operations:
            assert f"### `{method.upper()} {path}`" in text
    for name in schema["components"]["schemas"]:
        assert f"### `{name}`" in text
    assert str(ROOT) not in text


def test_the_api_reference_follows_refs_into_sections_of_their_own():
    tool = api_reference_tool()
    schema = {
        "paths": {
            "/b": {
                "get": {
                    "summary": "B",
                    "responses": {"200": {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/Outer"}}}}},
                }
            },
            "/a": {
                "post": {
                    "summary": "A",
                    "parameters": [
                        {"name": "n", "in": "query", "schema": {"type": "integer", "minimum": 1, "default": 3}, "description": "how many"}
                    ],
                    "responses": {"200": {"description": "an image"}},
                }
            },
        },
        "components": {
            "schemas": {
                "Outer": {
                    "properties": {
                        "inner": {"anyOf": [{"$ref": "#/components/schemas/Inner"}, {"type": "null"}], "description": "the | inner one"},
                        "pairs": {"type": "array", "items": {"anyOf": [{"type": "string"}, {"type": "integer"}]}},
                    },
                    "required": ["inner"],
                },
                "Inner": {"description": "the nested model", "properties": {"x": {"type": "number"}}},
                "Unused": {"properties": {"y": {"type": "number"}}},
            }
        },
    }
    text = tool.render(schema)
    assert text.index("### `POST /a`") < text.index("### `GET /b`")  # sorted by path
    assert "| `n` | query | integer (≥ 1) | `3` | how many |" in text
    assert "- `200` an image: no JSON schema" in text
    assert "| `inner` | [`Inner`](#inner) or null | yes |  | the \\| inner one |" in text
    assert "| `pairs` | array of (string or integer) |" in text
    assert "### `Inner`\n\nthe nested model" in text
    assert "### `Unused`" not in text  # only what the endpoints use


#: the front page stays a front page; the rest lives in docs/
README_MAX_LINES = 150
#: a function longer than this is split into functions of one step each
FUNCTION_MAX_LINES = 80


def test_the_readme_is_short_and_every_function_fits_a_screen():
    import ast

    lines = (ROOT / "README.md").read_text().count("\n")
    assert lines <= README_MAX_LINES, f"README.md has {lines} lines (at most {README_MAX_LINES}): move the detail to docs/"
    long = []
    for path in sorted(PACKAGE.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and node.end_lineno is not None:
                n = node.end_lineno - node.lineno + 1
                if n > FUNCTION_MAX_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert not long, "functions over 80 lines: " + ", ".join(long)


#: words retired for one word per idea (docs/architecture.md, "## Words"): where each may not appear, and the pattern
#: that finds it as a whole identifier or word ("tile" in egomotion.py: its strips, not the detector's tiles)
RETIRED_WORDS = [
    ("appliance/**/*.py", re.compile(r"(?<!\w)TrackSnapshot(?!\w)")),
    ("docs/*.md", re.compile(r"(?<!\w)TrackSnapshot(?!\w)")),
    ("appliance/**/*.py", re.compile(r"(?<!\w)_Section(?!\w)")),
    ("docs/*.md", re.compile(r"(?<!\w)_Section(?!\w)")),
    ("appliance/vision/egomotion*.py", re.compile(r"(?<![A-Za-z0-9])tiles?(?![A-Za-z0-9])", re.IGNORECASE)),
    # the history's daemon start is an invocation; only history.py names the old table and column, to rename them
    ("appliance/service/history_table.py", re.compile(r"(?<!\w)run(_id)?(?!\w)")),
    ("appliance/service/api/history.py", re.compile(r"(?<!\w)run(_id)?(?!\w)")),
    ("appliance/devkit/history.py", re.compile(r"(?<!\w)run(_id)?(?!\w)")),
]
#: the Words table's own lines that name a retired word, to say what replaced it
RETIRED_ROW = "| retired:"


def retired_uses(root: Path) -> list[str]:
    """'file:line: word' for every retired word under ``root`` where it may not appear."""
    found = []
    for pattern, word in RETIRED_WORDS:
        for path in sorted(root.glob(pattern)):
            for number, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
                if line.startswith(RETIRED_ROW):
                    continue
                found += [f"{path.relative_to(root).as_posix()}:{number}: {m.group(0)}" for m in word.finditer(line)]
    return found


def test_no_retired_word_is_back():
    found = retired_uses(ROOT)
    assert not found, "retired words (docs/architecture.md, '## Words', says what replaced each): " + "; ".join(found)


def test_the_retired_words_check_names_the_file_and_line(tmp_path):
    (tmp_path / "appliance" / "vision").mkdir(parents=True)
    (tmp_path / "docs").mkdir()
    (tmp_path / "appliance" / "vision" / "egomotion.py").write_text("x = 1\n# 8 Tiles of the band\nstrip_window = 2\n")
    (tmp_path / "appliance" / "config.py").write_text("class _Table:\n    pass\nclass Old(_Section):\n    pass\n")
    (tmp_path / "docs" / "a.md").write_text(f"{RETIRED_ROW} `TrackSnapshot` | now `TrackReport` |\nsee TrackSnapshot.\n")
    assert retired_uses(tmp_path) == [
        "docs/a.md:2: TrackSnapshot",
        "appliance/config.py:3: _Section",
        "appliance/vision/egomotion.py:2: Tiles",
    ]
