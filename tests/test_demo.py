"""`dexlab demo` end to end (few generations): stack, table job, es_apply job, report."""

from __future__ import annotations

from pathlib import Path

from dexlab.demo import GOALS, PROTOTYPES, run
from services.recorder_files import summarize
from tests.conftest import free_port


def test_demo_learns_looks_up_executes_and_reports(tmp_path: Path):
    report = run(tmp_path, workers=2, port=free_port(), generations=4)
    text = report.read_text()
    assert f"Learned {len(PROTOTYPES) * len(GOALS)} entries" in text
    assert "Generalisation to box-45 (new)" in text and "from the goal" in text
    assert text.count("configuration distance") == 4  # two configurations x two goals
    assert (tmp_path / "learning_curves.png").stat().st_size > 10_000
    records = sorted((tmp_path / "data" / "records").glob("*.mcap"))
    summaries = [summarize(r) for r in records]  # the table job's and the es_apply job's
    assert len(records) == 2 and all(s["final_state"] == "done" for s in summaries)
    assert sorted(s["channels"]["/trials/result"] for s in summaries)[-1] >= 8 * 12
