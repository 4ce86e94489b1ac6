"""The command line: `dexlab up` runs the whole stack and stops it all; submit/jobs/store/record
explain themselves (help from the schemas, unknown names with the nearest valid one, one JSON
document with --json, one line when no router answers).

One `dexlab up` serves the module; the last test stops it with SIGTERM.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from client import Client, DexlabError
from dexlab.cli import main
from schemas import params
from schemas.es import EsGoal
from schemas.jobs import JobSpec
from tests.conftest import free_port


def dexlab(*args: str) -> subprocess.CompletedProcess:
    """`dexlab ARGS` run by the command's own `main` in this process (no interpreter start-up
    a call), reported as its process would be: exit status, standard output and error."""
    out, err = io.StringIO(), io.StringIO()
    code: int = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exc:
            if isinstance(exc.code, str):
                print(exc.code, file=sys.stderr)
            code = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    return subprocess.CompletedProcess(["dexlab", *args], code, out.getvalue(), err.getvalue())


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


@dataclass
class Up:
    """A running `dexlab up` and where it lives."""

    proc: subprocess.Popen
    endpoint: str
    data: Path

    def cli(self, *args: str) -> subprocess.CompletedProcess:
        return dexlab(*args, "--connect", self.endpoint)


@pytest.fixture(scope="module")
def up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Up]:
    root = tmp_path_factory.mktemp("cli")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (root / "up.log").open("w") as log:
        proc = subprocess.Popen([sys.executable, "-m", "dexlab", "up", "--workers", "1",
                                 "--listen", endpoint, "--data", str(root / "data")],
                                stdout=log, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while True:
        try:
            with Client(connect=endpoint, timeout=1) as dx:
                dx.jobs()
                break
        except DexlabError:
            assert time.monotonic() < deadline and proc.poll() is None, "dexlab up did not come up"
            time.sleep(0.3)
    yield Up(proc, endpoint, root / "data")
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


@pytest.fixture(scope="module")
def learned(up: Up) -> dict:
    """An es_primitive learned with `submit --wait --json`: the final status it printed."""
    done = up.cli("submit", "es_primitive", "--param", "optimizer.max_generations=3",
                  "--param", "goal.pose=[5,0,0,0,0,0]", "--wait", "--json")
    assert done.returncode == 0, done.stderr[-2000:]
    status = json.loads(done.stdout)  # exactly one JSON document: extra text would not parse
    assert status["job_id"] in done.stderr  # the id (and the progress bar) went to stderr
    return status


def test_submit_help_lists_every_job_kind():
    out = dexlab("submit", "--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    for kind, model in params.kinds(JobSpec).items():
        assert f" {kind} {' '.join(params.summary(model).split()[:4])}" in text, kind


def test_kind_help_lists_dotted_parameters_from_the_schema():
    out = dexlab("submit", "es_primitive", "--help")
    assert out.returncode == 0
    text = " ".join(out.stdout.split())
    assert f"goal.pose 6 numbers default [25.0, 0.0, 0.0, 0.0, 0.0, 0.0] " \
           f"{EsGoal.model_fields['pose'].description}" in text
    assert "optimizer.sigma0 number (0, 1] [rad] default 0.05 Initial mutation std" in text
    assert "scene.object.size_mm 3 numbers [mm]" in text and " kind " not in text


def test_kind_help_shows_long_defaults_whole_and_the_fields_of_list_items():
    for kind, list_param, item in (("es_table", "objects", "ObjectSpec"),
                                   ("novelty_explore", "objects", "ShapeSpec")):
        out = dexlab("submit", kind, "--help")
        assert out.returncode == 0 and "..." not in out.stdout.split("\n", 1)[1]  # no cut
        squeezed = "".join(out.stdout.split())
        model = params.kinds(JobSpec)[kind]
        for p in params.params(model):
            assert "".join(json.dumps(p.default).split()) in squeezed, (kind, p.name)
        assert f"each item, a {item}:" in out.stdout, kind
        (listed,) = [p for p in params.params(model) if p.name == list_param]
        for q in params.params(listed.items):
            assert f"- {q.name}: {q.type}" in out.stdout, (kind, q.name)
    shapes = dexlab("submit", "novelty_explore", "--help").stdout
    assert "any simple polygon, convex or not" in " ".join(shapes.split())
    assert "counter-clockwise (a clockwise list is refused" in " ".join(shapes.split())


def test_an_unreachable_router_is_one_line_and_exit_code_2():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    for args in (("jobs",), ("store", "list", "--json"), ("submit", "null", "--wait")):
        out = dexlab(*args, "--connect", endpoint)
        assert out.returncode == 2 and out.stdout == ""
        assert out.stderr.splitlines() == [
            f"dexlab: no Dexlab router at {endpoint} (start one with `dexlab up` or pass "
            "--connect)"], args


def test_submit_wait_json_prints_one_document_and_jobs_the_final_progress(up, learned):
    assert learned["state"] == "done" and len(learned["result"]["command"]) == 6
    listing = up.cli("jobs", "--json")
    (row,) = [j for j in json.loads(listing.stdout) if j["job_id"] == learned["job_id"]]
    assert row["progress"]["done"] == row["progress"]["total"] == 3
    # a learner that stops before its budget: es_primitive's threshold met at once
    early = up.cli("submit", "es_primitive", "--param", "optimizer.threshold=-1e9", "--param",
                   "optimizer.max_generations=500", "--wait")
    assert early.returncode == 0, early.stderr[-2000:]
    job_id = early.stdout.splitlines()[0]
    shown = up.cli("jobs").stdout
    (line,) = [ln for ln in shown.splitlines() if ln.startswith(job_id)]
    done, total = line.split()[3].split("/")
    assert "done" in line and done == total and int(total) < 500, line


def test_misspelt_parameters_name_the_closest_and_submit_nothing(up, tmp_path):
    before = len(json.loads(up.cli("jobs", "--json").stdout))
    bad = up.cli("submit", "es_primitive", "--param", "goal.pos=[1,0,0,0,0,0]")
    assert bad.returncode == 2
    assert bad.stderr.splitlines() == ["dexlab: goal.pos: unknown parameter; did you mean "
                                       "goal.pose?"]
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"kind": "es_primitive", "optimizer": {"sigma00": 0.1}}))
    for source in (str(spec), spec.read_text()):  # a file, and the same as inline JSON
        bad = up.cli("submit", source)
        assert bad.returncode == 2
        assert bad.stderr.splitlines() == ["dexlab: optimizer.sigma00: unknown parameter; did "
                                           "you mean optimizer.sigma0?"]
    bad = up.cli("submit", "es_primitve")
    assert bad.returncode == 2 and "did you mean es_primitive?" in bad.stderr
    bad = up.cli("submit", "es_primitive", "--param", "optimizer.sigma0=-1")
    assert bad.returncode == 2 and "sigma0" in bad.stderr and "Traceback" not in bad.stderr
    assert len(json.loads(up.cli("jobs", "--json").stdout)) == before


def test_the_wire_error_leads_with_the_unknown_field(up):
    spec = {"kind": "es_primitive", "goal": {"pos": [1, 0, 0, 0, 0, 0]}}
    with Client(connect=up.endpoint, timeout=5) as dx:
        with pytest.raises(DexlabError) as err:
            dx.send_raw(dx.keys.submit, json.dumps(spec).encode())  # the orchestrator's Error
        assert err.value.error.field == "es_primitive.goal.pos"
        assert err.value.error.message == ("es_primitive.goal.pos: unknown field; did you mean "
                                           "es_primitive.goal.pose?")


def test_store_lookup_takes_inline_json_with_16_joint_angles(up, learned):
    (prim,) = [p for p in json.loads(up.cli("store", "list", "--json").stdout)
               if p["provenance"]["job_id"] == learned["job_id"]]
    hand_config = prim["data"]["hand_config"]
    assert len(hand_config) == 16
    query = {"method": "es_table", "table": "default", "hand_config": hand_config,
             "goal": [5, 0, 0, 0, 0, 0]}
    out = up.cli("store", "lookup", json.dumps(query), "--json")
    assert out.returncode == 0, out.stderr
    answer = json.loads(out.stdout)
    assert answer["command"] == prim["data"]["command"] and answer["extrapolated"] is False
    assert "warning" not in out.stderr
    query["goal"] = [100, 0, 0, 0, 0, 0]  # the table's goals: 5 and (the test above's) 25
    out = up.cli("store", "lookup", json.dumps(query), "--json")
    assert out.returncode == 0 and json.loads(out.stdout)["extrapolated"] is True
    (warning,) = out.stderr.splitlines()
    assert re.fullmatch(r"dexlab: warning: the query lies outside the table \(goal [\d.]+ mm/deg "
                        r"from its nearest entry, [\d.]+ between the entries used\): the "
                        r"command is extrapolated, not interpolated", warning), warning


def test_sigterm_stops_everything(up, learned):
    """Runs last: it stops the module's `dexlab up`."""
    children = subprocess.run(["pgrep", "-P", str(up.proc.pid)], capture_output=True,
                              text=True).stdout.split()
    assert len(children) == 6  # router, orchestrator, store, recorder, dashboard, one worker
    up.proc.send_signal(signal.SIGTERM)
    up.proc.wait(timeout=30)
    assert up.proc.returncode == 0
    time.sleep(0.5)
    assert not [p for p in children if _alive(int(p))]
    record = next((up.data / "records").glob(f"{learned['job_id']}*.mcap"))
    shown = json.loads(dexlab("record", "show", str(record)).stdout)
    assert shown["final_state"] == "done" and shown["channels"]["/trials/result"] >= 9


def test_schemas_command_writes_json_schemas(tmp_path: Path):
    out = dexlab("schemas", str(tmp_path / "s"))
    assert out.returncode == 0
    spec = json.loads((tmp_path / "s" / "JobSpec.json").read_text())
    assert "es_primitive" in json.dumps(spec) and (tmp_path / "s" / "Error.json").exists()


@pytest.mark.slow(15)
def test_bench_dispatch_reports_what_one_orchestrator_feeds():
    out = dexlab("bench", "dispatch", "--kind", "null,es_table", "--workers", "2",
                 "--trials", "2000", "--seconds", "0.1", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    null, es = (json.loads(line) for line in out.stdout.strip().splitlines()[-2:])
    assert (null["kind"], null["workers"]) == ("null", "null")
    assert [r["workers"] for r in null["runs"]] == [2]
    assert all(r["trials"] == 2000 for r in null["runs"])  # every trial counted, once
    assert (es["kind"], es["workers"]) == ("es_table", "stand-in (no simulation)")
    assert es["runs"][0]["trials"] >= 100  # a 0.1 s window lasts until it counted enough
    for summary in (null, es):
        assert summary["trials_per_s"] == max(r["trials_per_s"] for r in summary["runs"]) > 0
        assert summary["es_trial_ms"] > 0 and summary["orchestrator_cpu_ms_per_trial"] > 0
        assert summary["feed_ratio"] == summary["es_trial_ms"] / summary[
            "orchestrator_cpu_ms_per_trial"]
    assert null["es_trial_ms"] == es["es_trial_ms"]  # one real trial's time, for every kind
    unknown = dexlab("bench", "dispatch", "--kind", "es_tabel")
    assert unknown.returncode == 2 and unknown.stderr.splitlines() == [
        "dexlab: --kind es_tabel: not one of null, es_table, es_primitive"]


@pytest.mark.slow(10)
def test_bench_dispatch_simulates_workers_against_the_ideal_rate():
    out = dexlab("bench", "dispatch", "--sim-workers", "8", "--trial-ms", "50", "--seconds",
                 "1", "--json")
    assert out.returncode == 0, out.stderr[-2000:]
    (run,) = [json.loads(line) for line in out.stdout.splitlines() if line.startswith("{")]
    assert (run["workers"], run["trial_ms"], run["shards"]) == (8, 50.0, 1)
    assert run["ideal_per_s"] == 8 * 1000 / 50
    assert run["trials_per_s"] > 0 and run["efficiency"] == run["trials_per_s"] / 160
    assert set(run["cpu_share"]) >= {"orchestrator", "router", "recorder", "simulated workers"}
    assert run["cores_busy"] >= max(run["cpu_share"].values())  # every process, together
    assert run["saturating"] in {*run["cpu_share"], f"the machine ({run['cores']} cores)"}


def test_check_runs_a_kinds_contract_and_names_an_unknown_kind():
    """`dexlab check` runs the contract tests' checks on one kind: a line per check, exit 0."""
    learner = dexlab("check", "learner", "null")
    assert learner.returncode == 0, learner.stdout + learner.stderr
    assert learner.stdout.splitlines() == [
        "ok   null: registered", "ok   null: speaks the contract",
        "ok   null: the same seed asks the same, another seed not"]
    executor = dexlab("check", "executor", "null")
    assert executor.returncode == 0, executor.stdout + executor.stderr
    assert executor.stdout.splitlines() == [
        "ok   null: registered", "ok   null: pure and speaks the contract",
        "ok   null: another seed gives another result"]
    unknown = dexlab("check", "executor", "nul")
    assert unknown.returncode == 2 and unknown.stdout == ""
    assert unknown.stderr.splitlines() == ["dexlab: nul: unknown trial kind; did you mean null?"]
