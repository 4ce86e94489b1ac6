"""Every `dexlab` command in the README's shell blocks, run as written and checked for what the
README says it prints. Only addresses, paths, ids and placeholders are filled in, and learning
jobs get a budget of a generation or two (`--param optimizer.max_generations=N`, which changes
no output's shape). `CHECKED` names the test that runs each command: a command added to the
README without one fails `test_every_readme_command_is_run_by_a_named_test`.

One `dexlab up` (the README's, with one worker) serves the module's client commands, in the
order a reader would type them.
"""

from __future__ import annotations

import contextlib
import importlib
import io
import json
import re
import shlex
import shutil
import signal
import subprocess
import sys
import time
import urllib.request
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

from client import Client, DexlabError
from dexlab.cli import main
from scenes.real_hands import LEAP, read_vf_map
from schemas import params
from schemas.es import EsPrimitiveJob
from schemas.es_lookup import EsApplyResult, EsCombineAnswer, EsLookupAnswer
from schemas.jobs import JobSpec
from services.recorder_files import wait_recorded
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
TINY = ["--param", "optimizer.max_generations=1"]
"""A learning job's budget here: one generation an entry (the README's default: 200)."""

HERE = "tests/test_readme_commands.py::"
CHECKED = {
    "dexlab up --workers 4 --data ./dexlab-data": HERE + "test_up_prints_the_dashboard_url",
    "dexlab submit --help": HERE + "test_submit_help_names_every_kind_once",
    "dexlab submit es_primitive --help": HERE + "test_kind_help_gives_type_units_default_meaning",
    "dexlab submit es_primitive --param goal.pose='[25,0,0,0,0,0]' --wait":
        HERE + "test_submit_wait_prints_the_id_then_the_final_status",
    "dexlab submit spec.json": HERE + "test_a_spec_file_or_inline_json_then_jobs_lists_them",
    "dexlab submit es_table --wait": HERE + "test_the_default_table_then_es_apply_on_a_new_box",
    "dexlab submit es_apply --param table=default --param scene.object.size_mm='[60,45,40]' "
    "--param goal.pose='[20,0,0,0,0,0]' --wait":
        HERE + "test_the_default_table_then_es_apply_on_a_new_box",
    "dexlab jobs": HERE + "test_a_spec_file_or_inline_json_then_jobs_lists_them",
    "dexlab cancel ID": HERE + "test_cancel_prints_the_id_and_cancelled",
    "dexlab store list --kind es": HERE + "test_store_list_prints_a_line_per_es_primitive",
    "dexlab store verify --data ./dexlab-data": HERE + "test_store_verify_counts_the_rows",
    'dexlab store lookup \'{"method": "es_table", "table": "default", "hand_config": [...], '
    '"goal": [25,0,0,0,0,0]}\'': HERE + "test_store_lookups_print_their_answers",
    'dexlab store lookup \'{"method": "es_combine", "primitive_ids": ["ID1", "ID2"], '
    '"scales": [0.5, 0.5]}\'': HERE + "test_store_lookups_print_their_answers",
    "dexlab record show ID --data dexlab-data": HERE + "test_record_show_sums_the_segments",
    "dexlab schemas ./schemas-json": HERE + "test_schemas_writes_the_json_schemas",
    "dexlab bench dispatch --json":
        "tests/test_cli.py::test_bench_dispatch_reports_what_one_orchestrator_feeds",
    "dexlab up": HERE + "test_up_prints_the_dashboard_url",
    "dexlab dashboard --connect tcp/HOST:7447 --data ./dexlab-data --listen 127.0.0.1:8080":
        HERE + "test_the_dashboard_runs_alone_beside_the_stack",
    "dexlab reproduce fuentes [--quick]": "tests/test_reproduce.py::"
        "test_fuentes_writes_table2_curves_optimisers_generalisation_insertion",
    "dexlab reproduce solak [--quick]": "tests/test_reproduce.py::"
        "test_solak_writes_tables_i_and_ii_figure2_and_demonstrations",
    "dexlab reproduce novelty [--quick]": "tests/test_reproduce.py::"
        "test_novelty_writes_tables_1_to_3_other_shapes_and_camera_views",
    "dexlab submit es_table --param table=boxes --wait --param 'objects=[{\"size_mm\": [60, 40, "
    "40]}, {\"size_mm\": [60, 50, 40]}]' --param 'goals=[{\"pose\": [20, 0, 0, 0, 0, 0]}, "
    "{\"pose\": [0, 20, 0, 0, 0, 0]}]'": HERE + "test_the_boxes_table_then_one_apply_document",
    "dexlab submit es_apply --param table=boxes --param scene.object.size_mm='[60,45,40]' "
    "--param goal.pose='[20,0,0,0,0,0]' --wait --json":
        HERE + "test_the_boxes_table_then_one_apply_document",
    **{cmd: HERE + "test_bring_your_own_hand_checked_calibrated_then_learned_on" for cmd in (
        "dexlab hand check leap",
        "dexlab hand calibrate examples/my_hand.json --out my_hand_vf.json",
        "dexlab hand check examples/my_hand.json --vf-map my_hand_vf.json",
        "dexlab submit es_primitive --param scene.hand.name=mjcf --param "
        "scene.hand.model=@examples/my_hand.json --param goal.pose='[25,0,0,0,0,0]' --wait")},
    "dexlab submit dmp_demonstrate --demo examples/demo_lift.csv --wait":
        "tests/test_demo_files.py::test_the_readme_command_runs_and_stores_the_dmp_of_the_file",
    **{cmd: HERE + "test_services_started_one_by_one_in_any_order_run_a_job" for cmd in (
        "dexlab router --listen tcp/0.0.0.0:7447",
        "dexlab store --connect tcp/10.0.0.1:7447 --data /var/lib/dexlab",
        "dexlab orchestrator --connect tcp/10.0.0.1:7447 --data /var/lib/dexlab",
        "dexlab recorder --connect tcp/10.0.0.1:7447 --data /var/lib/dexlab",
        "dexlab worker --connect tcp/10.0.0.1:7447")},
    "dexlab secure init ./secure --host 10.0.0.1 --host lab-router [--config-dir /etc/dexlab]":
        HERE + "test_the_secure_profile_commands_run_a_table",
    **{cmd: HERE + "test_the_secure_profile_commands_run_a_table" for cmd in (
        "dexlab router --listen tls/0.0.0.0:7447 --config secure/router.json5",
        "dexlab store --connect tls/10.0.0.1:7447 --data /var/lib/dexlab --config "
        "secure/store.json5",
        "dexlab orchestrator --connect tls/10.0.0.1:7447 --data /var/lib/dexlab --config "
        "secure/orchestrator.json5",
        "dexlab recorder --connect tls/10.0.0.1:7447 --data /var/lib/dexlab --config "
        "secure/recorder.json5",
        "dexlab worker --connect tls/10.0.0.1:7447 --config secure/worker.json5",
        "dexlab submit es_table --connect tls/10.0.0.1:7447 --config secure/client.json5 "
        "--wait")},
}


def shell_commands() -> list[str]:
    """Every command line of the README's sh blocks: continuations joined, comments dropped,
    runs of spaces squeezed."""
    out = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            command = " ".join(re.sub(r"(^|\s)#.*$", "", line).split())
            if command:
                out.append(command)
    return out


def readme(command: str) -> list[str]:
    """The arguments after `dexlab` of README command `command` (a key of `CHECKED`)."""
    assert command in shell_commands() and command in CHECKED, command
    return shlex.split(command)[1:]


def swap(args: list[str], old: str, new: str) -> list[str]:
    """`args` with the argument `old` replaced by `new` (the README must still have `old`)."""
    assert old in args, (old, args)
    return [new if a == old else a for a in args]


def test_every_readme_command_is_run_by_a_named_test() -> None:
    commands = [c for c in shell_commands() if c.startswith("dexlab ")]
    assert sorted(set(commands)) == sorted(CHECKED)
    for test in CHECKED.values():
        path, name = test.split("::")
        module = importlib.import_module(path.removesuffix(".py").replace("/", "."))
        assert callable(getattr(module, name, None)), test


def served(endpoint: str, procs: list[subprocess.Popen], config: Path | None = None) -> None:
    """Wait (60 s at most, while every process lives) until the job API answers there."""
    deadline = time.monotonic() + 60
    while True:
        try:
            with Client(connect=endpoint, timeout=1, config_file=config) as dx:
                dx.jobs()
                return
        except DexlabError:
            assert time.monotonic() < deadline, f"nothing answers jobs on {endpoint}"
            assert all(p.poll() is None for p in procs), [p.args for p in procs if p.poll()]
            time.sleep(0.3)


@dataclass
class Up:
    """The README's `dexlab up`, where it listens and keeps its data, and what it printed."""

    proc: subprocess.Popen
    endpoint: str
    data: Path
    log: Path


@pytest.fixture(scope="module")
def up(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Up]:
    root = tmp_path_factory.mktemp("readme")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = swap(swap(readme("dexlab up --workers 4 --data ./dexlab-data"), "4", "1"),
                "./dexlab-data", str(root / "data"))
    log = root / "up.log"
    with log.open("w") as out:
        proc = subprocess.Popen([sys.executable, "-m", "dexlab", *args, "--listen", endpoint],
                                stdout=out, stderr=subprocess.STDOUT, cwd=root)
    served(endpoint, [proc])
    yield Up(proc, endpoint, root / "data", log)
    proc.send_signal(signal.SIGTERM)
    proc.wait(timeout=30)


@dataclass
class Ran:
    """What one in-process `dexlab` command did."""

    code: int
    out: str
    err: str


def in_process(args: list[str]) -> Ran:
    """Run `dexlab ARGS` in this process (no interpreter start-up a command, and usable by a
    module's fixtures): its exit code and what it printed."""
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(args)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 1
    return Ran(code, out.getvalue(), err.getvalue())


@pytest.fixture
def run(up: Up) -> Iterator:
    """Run `dexlab ARGS` in-process against the module's stack (`connect=False`: as given)."""
    def call(args: list[str], connect: bool = True) -> Ran:
        return in_process([*args, *(["--connect", up.endpoint] if connect else [])])

    yield call


def finished_status(ran: Ran, kind: str) -> dict:
    """`submit --wait`'s output for people: the job id, its final row, `result:` and JSON."""
    assert ran.code == 0, ran.err[-2000:]
    job_id, row, *rest = ran.out.splitlines()
    assert row.split()[:3] == [job_id, kind, "done"], row
    assert rest[0] == "result: {"
    return {"job_id": job_id, "result": json.loads("\n".join(rest)[len("result: "):])}


def test_up_prints_the_dashboard_url(up: Up) -> None:
    """`dexlab up` ... prints "dashboard: http://127.0.0.1:8080/" (a free port when that one
    is taken)."""
    deadline = time.monotonic() + 60
    while not (urls := re.findall(r"^dashboard: (http://127\.0\.0\.1:\d+/)$",
                                  up.log.read_text(), re.M)):
        assert time.monotonic() < deadline and up.proc.poll() is None, up.log.read_text()
        time.sleep(0.2)
    (url,) = urls  # printed once the whole stack is up
    with urllib.request.urlopen(url, timeout=10) as page:
        assert page.status == 200 and "text/html" in page.headers["Content-Type"]


def test_submit_help_names_every_kind_once(run) -> None:
    """`dexlab submit --help`: every job kind, one entry each (a name, then what it does)."""
    out = run(readme("dexlab submit --help"), connect=False)
    assert out.code == 0
    for kind in params.kinds(JobSpec):
        assert len(re.findall(rf"^  {kind}  +\S", out.out, flags=re.M)) == 1, kind


def test_kind_help_gives_type_units_default_meaning(run) -> None:
    """`dexlab submit es_primitive --help`: its parameters: type, units, default, meaning."""
    out = run(readme("dexlab submit es_primitive --help"), connect=False)
    assert out.code == 0
    lines = out.out.splitlines()
    for p in params.params(EsPrimitiveJob):
        (at,) = [i for i, ln in enumerate(lines) if ln.startswith(f"  {p.name} ")]
        head = " ".join(lines[at].split()[1:])
        assert head.startswith(p.type) and ("default " in head or "required" in head), head
        assert not p.units or f"[{p.units}]" in head, (p.name, head)
        meaning = " ".join(" ".join(lines[at + 1:at + 4]).split())
        assert not p.description or meaning.startswith(" ".join(p.description.split()[:3]))


@pytest.fixture(scope="module")
def primitive(up: Up) -> dict:
    """The README's es_primitive, learned for two generations."""
    args = readme("dexlab submit es_primitive --param goal.pose='[25,0,0,0,0,0]' --wait")
    ran = in_process([*args, "--param", "optimizer.max_generations=2", "--connect", up.endpoint])
    return finished_status(ran, "es_primitive")


def test_submit_wait_prints_the_id_then_the_final_status(primitive: dict) -> None:
    assert len(primitive["result"]["command"]) == 6
    assert primitive["result"]["pose_goal"] == [25, 0, 0, 0, 0, 0]


def test_a_spec_file_or_inline_json_then_jobs_lists_them(run, tmp_path, monkeypatch) -> None:
    """`dexlab submit spec.json` (or the spec inline) prints the job's id; `dexlab jobs` lists
    a row per job, `dexlab jobs ID` shows one."""
    monkeypatch.chdir(tmp_path)
    Path("spec.json").write_text('{"kind": "null"}')
    from_file = run(readme("dexlab submit spec.json"))
    inline = run(swap(readme("dexlab submit spec.json"), "spec.json", '{"kind": "null"}'))
    ids = [from_file.out.strip(), inline.out.strip()]
    assert [from_file.code, inline.code] == [0, 0] and all(re.fullmatch(r"\S+", i) for i in ids)
    listed = run(readme("dexlab jobs")).out.splitlines()
    for job_id in ids:
        (row,) = [ln for ln in listed if ln.startswith(job_id)]
        assert row.split()[1] == "null"
        assert run([*readme("dexlab jobs"), job_id]).out.splitlines()[0].split()[:2] == [
            job_id, "null"]


@pytest.fixture(scope="module")
def default_table(up: Up) -> dict:
    """The README's default table (2 boxes x 5 goals), one generation an entry."""
    ran = in_process([*readme("dexlab submit es_table --wait"), *TINY, "--connect", up.endpoint])
    return finished_status(ran, "es_table")


def test_the_default_table_then_es_apply_on_a_new_box(run, default_table: dict) -> None:
    assert len(default_table["result"]["entries"]) == 10
    ran = run(readme("dexlab submit es_apply --param table=default --param scene.object."
                     "size_mm='[60,45,40]' --param goal.pose='[20,0,0,0,0,0]' --wait"))
    result = EsApplyResult.model_validate(finished_status(ran, "es_apply")["result"])
    assert result.object.size_mm == (60, 45, 40) and result.goal == [20, 0, 0, 0, 0, 0]
    assert not result.extrapolated and "warning" not in ran.err  # between the table's boxes
    assert len(result.neighbours) == 4 and not result.stored


def test_cancel_prints_the_id_and_cancelled(run) -> None:
    long = run(["submit", "es_primitive", "--param", "optimizer.max_generations=10000"])
    job_id = long.out.strip()
    ran = run(swap(readme("dexlab cancel ID"), "ID", job_id))
    assert ran.code == 0 and ran.out.split() == [job_id, "cancelled"]


def test_store_list_prints_a_line_per_es_primitive(run, primitive: dict, default_table: dict
                                                   ) -> None:
    lines = run(readme("dexlab store list --kind es")).out.splitlines()
    assert len(lines) >= 11  # the primitive and the table's ten entries
    for line in lines:
        assert re.fullmatch(r"\S+  es +table=\S+ quality=-?[\d.e+-]+", line), line
    assert any(ln.startswith(f"{primitive['job_id']}.") for ln in lines)


def test_store_lookups_print_their_answers(run, up: Up, default_table: dict) -> None:
    with Client(connect=up.endpoint) as dx:
        a, b = [p for p in dx.store.list(kind="es", table="default")
                if p.provenance.job_id == default_table["job_id"]][:2]
    (lookup,) = [c for c in CHECKED if '"method": "es_table"' in c]
    query = swap(readme(lookup), readme(lookup)[-1], readme(lookup)[-1].replace(
        "[...]", json.dumps(a.data.hand_config)))
    ran = run(query)
    answer = EsLookupAnswer.model_validate_json(ran.out)  # one JSON document
    assert ran.code == 0 and len(answer.command) == 6 and answer.neighbours
    assert not answer.extrapolated and "warning" not in ran.err  # goal 25: a default goal
    (combine,) = [c for c in CHECKED if '"method": "es_combine"' in c]
    arg = readme(combine)[-1].replace("ID1", a.id).replace("ID2", b.id)
    ran = run(swap(readme(combine), readme(combine)[-1], arg))
    combined = EsCombineAnswer.model_validate_json(ran.out)
    assert combined.command == pytest.approx(
        [0.5 * x + 0.5 * y for x, y in zip(a.data.command, b.data.command, strict=True)])


def test_store_verify_counts_the_rows(run, up: Up, default_table: dict) -> None:
    """Offline, beside the running store: nothing damaged, exit code 0."""
    args = swap(readme("dexlab store verify --data ./dexlab-data"), "./dexlab-data",
                str(up.data))
    ran = run(args, connect=False)
    assert ran.code == 0, ran.err
    (summary,) = ran.out.splitlines()
    assert re.fullmatch(r"\d+ rows, 0 damaged, 0 of a newer data version", summary), summary


def test_record_show_sums_the_segments(run, up: Up, primitive: dict) -> None:
    assert wait_recorded([primitive["job_id"]], up.data / "records", timeout_s=30)
    args = swap(swap(readme("dexlab record show ID --data dexlab-data"), "ID",
                     primitive["job_id"]), "dexlab-data", str(up.data))
    shown = json.loads(run(args, connect=False).out)
    assert shown["job_id"] == primitive["job_id"] and shown["final_state"] == "done"
    assert shown["segments"] == len(shown["files"]) >= 1 and shown["finished"]


def test_schemas_writes_the_json_schemas(run, tmp_path, monkeypatch) -> None:
    monkeypatch.chdir(tmp_path)
    ran = run(readme("dexlab schemas ./schemas-json"), connect=False)
    written = sorted((tmp_path / "schemas-json").glob("*.json"))
    assert ran.out.strip() == f"wrote {len(written)} JSON Schemas to schemas-json"
    assert "JobSpec.json" in [p.name for p in written]


def test_the_dashboard_runs_alone_beside_the_stack(up: Up, primitive: dict) -> None:
    port = free_port()
    args = readme("dexlab dashboard --connect tcp/HOST:7447 --data ./dexlab-data --listen "
                  "127.0.0.1:8080")
    args = swap(swap(swap(args, "tcp/HOST:7447", up.endpoint), "./dexlab-data", str(up.data)),
                "127.0.0.1:8080", f"127.0.0.1:{port}")
    proc = subprocess.Popen([sys.executable, "-m", "dexlab", *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/state",
                                            timeout=5) as reply:
                    state = json.loads(reply.read())
                if any(j["job_id"] == primitive["job_id"] for j in state["jobs"]):
                    break
            except OSError:
                pass
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.3)
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=30)


def test_the_boxes_table_then_one_apply_document(run) -> None:
    """The README's boxes table, then its es_apply: one `EsApplyResult` document on stdout,
    with a warning on stderr exactly when the lookup is extrapolated."""
    (table,) = [c for c in CHECKED if c.startswith("dexlab submit es_table --param table=boxes")]
    learned = finished_status(run([*readme(table), *TINY]), "es_table")
    assert len(learned["result"]["entries"]) == 4
    (apply,) = [c for c in CHECKED if c.startswith("dexlab submit es_apply --param table=boxes")]
    ran = run(readme(apply))
    assert ran.code == 0, ran.err[-2000:]
    result = EsApplyResult.model_validate_json(ran.out)
    assert result.position_error_mm >= 0 and len(result.neighbours) == 4
    assert ("warning" in ran.err) == result.extrapolated


def spawn(args: list[str], cwd: Path, logs: Path) -> subprocess.Popen:
    """Start `dexlab ARGS` in `cwd`, its output in `logs/<its first two words>.log`."""
    with (logs / f"{'-'.join(args[:2])}.log").open("w") as out:
        return subprocess.Popen([sys.executable, "-m", "dexlab", *args], cwd=cwd, stdout=out,
                                stderr=subprocess.STDOUT)


def stop(procs: list[subprocess.Popen]) -> None:
    for proc in procs:
        proc.send_signal(signal.SIGTERM)
    for proc in procs:
        proc.wait(timeout=30)


@pytest.mark.slow(5)
def test_services_started_one_by_one_in_any_order_run_a_job(tmp_path) -> None:
    """The README's machine A and B commands on loopback, the router started last: the
    services wait for it, then a job runs."""
    port = free_port()
    commands = [c for c in CHECKED if c.startswith("dexlab ") and "tcp/10.0.0.1" in c]
    (router,) = [c for c in CHECKED if c.startswith("dexlab router --listen tcp/")]
    procs = []
    try:
        for command in [*commands, router]:
            args = [a.replace("10.0.0.1:7447", f"127.0.0.1:{port}").replace(
                "0.0.0.0:7447", f"127.0.0.1:{port}") for a in readme(command)]
            procs.append(spawn(swap(args, "/var/lib/dexlab", str(tmp_path)) if "--data" in args
                               else args, tmp_path, tmp_path))
        served(f"tcp/127.0.0.1:{port}", procs)  # a client fails at once: wait for the API
        ran = in_process(["submit", "null", "--wait", "--json", "--connect",
                          f"tcp/127.0.0.1:{port}"])
        assert ran.code == 0 and json.loads(ran.out)["state"] == "done", ran.err[-2000:]
    finally:
        stop(procs)


@pytest.mark.slow(10)
def test_the_secure_profile_commands_run_a_table(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """`dexlab secure init` for this machine, then the README's TLS commands from the
    directory holding `secure/`: the client's es_table job is learned and stored."""
    monkeypatch.chdir(tmp_path)  # the client commands run in-process, where `secure/` is
    init = readme("dexlab secure init ./secure --host 10.0.0.1 --host lab-router "
                  "[--config-dir /etc/dexlab]")
    init = swap(init[:init.index("[--config-dir")], "10.0.0.1", "127.0.0.1")
    made = in_process(init)
    assert made.code == 0, made.err
    assert "client" in made.out and (tmp_path / "secure" / "client.json5").exists()
    port = free_port()

    def local(command: str) -> list[str]:
        args = [a.replace("10.0.0.1:7447", f"127.0.0.1:{port}").replace(
            "0.0.0.0:7447", f"127.0.0.1:{port}") for a in readme(command)]
        return swap(args, "/var/lib/dexlab", str(tmp_path / "data")) if "--data" in args \
            else args

    services = [c for c in CHECKED if c.startswith("dexlab ") and "tls/" in c
                and "submit" not in c]
    (submit,) = [c for c in CHECKED if c.startswith("dexlab submit") and "tls/" in c]
    procs = [spawn(local(c), tmp_path, tmp_path) for c in services]
    try:
        served(f"tls/127.0.0.1:{port}", procs, tmp_path / "secure" / "client.json5")
        ran = in_process([*local(submit), *TINY, "--json"])
        assert ran.code == 0, ran.err[-2000:]
        status = json.loads(ran.out)
        assert status["kind"] == "es_table" and status["state"] == "done"
        assert len(status["result"]["entries"]) == 10
    finally:
        stop(procs)


def test_bring_your_own_hand_checked_calibrated_then_learned_on(
        up: Up, run, monkeypatch: pytest.MonkeyPatch) -> None:
    """README "Bring your own hand": a registered hand passes the check, calibrate writes the
    described hand's table (the LEAP hand's own), the description passes with it, and an
    es_primitive learns on the described hand in the README's stack (whose processes resolve
    the relative table file where `dexlab up` runs, as the README's reader's do)."""
    monkeypatch.chdir(up.data.parent)
    shutil.copytree(ROOT / "examples", "examples", dirs_exist_ok=True)
    out = run(readme("dexlab hand check leap"), connect=False)
    assert out.code == 0 and out.out.count("ok   leap: ") == 5, out.out
    out = run(readme("dexlab hand calibrate examples/my_hand.json --out my_hand_vf.json"),
              connect=False)
    assert out.code == 0 and out.out.startswith("my_hand_vf.json: 36 rows"), out.out
    assert read_vf_map("my_hand_vf.json") == read_vf_map(LEAP.vf_map_file or "")
    out = run(readme("dexlab hand check examples/my_hand.json --vf-map my_hand_vf.json"),
              connect=False)
    assert out.code == 0 and out.out.count("ok   examples/my_hand.json: ") == 5, out.out
    ran = run([*readme("dexlab submit es_primitive --param scene.hand.name=mjcf --param "
                       "scene.hand.model=@examples/my_hand.json --param "
                       "goal.pose='[25,0,0,0,0,0]' --wait"), *TINY])
    result = finished_status(ran, "es_primitive")["result"]
    assert result["trials"] >= 3 and len(result["command"]) == 6
    Path("my_hand_vf.json").unlink()
    ran = run([*readme("dexlab submit es_primitive --param scene.hand.name=mjcf --param "
                       "scene.hand.model=@examples/my_hand.json --param "
                       "goal.pose='[25,0,0,0,0,0]' --wait"), *TINY])
    assert ran.code == 2 and "scene.hand.model.vf_map_file: file my_hand_vf.json not found" in (
        ran.err), ran.err

