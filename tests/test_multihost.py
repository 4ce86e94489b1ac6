"""Several hosts: network namespaces joined by veth links, services connecting by address.

Host `r` runs the router, orchestrator, store and recorder; hosts `w1..wN` each run a worker
that reaches the router at 10.77.K.1 over its own veth link (addresses exist only inside the
namespaces made here). The test process reads the shared SQLite files; a small driver runs
inside `r` to submit and wait. Skipped where namespaces cannot be made (not root, no iproute2).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from schemas.jobs import JobStatus
from schemas.null import NullJob
from tests.test_faults import long_table, until
from tests.test_jobs_bus import trial_rows

PORT = 7447
PREFIX = "dexlab/hosts"

DRIVER = """
import sys, time
from client import Client, DexlabError
from schemas.jobs import JOB_SPEC
spec = JOB_SPEC.validate_json(open(sys.argv[1]).read())
with Client(connect="tcp/127.0.0.1:{port}", prefix="{prefix}", config_file=sys.argv[3]) as dx:
    deadline = time.monotonic() + 60
    while True:
        try:
            dx.jobs(limit=1), dx.store.list(limit=1)
            workers = sum(r.ok is not None for r in dx.session.liveliness().get(
                dx.keys.all_workers, timeout=1.0))
            if workers >= int(sys.argv[2]):
                break
        except DexlabError:
            pass
        if time.monotonic() > deadline:
            sys.exit("the services did not come up")
        time.sleep(0.2)
    job = dx.submit(spec)
    print(job.id, flush=True)
    print(job.wait(timeout=240).model_dump_json(), flush=True)
"""


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True)


def _can_make_namespaces() -> str | None:
    """None when namespaces work here, else the reason they do not."""
    if shutil.which("ip") is None:
        return "iproute2 (`ip`) is not installed"
    if os.geteuid() != 0:
        return "making network namespaces needs root"
    probe = f"dxprobe{uuid.uuid4().hex[:6]}"
    try:
        _ip("netns", "add", probe)
    except subprocess.CalledProcessError as exc:
        return f"`ip netns add` failed: {exc.stderr.decode().strip()}"
    _ip("netns", "del", probe)
    return None


_WHY_NOT = _can_make_namespaces()
pytestmark = pytest.mark.skipif(_WHY_NOT is not None, reason=f"no network namespaces: {_WHY_NOT}")


class Hosts:
    """A router host and worker hosts in namespaces, and the Dexlab processes on them."""

    def __init__(self, data_dir: Path, workers: int) -> None:
        self.tag = uuid.uuid4().hex[:4]
        self.data_dir = data_dir
        self.router_ns = f"dx{self.tag}r"
        self.worker_ns = [f"dx{self.tag}w{k}" for k in range(1, workers + 1)]
        self.procs: dict[str, subprocess.Popen] = {}
        (data_dir / "logs").mkdir(parents=True, exist_ok=True)

    def link(self, k: int) -> str:
        """The router-side interface of worker host k's link."""
        return f"dx{self.tag}a{k}"

    def make(self) -> None:
        _ip("netns", "add", self.router_ns)
        _ip("-n", self.router_ns, "link", "set", "lo", "up")
        for k, ns in enumerate(self.worker_ns, start=1):
            _ip("netns", "add", ns)
            _ip("-n", ns, "link", "set", "lo", "up")
            near, far = self.link(k), f"dx{self.tag}b{k}"
            _ip("link", "add", near, "netns", self.router_ns, "type", "veth", "peer", "name",
                far, "netns", ns)
            _ip("-n", self.router_ns, "addr", "add", f"10.77.{k}.1/24", "dev", near)
            _ip("-n", ns, "addr", "add", f"10.77.{k}.2/24", "dev", far)
            _ip("-n", self.router_ns, "link", "set", near, "up")
            _ip("-n", ns, "link", "set", far, "up")

    def spawn(self, name: str, ns: str, *args: str) -> subprocess.Popen:
        out = (self.data_dir / "logs" / f"{name}.log").open("ab")
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "MUJOCO_GL": "egl"}
        proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, "-m", "dexlab",
                                 *args], stdout=out, stderr=subprocess.STDOUT, env=env)
        out.close()
        self.procs[name] = proc
        return proc

    @property
    def patient(self) -> Path:
        """A zenoh config that makes a session wait for its router instead of failing."""
        path = self.data_dir / "patient.json5"
        path.write_text(json.dumps({"connect": {"timeout_ms": -1},
                                    "scouting": {"multicast": {"enabled": False}}}))
        return path

    def start(self) -> None:
        local = ["--connect", f"tcp/127.0.0.1:{PORT}", "--prefix", PREFIX,
                 "--config", str(self.patient)]
        self.spawn("router", self.router_ns, "router", "--listen", f"tcp/0.0.0.0:{PORT}")
        for service in ("store", "orchestrator", "recorder"):
            self.spawn(service, self.router_ns, service, *local, "--data", str(self.data_dir))
        for k, ns in enumerate(self.worker_ns, start=1):
            self.spawn(f"worker-{k}", ns, "worker", "--connect", f"tcp/10.77.{k}.1:{PORT}",
                       "--prefix", PREFIX, "--config", str(self.patient))

    def drive(self, spec, workers: int) -> subprocess.Popen:
        """Submit `spec` from inside the router host once `workers` workers are up."""
        path = self.data_dir / "spec.json"
        path.write_text(spec.model_dump_json())
        return subprocess.Popen(
            ["ip", "netns", "exec", self.router_ns, sys.executable, "-c",
             DRIVER.format(port=PORT, prefix=PREFIX), str(path), str(workers),
             str(self.patient)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            cwd=Path(__file__).resolve().parents[1])

    def worker_host(self, worker_id: str | None) -> str | None:
        """Which worker host a worker id (hostname-pid-suffix) belongs to."""
        for k in range(1, len(self.worker_ns) + 1):
            if worker_id and f"-{self.procs[f'worker-{k}'].pid}-" in worker_id:
                return f"w{k}"
        return None

    def stop(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        for ns in (*self.worker_ns, self.router_ns):
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


@pytest.fixture
def hosts_factory(tmp_path: Path) -> Iterator:
    made: list[Hosts] = []

    def make(workers: int) -> Hosts:
        h = Hosts(tmp_path / "data", workers)
        made.append(h)
        h.make()
        h.start()
        return h

    yield make
    for h in made:
        h.stop()


def finish(driver: subprocess.Popen, timeout: float = 300) -> JobStatus:
    """The final status the driver printed last."""
    out, err = driver.communicate(timeout=timeout)
    assert driver.returncode == 0, err[-2000:]
    return JobStatus.model_validate_json(out.strip().splitlines()[-1])


@pytest.mark.slow(10)
def test_a_table_job_spreads_its_trials_across_three_hosts(hosts_factory):
    hosts = hosts_factory(workers=3)
    status = finish(hosts.drive(long_table(8), workers=3))
    job_id = status.job_id
    assert status.state == "done", status.error
    rows = trial_rows(hosts.data_dir, job_id)
    by_host: dict[str | None, int] = {}
    for _, state, _, worker in rows:
        assert state in ("done", "failed")
        by_host[hosts.worker_host(worker)] = by_host.get(hosts.worker_host(worker), 0) + 1
    assert set(by_host) == {"w1", "w2", "w3"}, by_host  # every host ran trials, none else did
    assert status.trials_done + status.trials_failed == len(rows)
    assert status.result and len(status.result["entries"]) == 4


@pytest.mark.slow(20)
def test_link_to_a_worker_host_cut_and_restored(hosts_factory):
    hosts = hosts_factory(workers=2)
    # null trials that take 20 ms of wall time and no CPU: the lease protocol under test is
    # the same for every kind, and the job lasts about 12 s on the two worker hosts
    driver = hosts.drive(NullJob(trials=1200, width=8, sleep_s=0.02, lease_s=2.0), workers=2)

    def done_by_w1() -> set[str]:
        rows = trial_rows(hosts.data_dir, job_id)
        return {t for t, state, _, w in rows if state == "done" and hosts.worker_host(w) == "w1"}

    def leased_to_w1() -> set[str]:
        rows = trial_rows(hosts.data_dir, job_id)
        return {t for t, state, _, w in rows if state == "pending" and hosts.worker_host(w) == "w1"}

    job_id = driver.stdout.readline().strip()
    assert job_id.startswith("j-"), driver.stderr.read()
    until(lambda: len(done_by_w1()) >= 5, 60, "worker host w1 never ran trials")
    for _ in range(5):  # cut while w1 holds a lease (not while its lease query is on the wire)
        _ip("-n", hosts.router_ns, "link", "set", hosts.link(1), "down")
        time.sleep(0.3)  # a result already past the link lands; the 2 s leases still stand
        held = leased_to_w1()  # leases w1 holds and cannot return
        if held:
            break
        _ip("-n", hosts.router_ns, "link", "set", hosts.link(1), "up")
        seen = done_by_w1()
        until(lambda seen=seen: len(done_by_w1() - seen) >= 3, 30,
              "w1 did not come back after a short cut")
    assert held, "w1 never held a lease when the link went down"
    before_cut = done_by_w1()
    time.sleep(4.0)  # past the job's 2 s lease: w1's trial goes to w2
    during_cut = done_by_w1()
    _ip("-n", hosts.router_ns, "link", "set", hosts.link(1), "up")
    status = finish(driver)
    assert status.state == "done", status.error
    rows = trial_rows(hosts.data_dir, job_id)
    assert all(state in ("done", "failed") for _, state, _, _ in rows)
    assert status.trials_done + status.trials_failed == len(rows)  # each counted once
    assert len(during_cut - before_cut) <= 1  # at most a result already in the orchestrator
    assert done_by_w1() - during_cut, "w1 did not come back after the link did"
    attempts = {t: a for t, _, a, _ in rows}
    assert all(attempts[t] >= 2 for t in held)  # the cut-off lease was re-issued
