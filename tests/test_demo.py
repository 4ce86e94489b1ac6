"""`dexlab demo` end to end (few generations): stack, table job, look-up, execution, report."""

from __future__ import annotations

from pathlib import Path

from dexlab.demo import GOALS, PROTOTYPES, run
from services.recorder import summarize
from tests.conftest import free_port


def test_demo_learns_looks_up_executes_and_reports(tmp_path: Path):
    report = run(tmp_path, workers=2, port=free_port(), generations=4)
    text = report.read_text()
    assert f"Learned {len(PROTOTYPES) * len(GOALS)} entries" in text
    assert "Generalisation to box-45 (new)" in text and "from the goal" in text
    assert text.count("configuration distance") == 4  # two configurations x two goals
    assert (tmp_path / "learning_curves.png").stat().st_size > 10_000
    (record,) = (tmp_path / "data" / "records").glob("*.mcap")
    summary = summarize(record)
    assert summary["final_state"] == "done" and summary["channels"]["/trials/result"] >= 8 * 12
