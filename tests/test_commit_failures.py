"""A transaction the database refuses (an I/O error, a full disk) takes the in-memory state of
its jobs back with it: the orchestrator logs it, keeps answering reads, retries, and every
trial is still counted exactly once.

The orchestrator runs in-process on a real router and store; a real `null` worker process
runs the trials. Faults are an `sqlite3.OperationalError` raised inside the transaction, and a
real small filesystem (tmpfs) that fills up (skipped where this user may not mount one).
"""

from __future__ import annotations

import shutil
import sqlite3
import subprocess
import time
from pathlib import Path

import pytest

from bus import open_session
from client import Client
from dexlab.stack import Stack
from orchestrator.driver import DriverConfig
from orchestrator.service import Orchestrator, OrchestratorConfig
from schemas.null import NullJob
from tests.test_batches import counted
from tests.test_faults import until


def _orchestrator(session, st: Stack, data_dir: Path) -> Orchestrator:
    cfg = OrchestratorConfig(data_dir=data_dir, keys=st.keys,
                             driver=DriverConfig(worker_grace_s=0.2, retry_s=0.2))
    orch = Orchestrator(session, cfg).start()
    st.wait_ready(timeout=30)  # its queryables have reached the router
    return orch


@pytest.fixture
def bus_and_worker(tmp_path: Path, endpoint: str):
    """Router and store in this process (neither is faulted), one null worker as a real process;
    the test owns the orchestrator."""
    st = Stack(data_dir=tmp_path / "data", endpoint=endpoint, workers=0, prefix="dexlab/commit",
               services_in_process=True)
    st.start_router()
    st.start_store()
    st.start_worker(kinds=["null"])
    session = open_session(endpoint)
    yield st, session
    session.close()
    st.stop()


def test_a_refused_transaction_rolls_the_job_back_and_is_retried(bus_and_worker, monkeypatch):
    st, session = bus_and_worker
    orch = _orchestrator(session, st, st.data_dir)
    try:
        refusals = {"left": 4}
        real = orch.db.conclude_trials

        def flaky(c, rows):
            if rows and refusals["left"] > 0:
                refusals["left"] -= 1
                raise sqlite3.OperationalError("disk I/O error")
            return real(c, rows)

        monkeypatch.setattr(orch.db, "conclude_trials", flaky)
        with Client(connect=st.endpoint, prefix=st.prefix) as dx:
            # 5 ms trials: the job outlasts the refusals, so the read below finds it running
            job = dx.submit(NullJob(trials=300, width=32, sleep_s=0.005))
            until(lambda: refusals["left"] == 0, 30, "four commits refused")
            assert job.status().state == "running"  # reads answered right after a refusal
            status = job.wait(timeout=60)
        assert status.state == "done", status.error
        assert status.trials_done == 300 and status.result == {"trials": 300, "failed": 0}
        assert orch.driver.failed_commits == 4
        # memory never ran ahead of the file: every trial the job counted is concluded there
        assert counted(st.data_dir, job.id) == {"done": 300}
    finally:
        orch.stop()


def _mount_tmpfs(path: Path, size_kib: int) -> bool:
    path.mkdir(parents=True, exist_ok=True)
    if shutil.which("mount") is None:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kib}k", "tmpfs",
                           str(path)], capture_output=True).returncode == 0


def test_a_full_disk_pauses_the_job_which_resumes_once_there_is_room(bus_and_worker, tmp_path):
    st, session = bus_and_worker
    small = tmp_path / "small"
    if not _mount_tmpfs(small, 16384):
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        orch = _orchestrator(session, st, small)
        try:
            ballast = small / "ballast"
            with Client(connect=st.endpoint, prefix=st.prefix) as dx:
                job = dx.submit(NullJob(trials=4000, width=64, sleep_s=0.001))  # outlasts the fill
                until(lambda: job.status().trials_done > 200, 30, "trials counted")
                with open(ballast, "wb", buffering=0) as f:  # fill it to the last byte
                    try:
                        while True:
                            f.write(b"\0" * 4096)
                    except OSError:
                        pass
                until(lambda: orch.driver.failed_commits > 0, 30, "a commit refused, disk full")
                stalled = job.status()
                assert stalled.state == "running"
                time.sleep(0.5)
                assert job.status().trials_done == stalled.trials_done  # nothing counted
                ballast.unlink()
                status = job.wait(timeout=120)
            assert status.state == "done", status.error
            assert status.trials_done == 4000 and status.result == {"trials": 4000, "failed": 0}
            assert counted(small, job.id) == {"done": 4000}
        finally:
            orch.stop()
            orch.db.close()
    finally:
        subprocess.run(["umount", "-l", str(small)], capture_output=True)
