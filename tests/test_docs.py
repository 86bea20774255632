"""docs/ARCHITECTURE.md names only paths that exist."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "ARCHITECTURE.md"
TOP = ("sim/", "controllers/", "predictor/", "experiments/", "assets/", "tests/", "docs/")


def named_paths(text: str) -> list[str]:
    """Every `backticked` token that starts with a top-level folder of the repository."""
    return sorted({t for t in re.findall(r"`([^`\s]+)`", text) if t.startswith(TOP)})


def test_every_path_named_in_the_architecture_doc_exists():
    names = named_paths(DOC.read_text(encoding="utf-8"))
    assert len(names) > 40, names  # the doc lists the modules
    missing = [n for n in names if not (any(ROOT.glob(n)) if "*" in n else (ROOT / n).exists())]
    assert not missing, f"{DOC.name} names paths that do not exist: {missing}"


def test_the_path_finder_sees_files_globs_and_folders():
    text = "see `sim/world.py`, `sim/scenarios/*.toml` and `assets/data/`; not `np.ndarray` or `a/b`"
    assert named_paths(text) == ["assets/data/", "sim/scenarios/*.toml", "sim/world.py"]
