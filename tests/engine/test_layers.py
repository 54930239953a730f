"""Imports point one way: parsers <- stats <- engine <- checks <- commands / timeline.

Read from the source (ast), so a cycle or a back-reference fails here before it bites at run time.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _imports(path: Path) -> list[tuple[str, bool]]:
    """(absolute module, inside a function?) for every import in the file."""
    package = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []

    def visit(node, in_function):
        for child in ast.iter_child_nodes(node):
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef))
            if isinstance(child, ast.Import):
                out.extend((a.name, inner) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base = package.split(".")[: len(package.split(".")) - child.level + 1]
                    mod = ".".join(base + ([child.module] if child.module else []))
                else:
                    mod = child.module
                out.append((mod, inner))
            visit(child, inner)
    visit(tree, False)
    return out


def _files(package: str) -> list[Path]:
    return sorted((ROOT / package.replace(".", "/")).glob("*.py"))


FORBIDDEN = {
    "auditor.stats": ("auditor.engine", "auditor.checks", "auditor.report", "auditor.commands", "auditor.timeline"),
    "auditor.engine": ("auditor.checks", "auditor.commands", "auditor.timeline", "auditor.report.terminal",
                       "auditor.report.__init__"),
    "auditor.checks": ("auditor.commands", "auditor.timeline", "auditor.report.terminal"),
}


@pytest.mark.parametrize("package", sorted(FORBIDDEN))
def test_no_import_points_back(package):
    bad = [(f.name, mod) for f in _files(package) for mod, _ in _imports(f)
           if mod and (mod.startswith(FORBIDDEN[package]) or mod == "auditor" or mod == "auditor.report")]
    assert not bad, f"{package} imports upwards: {bad}"


@pytest.mark.parametrize("package", ["auditor.engine", "auditor.checks"])
def test_no_function_level_imports(package):
    """A function-level import is how a cycle hides; the engine and the checks need none."""
    inner = [(f.name, mod) for f in _files(package) for mod, in_function in _imports(f) if in_function]
    assert not inner, inner


def test_the_parser_finds_what_it_must():
    """The checker itself: it sees the engine's relative imports as absolute modules."""
    mods = {m for m, _ in _imports(ROOT / "auditor" / "engine" / "run.py")}
    assert {"auditor.engine.context", "auditor.report.result", "auditor.stats.bias", "parsers.model"} <= mods
