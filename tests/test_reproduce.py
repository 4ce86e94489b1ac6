"""`dexlab reproduce PAPER --quick` from the CLI: every table, plot and record a run promises.

The quick budgets are small (seconds of learning), so the numbers are not the papers'; these
tests check that each reproduction runs end to end on the real executors and writes what the
issues ask for, beside the papers' own values.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest
from mcap.reader import make_reader

from dexlab.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def reproduce(paper: str, tmp_path: Path) -> Path:
    """Run the quick reproduction of `paper` through the CLI; its run directory."""
    main(["reproduce", paper, "--quick", "--out", str(tmp_path)])
    (run_dir,) = tmp_path.iterdir()
    return run_dir


def assert_png(path: Path) -> None:
    """A PNG that decodes to a picture with something in it (not a blank canvas)."""
    assert path.read_bytes()[:8] == PNG, path
    image = cv2.imread(str(path))
    assert image is not None and min(image.shape[:2]) >= 200 and image.std() > 5, path


@pytest.mark.slow(20)
def test_fuentes_writes_table2_curves_optimisers_generalisation_insertion(tmp_path: Path):
    run = reproduce("fuentes", tmp_path)
    table2 = (run / "table2.md").read_text()
    assert "+x" in table2 and "-z" in table2 and "1.21" in table2  # the paper's +x error beside
    optimizers = (run / "optimizers.md").read_text()
    assert all(m in optimizers for m in ("modified ES", "(1+1)-ES", "CMA-ES"))
    general = (run / "generalisation.md").read_text()
    assert "cylinder" in general and "hex prism" in general  # objects that were not prototypes
    assert "**Success rate" in (run / "insertion.md").read_text()
    for png in ("learning_curves.png", "optimizers.png", "insertion.png"):
        assert_png(run / png)
    results = json.loads((run / "results.json").read_text())
    assert results["quick"] is True and results["runs"]
    report = (run / "report.md").read_text()
    assert "## Differences from the paper" in report and "still being tuned" not in report


@pytest.mark.slow(15)
def test_solak_writes_tables_i_and_ii_figure2_and_demonstrations(tmp_path: Path):
    run = reproduce("solak", tmp_path)
    report = (run / "report.md").read_text()
    assert "## Table I" in report and "## Table II" in report
    for setting in ("static 20", "static 60", "adaptive 0.0001", "adaptive 0.005"):
        assert f"| {setting} |" in report
    assert "| 0.525 | 0.542 |" in report  # the paper's static-20 errors beside ours
    assert_png(run / "fig2_forces.png")
    for demo in ("demo_translate.mcap", "demo_rotate.mcap"):
        with (run / demo).open("rb") as f:
            messages = list(make_reader(f).iter_messages())
        assert len(messages) > 10, demo  # the recorded virtual-frame trajectory


@pytest.mark.slow(15)
def test_novelty_writes_tables_1_to_3_other_shapes_and_camera_views(tmp_path: Path):
    run = reproduce("novelty", tmp_path)
    report = (run / "novelty_report.md").read_text()
    for heading in ("### Table 1", "### Table 2", "### Table 3", "## Every shape in the same run",
                    "## Camera views", "## Beyond the paper"):
        assert heading in report
    assert "Paper: 14 trials, 4 primitives." in report  # beside ours
    assert "Left alone as the mirror twin of an explored face: face " in report
    assert "| seed | per primitive: pushes | per primitive: moved |" in report  # eq. 3's readings
    assert "| paper | 14 | 14 | 0 | 4 | 14 | 14 | 0 | 4 |" in report
    pushes = sorted(run.glob("novelty_push*.png"))
    assert pushes
    for png in [*pushes, run / "novelty_workspace.png"]:
        assert_png(png)
