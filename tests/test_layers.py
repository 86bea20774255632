"""The packages import only downward: sim <- controllers <- predictor (-> sim only) <- experiments.

Every import statement of every module is parsed (ast), at any depth (function-level imports included).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("sim", "controllers", "predictor", "experiments")
# package -> the project packages it must not import
FORBIDDEN = {
    "sim": {"controllers", "predictor", "experiments"},
    "controllers": {"predictor", "experiments"},
    "predictor": {"controllers", "experiments"},
    "experiments": set(),
}


def imported_packages(path: Path) -> list[tuple[int, str]]:
    """(line, top-level package) of every absolute import in a module."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name.split(".")[0]) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module.split(".")[0]))
    return out


def _modules(pkg: str) -> list[Path]:
    return sorted((ROOT / pkg).rglob("*.py"))


@pytest.mark.parametrize("pkg", PACKAGES)
def test_no_upward_import(pkg):
    assert _modules(pkg), f"no modules found under {ROOT / pkg}"
    bad = [f"{p.relative_to(ROOT)}:{line} imports {top}" for p in _modules(pkg)
           for line, top in imported_packages(p) if top in FORBIDDEN[pkg]]
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_the_checker_sees_function_level_imports(tmp_path):
    f = tmp_path / "m.py"
    f.write_text("import os\n\ndef g():\n    from controllers.base import Observation\n    import predictor.ours\n")
    assert imported_packages(f) == [(1, "os"), (4, "controllers"), (5, "predictor")]
