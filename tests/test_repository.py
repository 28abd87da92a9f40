"""What keeps the repository self-contained and readable: it cites no path outside itself, the
recipes stay short enough to read their loop top to bottom, the tracking layer stays thin, and
nothing reaches into Hydra's or MLflow's private modules."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def tracked_files() -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    return [ROOT / f for f in out.stdout.split("\0") if f and (ROOT / f).is_file()]


def text_of(path: Path) -> str | None:
    try:
        return path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError):
        return None


def test_no_file_cites_a_path_outside_the_repository():
    outside = "../" + "shared"  # split so that this file does not cite it either
    hits = [str(p.relative_to(ROOT)) for p in tracked_files() if outside in (text_of(p) or "")]
    assert not hits, f"files citing {outside}: {hits} (what users need lives in docs/, e.g. docs/PROBLEM.md)"


def test_recipes_are_short_and_tracking_is_thin():
    long = {p.name: n for p in (ROOT / "recipes").glob("*.py") if (n := len(p.read_text().splitlines())) > 160}
    assert not long, f"recipes over 160 lines: {long}"
    tracking = sum(len(p.read_text().splitlines()) for p in (ROOT / "torchrl_bldg" / "tracking").glob("*.py"))
    assert tracking <= 1300, f"torchrl_bldg/tracking/ has {tracking} lines"


def test_no_private_hydra_or_mlflow_api():
    for p in (ROOT / "torchrl_bldg").rglob("*.py"):
        src = p.read_text()
        for private in ("hydra._internal", "_upgrade_db", "_initialize_tables", "_get_latest_schema_revision"):
            assert private not in src, f"{p.relative_to(ROOT)} uses {private}"
