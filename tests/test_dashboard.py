"""`dexlab dashboard` on a real stack: its JSON and event stream over HTTP, its page in a real
(headless) Chromium driven by Playwright, and its credentials and ACL in the secure profile.

One stack with a dashboard serves the module (one more, on the secure profile, serves the last
tests). The browser tests skip when Debian's `chromium` or the `playwright` package is missing.
"""

from __future__ import annotations

import base64
import json
import shutil
import time
import urllib.error
import urllib.request
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from bus import DexlabError, open_session, request
from client import Client
from dexlab.stack import Stack
from schemas.dmp import DmpDemonstrateJob, OperatorMotion
from schemas.errors import ErrorCode
from schemas.jobs import (
    CancelReply,
    JobEvent,
    JobsList,
    JobsQuery,
    JobState,
    JobStatus,
    Progress,
    SubmitReply,
)
from schemas.keys import Keys
from schemas.novelty import ShapeData
from schemas.null import NullJob
from schemas.store import Primitive, Provenance
from services.dashboard.board import RATE_WINDOW_S, Board
from services.security import SecureProfile, init_profile
from tests.conftest import free_port

try:
    from playwright.sync_api import Page, sync_playwright
except ImportError:  # the dev extra is not installed
    sync_playwright = None

PREFIX = "dexlab/dash"
DIRECT = urllib.request.build_opener(urllib.request.ProxyHandler({}))
"""HTTP to the dashboard on 127.0.0.1, never through a proxy the environment names."""
CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
needs_browser = pytest.mark.skipif(
    CHROMIUM is None or sync_playwright is None,
    reason="needs Debian's chromium package (apt-get install chromium) and playwright "
           "(pip install -e '.[dev]'); Playwright's own browser download is not used")


def wait_until(condition: Callable[[], Any], what: str, timeout: float = 30.0) -> Any:
    """Poll `condition` until it is truthy and return it; fail the test if it never is."""
    deadline = time.monotonic() + timeout
    while not (value := condition()):
        if time.monotonic() > deadline:
            raise AssertionError(f"never happened: {what}")
        time.sleep(0.05)
    return value


def get(url: str, headers: dict[str, str] | None = None, method: str = "GET"
        ) -> tuple[int, dict[str, str], bytes]:
    """(status, headers, body) of one HTTP request; an error status is returned, not raised."""
    req = urllib.request.Request(url, headers=headers or {}, method=method)
    try:
        with DIRECT.open(req, timeout=10) as r:
            return r.status, dict(r.headers), r.read()
    except urllib.error.HTTPError as err:
        return err.code, dict(err.headers), err.read()


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Stack]:
    st = Stack(data_dir=tmp_path_factory.mktemp("dash"), endpoint=f"tcp/127.0.0.1:{free_port()}",
               services_in_process=True, workers=1, prefix=PREFIX,
               dashboard=f"127.0.0.1:{free_port()}").start()
    yield st
    st.stop()


@pytest.fixture(scope="module")
def dx(stack: Stack) -> Iterator[Client]:
    with Client(connect=stack.endpoint, prefix=PREFIX) as client:
        yield client


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM)
        yield b
        b.close()


@pytest.fixture
def page(browser: Any, stack: Stack) -> Iterator[tuple[Page, list[str]]]:
    """The dashboard open and live, with every console error and page error it logs."""
    pg = browser.new_page(viewport={"width": 1400, "height": 1100})
    errors: list[str] = []
    pg.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(stack.dashboard_url)
    pg.wait_for_selector('#conn[data-state="live"]')
    yield pg, errors
    pg.close()


def row(job_id: str) -> str:
    return f'#jobs tr[data-job="{job_id}"]'


# --- the board, alone -----------------------------------------------------------------------
def _status(state: str, done: int, updated: float, result: dict | None = None) -> JobStatus:
    return JobStatus(job_id="j-1", kind="es_table", state=state, created_at=100.0,
                     updated_at=updated, progress=Progress(done=done, total=4, unit="entries"),
                     result=result)


def _event(seq: int, when: float, best: float, state: str = "running") -> JobEvent:
    return JobEvent(job_id="j-1", seq=seq, type="progress", state=state, time=when,
                    progress=Progress(done=1, total=4, unit="entries", best=best))


def test_board_keeps_the_newest_progress_and_replaces_live_curves_by_the_result():
    board = Board()
    assert not board.on_event(_event(1, 101.0, -50.0))  # unknown job: ignored
    board.set_job(_status("running", 0, 100.5))
    assert board.on_event(_event(2, 102.0, -40.0)) and board.on_event(_event(3, 103.5, -30.0))
    board.set_job(_status("running", 0, 101.0))  # a listing older than the events
    delta = board.take_delta()
    (job,) = delta["jobs"]
    assert job["progress"]["done"] == 1 and job["progress"]["best"] == -30.0
    live = delta["curves"]["j-1"]
    assert live["x_label"] == "seconds since submitted" and not live["final"]
    assert live["series"] == {"best of the entries": [[2.0, -40.0], [3.5, -30.0]]}
    assert board.take_delta() == {}  # nothing changed since
    entries = [{"object": "box", "goal": g, "history": [-9.0, -5.0, -2.0]} for g in "ab"]
    board.set_job(_status("done", 4, 110.0, {"entries": entries}))
    final = board.take_delta()["curves"]["j-1"]
    assert final["final"] and final["x_label"] == "generation"
    assert final["series"]["box a"] == [[1.0, -9.0], [2.0, -5.0], [3.0, -2.0]]
    board.on_event(_event(4, 111.0, -1.0))  # a late event leaves the result's curve alone
    assert board.snapshot()["curves"]["j-1"] == final


def test_board_counts_worker_trials_per_second_over_its_window():
    board = Board()
    board.on_worker("w1", alive=True, now=1000.0)
    for t in range(10):
        board.on_results("w1", 5, now=1000.0 + t)
    board.on_worker("w1", alive=False, now=1009.5)
    (w,) = board.snapshot(now=1010.0)["workers"]
    assert w == {"worker_id": "w1", "alive": False, "trials": 50, "rate": 5.0, "seen": 1009.5}
    assert board.snapshot(now=1010.0 + RATE_WINDOW_S)["workers"][0]["rate"] == 0.0


# --- HTTP, no browser ------------------------------------------------------------------------
def test_state_job_and_record_endpoints(stack: Stack, dx: Client):
    url = stack.dashboard_url
    job = dx.submit(NullJob(trials=5))
    assert job.wait(timeout=30).state == JobState.DONE

    def listed() -> dict[str, Any] | None:
        state = json.loads(get(f"{url}api/state")[2])
        jobs = {j["job_id"]: j for j in state["jobs"]}
        files = state["records"].get(job.id, [])
        return state if jobs.get(job.id, {}).get("state") == "done" and files and files[0][
            "bytes"] else None
    state = wait_until(listed, "the finished job and its recording on /api/state")
    assert any(w["alive"] for w in state["workers"])
    assert {s.split("/")[0] for s in state["services"]} >= {"orchestrator", "store", "recorder"}

    name = state["records"][job.id][0]["name"]
    status, headers, body = get(f"{url}records/{name}")
    assert status == 200 and body.startswith(b"\x89MCAP0\r\n")
    assert name in headers["content-disposition"]
    for bad in ("..%2F..%2Fetc%2Fpasswd", "nothing.mcap"):
        assert get(f"{url}records/{bad}")[0] == 404

    status, _, body = get(f"{url}api/jobs/{job.id}")
    assert status == 200 and json.loads(body)["result"] == {"trials": 5, "failed": 0}
    status, _, body = get(f"{url}api/jobs/j-nosuchjob00")
    assert status == 404 and json.loads(body)["error"]["code"] == "not_found"
    status, _, body = get(f"{url}api/jobs/{'x' * 200}")
    assert status == 400 and json.loads(body)["error"]["field"] == "job_id"


def test_cancel_needs_its_header_and_other_hosts_are_refused(stack: Stack, dx: Client):
    url = stack.dashboard_url
    job = dx.submit(NullJob(trials=1000, sleep_s=0.05, width=1))
    status, _, body = get(f"{url}api/jobs/{job.id}/cancel", method="POST")
    assert status == 400 and json.loads(body)["error"]["field"] == "x-dexlab-dashboard"
    assert not job.status().state.final
    status, _, body = get(f"{url}api/jobs/{job.id}/cancel", method="POST",
                          headers={"X-Dexlab-Dashboard": "1"})
    assert status == 200 and json.loads(body) == {"job_id": job.id, "state": "cancelled"}
    assert job.status().state == JobState.CANCELLED
    assert get(f"{url}api/state", headers={"Host": "dexlab.attacker.example"})[0] == 400


def test_event_stream_starts_with_a_snapshot_then_sends_updates(stack: Stack, dx: Client):
    with DIRECT.open(f"{stack.dashboard_url}api/events", timeout=20) as stream:
        assert stream.headers["content-type"].startswith("text/event-stream")

        def next_event() -> tuple[str, dict[str, Any]]:
            kind, data = "", ""
            while True:
                line = stream.readline().decode().rstrip("\n")
                if line.startswith("event: "):
                    kind = line[7:]
                elif line.startswith("data: "):
                    data = line[6:]
                elif not line and kind:
                    return kind, json.loads(data)

        kind, snapshot = next_event()
        assert kind == "snapshot" and {"jobs", "curves", "workers", "primitives"} <= set(snapshot)
        job = dx.submit(NullJob(trials=3))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            kind, update = next_event()
            assert kind == "update"
            done = [j for j in update.get("jobs", []) if j["job_id"] == job.id
                    and j["state"] == "done"]
            if done:
                assert done[0]["progress"]["done"] == 3
                return
        raise AssertionError("the stream never said the job was done")


# --- the page in a real browser --------------------------------------------------------------
@needs_browser
def test_page_loads_live_without_console_errors(page: tuple[Page, list[str]], tmp_path: Path):
    pg, errors = page
    pg.wait_for_selector("#workers tr[data-worker] .dot.alive")
    assert "orchestrator" in pg.inner_text("#services")
    pg.screenshot(path=str(tmp_path / "dashboard-empty.png"), full_page=True)
    assert errors == []


@needs_browser
def test_a_job_appears_and_its_progress_advances_without_reload(page, dx: Client):
    pg, errors = page
    pg.evaluate("window.notReloaded = true")
    job = dx.submit(NullJob(trials=30, sleep_s=0.1, width=1, name="sleepy"))
    pg.wait_for_selector(row(job.id))
    pg.wait_for_function("id => { const tr = document.querySelector(`tr[data-job='${id}']`);"
                         " return +tr.dataset.done > 0 && +tr.dataset.done < 30; }", arg=job.id)
    pg.wait_for_function("id => { const tr = document.querySelector(`tr[data-job='${id}']`);"
                         " return tr.dataset.state === 'done' && tr.dataset.done === '30'; }",
                         arg=job.id, timeout=30_000)
    assert pg.evaluate("window.notReloaded") is True
    assert "sleepy" in pg.inner_text(row(job.id))
    link = pg.locator(f"{row(job.id)} .c-records a")
    wait_until(link.count, "the link to the job's MCAP", 10)
    assert link.first.get_attribute("href") == f"/records/{job.id}.mcap"
    assert errors == []


@needs_browser
def test_an_es_learning_curve_gains_points_and_its_entry_is_tabled(page, dx: Client,
                                                                   tmp_path: Path):
    pg, errors = page
    job = dx.submit({"kind": "es_primitive", "name": "curve", "goal": {"pose": [10, 0, 0, 0, 0, 0]},
                     "optimizer": {"max_generations": 40}})
    spark = f"{row(job.id)} svg.spark"
    pg.wait_for_selector(spark)

    def points() -> int:
        return int(pg.get_attribute(spark, "data-points") or 0)

    def live() -> bool:
        return pg.get_attribute(spark, "data-final") == "false"
    first = wait_until(lambda: live() and points(), "a first point of the live curve")
    pg.click(row(job.id))
    wait_until(lambda: live() and points() > first, "more points of the live curve")
    assert int(pg.get_attribute("#curve", "data-points") or 0) >= 1
    assert job.wait(timeout=60).state == JobState.DONE
    history = job.status().result["history"]
    wait_until(lambda: points() == len(history), "the finished job's curve from its result")
    pg.wait_for_selector(f'#es-table td:text-is("{job.id}.primitive")')
    cells = pg.locator(f'#es-table tr:has(td:text-is("{job.id}.primitive")) td')
    assert cells.nth(2).inner_text() == "utah_mit"  # the hand it was learned on
    assert pg.inner_text(f"{row(job.id)} .c-kind .sub") == "on utah_mit"
    pg.screenshot(path=str(tmp_path / "dashboard.png"), full_page=True)
    assert (tmp_path / "dashboard.png").stat().st_size > 20_000
    assert errors == []


@needs_browser
def test_cancel_from_the_page_cancels_the_job(page, dx: Client):
    pg, errors = page
    job = dx.submit(NullJob(trials=1000, sleep_s=0.05, width=1, name="to cancel"))
    pg.wait_for_selector(f'{row(job.id)}[data-state="running"]')
    pg.once("dialog", lambda dialog: dialog.accept())
    pg.click(f"{row(job.id)} button.cancel")
    wait_until(lambda: job.status().state == JobState.CANCELLED, "the job cancelled", 10)
    pg.wait_for_selector(f'{row(job.id)}[data-state="cancelled"]')
    assert pg.is_hidden(f"{row(job.id)} button.cancel")
    assert f"{job.id}: cancelled" in pg.inner_text("#notice")
    assert errors == []


@needs_browser
def test_a_dmp_jobs_task_error_is_shown_in_its_row(page, dx: Client):
    pg, errors = page
    job = dx.submit(DmpDemonstrateJob(motion=OperatorMotion(translation_mm=(-5.0, 0.0, 0.0),
                                                            move_s=0.5, duration_s=0.8)))
    status = job.wait(timeout=60)
    assert status.state == JobState.DONE
    text = (f"task error: e_p {status.result['e_p_cm']:.3f} cm, "
            f"e_R {status.result['e_r_rad']:.3f} rad")
    pg.wait_for_selector(f'{row(job.id)} .pmsg:text-is("{text}")')
    assert errors == []


@needs_browser
def test_a_stored_shape_is_drawn_with_its_faces_novelty(page, dx: Client):
    pg, errors = page
    novelty = [1.0, 0.5, 0.25, 0.0]
    shape = Primitive(id="j-shapes.shape-trapezoid", table="default", quality=None,
                      provenance=Provenance(job_id="j-shapes", job_kind="novelty_explore",
                                            created_at=time.time()),
                      data=ShapeData(key="trapezoid", name="trapezoid",
                                     vertices_px=[(100, 300), (300, 300), (250, 200), (150, 200)],
                                     hu=[0.2] * 7, face_novelty=novelty, object_novelty=0.44,
                                     primitive_keys=["p0"], trials=6, bored=False))
    dx.store.put_many([shape])
    card = f'.shape[data-shape="{shape.id}"]'
    pg.wait_for_selector(card, timeout=20_000)
    faces = pg.locator(f"{card} line")
    assert faces.count() == len(novelty)
    assert [faces.nth(j).locator("title").text_content() for j in range(4)] == [
        f"face {j}: novelty {v:g}" for j, v in enumerate(novelty)]
    assert "novelty 0.44, 6 pushes" in pg.inner_text(card)
    assert errors == []


# --- the secure profile ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def secure(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[Stack, SecureProfile]]:
    if shutil.which("openssl") is None:
        pytest.skip("the secure profile needs the openssl CLI")
    profile = init_profile(tmp_path_factory.mktemp("secure"), prefix=PREFIX)
    st = Stack(data_dir=tmp_path_factory.mktemp("secure-data"), prefix=PREFIX, workers=0,
               services_in_process=True, endpoint=f"tls/127.0.0.1:{free_port()}",
               configs=profile.configs(), dashboard=f"127.0.0.1:{free_port()}").start()
    yield st, profile
    st.stop()


def test_secure_dashboard_asks_for_its_credentials(secure):
    st, profile = secure
    url = st.dashboard_url
    user, password = profile.dashboard_auth.read_text().strip().split(":", 1)
    status, headers, _ = get(f"{url}api/state")
    assert status == 401 and headers["www-authenticate"].startswith("Basic")
    wrong = base64.b64encode(f"{user}:guess".encode()).decode()
    assert get(url, headers={"Authorization": f"Basic {wrong}"})[0] == 401
    right = {"Authorization": "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()}
    assert get(url, headers=right)[0] == 200
    state = wait_until(lambda: json.loads(get(f"{url}api/state", headers=right)[2])["services"],
                       "the services seen through the secure router")
    assert any(s.startswith("orchestrator/") for s in state)
    assert get(f"{url}healthz")[0] == 200  # for readiness checks; it tells nothing


def test_the_dashboard_identity_may_read_and_cancel_only(secure):
    st, profile = secure
    keys = Keys(PREFIX)
    with Client(connect=st.endpoint, prefix=PREFIX, config_file=profile.config("client")) as dx:
        job = dx.submit(NullJob(trials=10))  # no workers: it stays queued
    with open_session(st.endpoint, config_file=profile.config("dashboard")) as s:
        jobs = request(s, keys.jobs_list, JobsQuery(), JobsList).jobs
        assert job.id in {j.job_id for j in jobs}
        with pytest.raises(DexlabError) as err:
            request(s, keys.submit, NullJob(trials=1), SubmitReply, timeout=1.0)
        assert err.value.code in (ErrorCode.UNAVAILABLE, ErrorCode.TIMEOUT)
        with pytest.raises(DexlabError) as err:
            request(s, keys.store("lookup"), {"method": "shape_match", "hu": [0.1] * 7},
                    SubmitReply, timeout=1.0)
        assert err.value.code in (ErrorCode.UNAVAILABLE, ErrorCode.TIMEOUT)
        assert request(s, keys.job_cancel(job.id), None, CancelReply).state == "cancelled"


def test_compose_runs_the_dashboard_read_only_on_host_loopback():
    doc = yaml.safe_load((Path(__file__).resolve().parents[1] / "compose.yaml").read_text())
    plain, safe = doc["services"]["dashboard"], doc["services"]["dashboard-secure"]
    assert plain["command"][0] == "dashboard" and "tcp/router:7447" in plain["command"]
    assert plain["ports"] == ["127.0.0.1:8080:8080"]
    assert plain["volumes"] == ["dexlab-data:/data:ro"]
    assert "/secure/dashboard.json5" in safe["command"] and safe["profiles"] == ["secure"]
