"""Demonstrations from files (Solak & Jamone): `dexlab submit dmp_demonstrate --demo FILE` and
`Client.demonstrate` on a real stack, the checks that name a bad file's row, and a demonstration
that loses its grasp failing its job (storing its DMP, marked failed, only with --keep-failed)."""

from __future__ import annotations

import json
import re
import shlex
import time
from pathlib import Path

import numpy as np
import pytest

from client import Client, DexlabError
from client.demonstrations import load_trajectory, motion_from_file
from dexlab.cli import main
from dexlab.stack import Stack
from orchestrator.learners.dmp import DmpDemonstrateLearner
from schemas.dmp import DmpDemonstrateJob, DmpDemoResult, ForceTrace
from tests.conftest import free_port

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "demo_lift.csv"
HEADER = "t,x,y,z,rx,ry,rz"


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory):
    st = Stack(data_dir=tmp_path_factory.mktemp("data"), workers=1, prefix="dexlab/demo",
               services_in_process=True, endpoint=f"tcp/127.0.0.1:{free_port()}").start()
    yield st
    st.stop()


@pytest.fixture(scope="module")
def dx(stack: Stack):
    with Client(connect=stack.endpoint, prefix=stack.prefix, timeout=10) as client:
        yield client


def example_rows() -> np.ndarray:
    return np.loadtxt(EXAMPLE, delimiter=",", comments="#", skiprows=4)


def write_csv(path: Path, rows: np.ndarray, header: str = HEADER) -> Path:
    np.savetxt(path, rows, delimiter=",", header=header, comments="", fmt="%.9g")
    return path


def drop_rows() -> np.ndarray:
    """The object pulled 60 mm away from the palm in 0.3 s: the fingertips cannot follow."""
    t = np.linspace(0.0, 0.5, 16)
    s = np.clip(t / 0.3, 0.0, 1.0)
    rows = np.zeros((len(t), 7))
    rows[:, 0], rows[:, 3] = t, -0.06 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    return rows


def cli(stack: Stack, capsys: pytest.CaptureFixture, *args: str) -> tuple[int, str, str]:
    """Run `dexlab ARGS --json` in-process against the stack: (exit code, stdout, stderr)."""
    code = 0
    try:
        main([*args, "--connect", stack.endpoint, "--prefix", stack.prefix, "--json"])
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else 1
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_readme_command_runs_and_stores_the_dmp_of_the_file(stack, dx, capsys,
                                                                 monkeypatch):
    section = (ROOT / "README.md").read_text().split("## Demonstrating from a file")[1]
    (command,) = re.findall(r"^dexlab submit dmp_demonstrate --demo .*$", section, flags=re.M)
    monkeypatch.chdir(ROOT)  # the README's path is relative to the checkout
    code, out, err = cli(stack, capsys, *shlex.split(command)[1:])
    status = json.loads(out)
    assert code == 0 and status["state"] == "done", err
    result = status["result"]
    assert result["demo_kept_grasp"] is True and result["stored"] is True
    (prim,) = dx.store.list(kind="dmp", job_id=status["job_id"])
    assert prim.data.demo_failure is None and prim.data.fit_error_mm < 1.0
    rows = example_rows()
    given = prim.provenance.settings["motion"]
    np.testing.assert_allclose(given["times_s"], rows[:, 0])
    moved = (np.asarray(prim.data.goal[:3]) - prim.data.y0[:3]) * 1000.0
    assert moved[2] == pytest.approx(10.0, abs=1.5)  # the file's 10 mm toward the palm
    assert abs(moved[1]) < 1.0
    # the recorder's MCAP of this job is a demonstration file too: its recorded frames
    record = stack.data_dir / "records" / f"{status['job_id']}.mcap"
    deadline = time.monotonic() + 15
    while True:
        try:
            times, frames = load_trajectory(record)
            break
        except Exception:  # not there yet, or not finished (1 s after the job's last event)
            if time.monotonic() > deadline:
                raise
            time.sleep(0.3)
    assert len(times) == result["samples"]
    np.testing.assert_allclose(frames, prim.data.demo_frames, atol=1e-6)
    # the file's 3 s are the DMP's duration, and `dexlab jobs` lists the task error
    assert prim.data.tau_s == pytest.approx(rows[-1, 0] - rows[0, 0], abs=1e-9)
    main(["jobs", "--connect", stack.endpoint, "--prefix", stack.prefix])
    (line,) = [x for x in capsys.readouterr().out.splitlines() if status["job_id"] in x]
    assert line.endswith(f"  [task error: e_p {result['e_p_cm']:.3f} cm, "
                         f"e_R {result['e_r_rad']:.3f} rad]")


def test_a_millimetre_csv_is_refused_before_anything_is_submitted(stack, dx, capsys,
                                                                  tmp_path):
    rows = example_rows()
    rows[:, 1:4] = rows[:, 1:4] * 1000.0 + [6.0, 0.0, -118.0]  # the object centre, in mm
    path = write_csv(tmp_path / "mm.csv", rows)
    before = len(dx.jobs(limit=1000))
    code, out, err = cli(stack, capsys, "submit", "dmp_demonstrate", "--demo", str(path))
    assert code == 2 and out == ""
    (line,) = err.strip().splitlines()
    assert "looks like millimetres; Dexlab wants metres" in line and "mm.csv line " in line
    assert len(dx.jobs(limit=1000)) == before


def test_a_nan_row_is_named_in_the_file_and_at_the_wire(stack, dx, tmp_path):
    rows = example_rows()
    rows[7, 3] = np.nan
    path = write_csv(tmp_path / "nan.csv", rows)
    with pytest.raises(ValueError, match=r"nan\.csv line 9, column z: nan is not a finite"):
        motion_from_file(path)
    with pytest.raises(ValueError, match="line 9, column z"):
        dx.demonstrate(path)
    good = motion_from_file(EXAMPLE).model_dump(mode="json", exclude_unset=True)
    bad_row = {**good, "poses": [list(p) for p in good["poses"]]}
    bad_row["poses"][7][2] = float("nan")
    with pytest.raises(DexlabError) as local:
        dx.submit({"kind": "dmp_demonstrate", "motion": bad_row})
    assert local.value.error.field.endswith("motion.poses.7.2")
    mm = {**good, "poses": [[v * 1000 for v in p[:3]] + p[3:] for p in good["poses"]]}
    raw = json.dumps({"kind": "dmp_demonstrate", "motion": mm}).encode()
    with pytest.raises(DexlabError) as server:  # the orchestrator's own check, not the client's
        dx.send_raw(dx.keys.submit, raw)
    assert server.value.error.field.endswith("motion.poses")
    assert "looks like millimetres" in server.value.error.message


def test_a_lost_grasp_fails_the_job_and_stores_nothing(dx, tmp_path):
    job = dx.demonstrate(write_csv(tmp_path / "drop.csv", drop_rows()), name="drop")
    status = job.wait(timeout=60)
    assert status.state == "failed"
    assert "lost its grasp" in status.error and "nothing stored" in status.error
    assert status.result["demo_kept_grasp"] is False and status.result["stored"] is False
    assert dx.store.list(job_id=job.id) == []


def test_keep_failed_stores_the_dmp_marked_failed_and_the_job_still_fails(stack, dx, capsys,
                                                                          tmp_path):
    path = write_csv(tmp_path / "drop.csv", drop_rows())
    code, out, err = cli(stack, capsys, "submit", "dmp_demonstrate", "--demo", str(path),
                         "--keep-failed", "--wait")
    status = json.loads(out)
    assert code == 1 and status["state"] == "failed", err
    assert "lost its grasp" in status["error"] and "stored marked failed" in status["error"]
    assert status["result"]["stored"] is True
    (prim,) = dx.store.list(kind="dmp", job_id=status["job_id"])
    assert "lost its grasp" in prim.data.demo_failure
    assert prim.provenance.settings["keep_failed"] is True


@pytest.mark.parametrize(("rows", "header", "message"), [
    (lambda r: r[:1], HEADER, r"1 data row; a demonstration needs at least 2"),
    (lambda r: np.vstack([r[:5], r[4:5], r[6:]]), HEADER,
     r"line 9: time 0\.133333 s does not come after the previous row's 0\.133333 s"),
    (lambda r: np.column_stack([r, r[:, :1]]), "t,x,y,z,qx,qy,qz,qw",
     r"line 3: columns t,x,y,z,qx,qy,qz,qw; expected t,x,y,z,rx,ry,rz .*quaternions"),
    (lambda r: np.column_stack([r[:, 0], r[:, 1:4], np.degrees(r[:, 4:])]), HEADER,
     r"line \d+: the rotation vector .* more than pi: degrees\? Dexlab wants radians"),
    (lambda r: np.column_stack([r[:, 0] * 1000, r[:, 1:]]), HEADER,
     r"lasts 3000 s, at most 60 s \(milliseconds\? Dexlab wants seconds\)"),
    (lambda r: np.column_stack([r[:, 0] / 1000, r[:, 1:]]), HEADER,
     r"line \d+: the position moves at [\d.]+ m/s .* looks like millimetres"),
    (lambda r: r[:, [0, 3, 2, 1, 6, 5, 4]], "t,z,y,x,rz,ry,rx", None),
])
def test_a_bad_file_is_a_one_line_error_naming_its_row(tmp_path, rows, header, message):
    path = tmp_path / "demo.csv"
    path.write_text("# comment\n\n" + header + "\n" + "\n".join(
        ",".join(f"{v:.9g}" for v in row) for row in rows(example_rows())) + "\n")
    if message is None:  # columns in another order, named by the header
        assert motion_from_file(path) == motion_from_file(EXAMPLE)
        return
    with pytest.raises(ValueError, match=message) as exc:
        motion_from_file(path)
    assert "\n" not in str(exc.value)


def test_npy_axes_and_headerless_files(tmp_path):
    times, poses = load_trajectory(EXAMPLE)
    table = np.column_stack([times, poses])
    np.save(tmp_path / "demo.npy", table)
    np.savetxt(tmp_path / "plain.csv", table, delimiter=",")
    assert motion_from_file(tmp_path / "demo.npy") == motion_from_file(tmp_path / "plain.csv")
    table[12, 4] += 0.1  # the x axis is no longer unit length
    np.save(tmp_path / "bent.npy", table)
    with pytest.raises(ValueError, match=r"bent\.npy row 12: the rotation axes are not unit"):
        motion_from_file(tmp_path / "bent.npy")
    dense = np.column_stack([np.linspace(0, 3, 3001), np.zeros((3001, 6))])
    np.save(tmp_path / "dense.npy", dense)
    thinned = motion_from_file(tmp_path / "dense.npy")
    assert len(thinned.times_s) == 151 and thinned.times_s[-1] == 3.0  # 50 rows a second


def test_a_drop_too_early_to_fit_stores_nothing_even_with_keep_failed():
    learner = DmpDemonstrateLearner(DmpDemonstrateJob(keep_failed=True))
    (ask,) = learner.ask()
    frame = [0.0, 0.0, -0.118, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    trace = ForceTrace(times_s=[0.0], forces_n=[[1.0] * 4], stiffness=[[400.0] * 4],
                       targets_n=[1.0] * 4)
    learner.tell(ask.key, DmpDemoResult(times_s=[0.0, 0.033], frames=[frame, frame],
                                        stable=False, intact=False, trace=trace))
    assert learner.done and learner.take_primitives() == []
    assert "dropped 0.03 s into the motion; too few frames" in learner.failure


def test_a_csv_saved_with_a_byte_order_mark_reads_as_without(tmp_path):
    """Spreadsheets write UTF-8 with a byte-order mark; its header is the same header."""
    plain = write_csv(tmp_path / "plain.csv", example_rows())
    marked = tmp_path / "marked.csv"
    marked.write_bytes(b"\xef\xbb\xbf" + plain.read_bytes())
    assert motion_from_file(marked) == motion_from_file(plain)
