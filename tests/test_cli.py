"""The command line: `dexlab up` runs the whole stack and stops it all; submit/jobs/store/record."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from client import BusTimeout, Client, DexlabError


def dexlab(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "dexlab", *args], capture_output=True,
                          text=True, timeout=timeout)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_up_submit_wait_and_sigterm_stops_everything(tmp_path: Path, endpoint: str):
    up = subprocess.Popen([sys.executable, "-m", "dexlab", "up", "--workers", "1", "--listen",
                           endpoint, "--data", str(tmp_path / "data")],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                with Client(connect=endpoint, timeout=1) as dx:
                    dx.jobs()
                    break
            except (BusTimeout, DexlabError, Exception):
                assert time.monotonic() < deadline, "dexlab up did not come up"
                time.sleep(0.3)
        done = dexlab("submit", "es_primitive", "--connect", endpoint, "--param",
                      "optimizer.max_generations=3", "--param", "goal.pose=[5,0,0,0,0,0]",
                      "--wait")
        assert done.returncode == 0, done.stderr
        job_id = done.stdout.splitlines()[0].strip()
        assert json.loads(done.stdout[done.stdout.index("{"):])["state"] == "done"
        listing = dexlab("jobs", "--connect", endpoint)
        assert job_id in listing.stdout and "done" in listing.stdout
        stored = dexlab("store", "list", "--connect", endpoint)
        assert f"{job_id}.primitive" in stored.stdout
        bad = dexlab("submit", "es_primitive", "--connect", endpoint, "--param",
                     "optimizer.sigma0=-1")
        assert bad.returncode == 2 and "sigma0" in bad.stderr
        children = subprocess.run(["pgrep", "-P", str(up.pid)], capture_output=True,
                                  text=True).stdout.split()
        assert len(children) == 5  # router, orchestrator, store, recorder, one worker
    finally:
        up.send_signal(signal.SIGTERM)
        up.wait(timeout=30)
    assert up.returncode == 0
    time.sleep(0.5)
    assert not [p for p in children if _alive(int(p))]
    record = next((tmp_path / "data" / "records").glob(f"{job_id}*.mcap"))
    shown = json.loads(dexlab("record", "show", str(record)).stdout)
    assert shown["final_state"] == "done" and shown["channels"]["/trials/result"] >= 9


def test_schemas_command_writes_json_schemas(tmp_path: Path):
    out = dexlab("schemas", str(tmp_path / "s"))
    assert out.returncode == 0
    spec = json.loads((tmp_path / "s" / "JobSpec.json").read_text())
    assert "es_primitive" in json.dumps(spec) and (tmp_path / "s" / "Error.json").exists()


def test_bench_dispatch_reports_what_one_orchestrator_feeds():
    out = dexlab("bench", "dispatch", "--workers", "1,2", "--trials", "400", "--json",
                 timeout=240)
    assert out.returncode == 0, out.stderr[-2000:]
    summary = json.loads(out.stdout.strip().splitlines()[-1])
    assert [r["workers"] for r in summary["runs"]] == [1, 2]
    assert all(r["trials"] == 400 for r in summary["runs"])  # every trial counted, once
    assert summary["trials_per_s"] == max(r["trials_per_s"] for r in summary["runs"]) > 0
    assert summary["es_trial_ms"] > 0 and summary["orchestrator_cpu_ms_per_trial"] > 0
    assert summary["feed_ratio"] == summary["es_trial_ms"] / summary[
        "orchestrator_cpu_ms_per_trial"]
