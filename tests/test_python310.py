"""The package claims Python 3.10 (Ubuntu 22.04: ROS 2 Humble, JetPack 6). This machine runs 3.11, so the claim is
checked as far as it can be here: every file parses with 3.10's grammar, no module of 3.11's standard library is
imported unguarded, and mypy checks the package as 3.10 (pyproject.toml), where typeshed marks 3.11-only names."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from appliance.config import tomllib

ROOT = Path(__file__).resolve().parent.parent
SOURCES = sorted(p for d in ("appliance", "tools") for p in (ROOT / d).rglob("*.py"))
NEW_IN_311 = {"tomllib", "wsgiref.types"}


def _guarded(node: ast.AST, parents: dict[ast.AST, ast.AST]) -> bool:
    """Whether ``node`` sits under ``if sys.version_info ...`` (either branch)."""
    while node in parents:
        node = parents[node]
        if isinstance(node, ast.If) and "version_info" in ast.unparse(node.test):
            return True
    return False


def test_the_sources_are_found():
    assert len(SOURCES) > 50 and ROOT / "appliance" / "config" / "base.py" in SOURCES


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_parses_with_the_grammar_of_python_3_10(path: Path):
    ast.parse(path.read_text(encoding="utf-8"), filename=str(path), feature_version=(3, 10))


def test_no_module_new_in_3_11_is_imported_unguarded():
    offenders = []
    for path in SOURCES:
        tree = ast.parse(path.read_text(encoding="utf-8"))
        parents = {child: parent for parent in ast.walk(tree) for child in ast.iter_child_nodes(parent)}
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = [node.module]
            for name in names:
                if name in NEW_IN_311 and not _guarded(node, parents):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno} imports {name}")
    assert not offenders, "; ".join(offenders)


def test_the_claim_and_the_checks_agree():
    meta = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert meta["project"]["requires-python"] == ">=3.10"
    assert meta["tool"]["mypy"]["python_version"] == "3.10"
    assert meta["tool"]["ruff"]["target-version"] == "py310"
    assert any(d.startswith("tomli>") and "python_version < '3.11'" in d for d in meta["project"]["dependencies"])


def test_toml_is_read_with_the_same_module_on_either_version():
    from appliance import config

    assert config.tomllib.loads('a = "b"') == {"a": "b"}
    assert config.tomllib.__name__ == ("tomllib" if sys.version_info >= (3, 11) else "tomli")
