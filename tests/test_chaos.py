"""The chaos soak, short: random kills, freezes and restarts of every process (workers,
orchestrator, store, recorder, router) under jobs of every registered kind lose nothing
(bench/chaos.py; its 30-minute figures are in BENCHMARKS.md). The faults go on until 12 were
injected and a job of every kind was submitted (at most three minutes), so a slow machine
soaks as thoroughly as a fast one; they come twice as close together as in the benchmark."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.chaos import run
from orchestrator.learners import LEARNERS
from tests.conftest import free_port

JOB_KINDS = sorted(LEARNERS)


@pytest.mark.slow(30)
def test_a_dozen_faults_under_every_kind_lose_nothing(tmp_path: Path) -> None:
    summary = run(minutes=3.0, workers=2, in_flight=2, seed=1, data_dir=tmp_path / "data",
                  port=free_port(), progress=lambda line: None, enough_faults=12, pace=0.5)
    assert summary["problems"] == [], summary
    assert summary["faults"] >= 12 and summary["fault_errors"] == []
    assert set(summary["states"]) == {"done"}
    assert sorted(summary["kinds"]) == sorted(JOB_KINDS)  # every job kind ran
    assert summary["primitives_announced"] > 0 and summary["mcap_files"] > 0
