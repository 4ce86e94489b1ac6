"""Start and stop a whole Dexlab stack: router, orchestrator, store, recorder, N workers and,
when asked, the dashboard.

`dexlab up`, `dexlab demo` and the tests all use it. Each service is its own process
(`python -m dexlab <service> ...`); the router may instead live in this process (the embedded
default), and so may the store, the orchestrator shards and the recorder shards
(`services_in_process`: the same services, each on its own session, as threads of this
process; the tests run so, which saves three process start-ups a stack, and name in `processes`
the ones they kill, freeze or read the log of). Workers are always processes. Stopping sends
SIGTERM, waits, then SIGKILLs whatever is left.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from bus import BusTimeout, DexlabError, open_session, request
from bus.shards import Shard
from dexlab.serve import Running, ServiceArgs, start_service
from schemas.jobs import JobsList, JobsQuery
from schemas.keys import DEFAULT_ENDPOINT, Keys
from schemas.store import ListQuery, PrimitiveList
from services.router import open_router

log = logging.getLogger(__name__)


@dataclass
class Stack:
    """A running set of Dexlab processes on one data directory."""

    data_dir: Path
    endpoint: str = DEFAULT_ENDPOINT
    workers: int = 1
    prefix: str = "dexlab/v1"
    orchestrators: int = 1
    recorders: int = 1
    """Recorder shards, each writing the jobs whose ids hash to it (0: no recorder)."""
    router_in_process: bool = True
    config_file: Path | None = None
    configs: dict[str, Path] = field(default_factory=dict)
    log_dir: Path | None = None
    dashboard: str | None = None
    """Where the dashboard serves its page (`HOST:PORT`); None runs no dashboard."""
    recorder_linger_ms: float | None = None
    """The recorders' `--linger-ms` (None: their default)."""
    services_in_process: bool = False
    """Run the store, orchestrator and recorder shards as threads of this process."""
    processes: tuple[str, ...] = ()
    """Roles ("store", "orchestrator", "recorder") that run as processes all the same."""
    procs: dict[str, subprocess.Popen] = field(default_factory=dict)
    services: dict[str, tuple[Running, zenoh.Session]] = field(default_factory=dict)
    """The services running in this process, by name, with their sessions."""
    router: zenoh.Session | None = None

    @property
    def keys(self) -> Keys:
        return Keys(self.prefix)

    def config_for(self, role: str) -> Path | None:
        """The zenoh config of a role (router, worker, client...): its own, else the shared one."""
        return self.configs.get(role, self.config_file)

    def _spawn(self, name: str, *args: str) -> subprocess.Popen:
        cmd = [sys.executable, "-m", "dexlab", *args]
        config = self.config_for(args[0])
        if config:
            cmd += ["--config", str(config)]
        log_dir = self.log_dir or self.data_dir / "logs"
        log_dir.mkdir(parents=True, exist_ok=True)
        out = (log_dir / f"{name}.log").open("ab")
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        proc = subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT, env=env,
                                start_new_session=True)
        out.close()
        self.procs[name] = proc
        return proc

    def _common(self) -> list[str]:
        return ["--connect", self.endpoint, "--prefix", self.prefix]

    def start_router(self) -> None:
        if self.router_in_process:
            self.router = open_router([self.endpoint], self.config_for("router"))
        else:
            self._spawn("router", "router", "--listen", self.endpoint)
            self._client_session(time.monotonic() + 30).close()  # listening before services start

    def _in_process(self, role: str) -> bool:
        """Whether `role` runs as threads of this process (else as its own process)."""
        return self.services_in_process and role not in self.processes

    def _serve(self, name: str, role: str, shard: Shard | None = None) -> None:
        """Start one service in this process, on its own session, as its process would run."""
        linger = None if self.recorder_linger_ms is None else self.recorder_linger_ms / 1000.0
        self.services[name] = start_service(role, ServiceArgs(
            connect=[self.endpoint], data_dir=self.data_dir, prefix=self.prefix,
            config_file=self.config_for(role), shard=shard or Shard(), linger_s=linger))

    def start_orchestrator(self, shard: int = 0) -> None:
        """Start one orchestrator shard ("orchestrator", or "orchestrator-I" of several)."""
        name = "orchestrator" if self.orchestrators == 1 else f"orchestrator-{shard}"
        if self._in_process("orchestrator"):
            return self._serve(name, "orchestrator", Shard(shard, self.orchestrators))
        self._spawn(name, "orchestrator", *self._common(), "--data", str(self.data_dir),
                    "--shard", f"{shard}/{self.orchestrators}")

    def start_store(self) -> None:
        if self._in_process("store"):
            return self._serve("store", "store")
        self._spawn("store", "store", *self._common(), "--data", str(self.data_dir))

    def start_recorder(self, shard: int = 0) -> None:
        """Start one recorder shard ("recorder", or "recorder-I" of several)."""
        name = "recorder" if self.recorders == 1 else f"recorder-{shard}"
        if self._in_process("recorder"):
            return self._serve(name, "recorder", Shard(shard, self.recorders))
        linger = ([] if self.recorder_linger_ms is None
                  else ["--linger-ms", str(self.recorder_linger_ms)])
        self._spawn(name, "recorder", *self._common(), "--data", str(self.data_dir),
                    "--shard", f"{shard}/{self.recorders}", *linger)

    def start_dashboard(self) -> subprocess.Popen:
        assert self.dashboard is not None
        return self._spawn("dashboard", "dashboard", *self._common(), "--data",
                           str(self.data_dir), "--listen", self.dashboard)

    @property
    def dashboard_url(self) -> str | None:
        """The dashboard page's URL, if this stack runs one."""
        if self.dashboard is None:
            return None
        from services.dashboard.service import parse_listen, url

        return url(*parse_listen(self.dashboard))

    def _dashboard_answers(self) -> bool:
        """Whether the dashboard's web server answers (any HTTP status will do)."""
        if self.dashboard_url is None:
            return True
        direct = urllib.request.build_opener(urllib.request.ProxyHandler({}))  # not via a proxy
        try:
            with direct.open(f"{self.dashboard_url}healthz", timeout=1.0):
                return True
        except urllib.error.HTTPError:
            return True
        except (urllib.error.URLError, OSError):
            return False

    def start_worker(self, name: str | None = None, kinds: list[str] | None = None
                     ) -> subprocess.Popen:
        name = name or f"worker-{sum(n.startswith('worker') for n in self.procs) + 1}"
        extra = ["--kinds", ",".join(kinds)] if kinds else []
        return self._spawn(name, "worker", *self._common(), *extra)

    def start(self, timeout: float = 60.0) -> Stack:
        """Start everything and wait until the services answer and the workers are alive."""
        self.data_dir.mkdir(parents=True, exist_ok=True)
        try:
            self.start_router()
            self.start_store()
            for shard in range(self.orchestrators):
                self.start_orchestrator(shard)
            for shard in range(self.recorders):
                self.start_recorder(shard)
            if self.dashboard is not None:
                self.start_dashboard()
            for _ in range(self.workers):
                self.start_worker()
            self.wait_ready(timeout)
        except BaseException:
            self.stop()  # `with Stack(...)` never reaches __exit__ when start fails
            raise
        return self

    def wait_ready(self, timeout: float = 60.0, workers: int | None = None) -> None:
        """Block until orchestrator and store answer and `workers` workers hold tokens."""
        want = self.workers if workers is None else workers
        recorders = sum(n.startswith("recorder") for n in [*self.procs, *self.services])
        deadline = time.monotonic() + timeout
        with self._client_session(deadline) as s:
            while True:
                dead = [n for n, p in self.procs.items() if p.poll() is not None]
                if dead:
                    raise RuntimeError(f"{dead} exited during start-up; see {self.data_dir}/logs")
                try:
                    request(s, self.keys.jobs_list, JobsQuery(limit=1), JobsList, timeout=1.0)
                    request(s, self.keys.store("list"), ListQuery(limit=1), PrimitiveList,
                            timeout=1.0)
                    alive = list(s.liveliness().get(self.keys.all_workers, timeout=1.0))
                    recorder = list(s.liveliness().get(self.keys.service("recorder", "*"),
                                                       timeout=1.0))
                    shards = list(s.liveliness().get(self.keys.service("orchestrator", "*"),
                                                     timeout=1.0))
                    if sum(r.ok is not None for r in alive) >= want and sum(
                            r.ok is not None for r in shards) >= self.orchestrators and (
                            sum(r.ok is not None for r in recorder) >= recorders) and (
                            "dashboard" not in self.procs or self._dashboard_answers()):
                        return
                except (BusTimeout, DexlabError):
                    pass
                if time.monotonic() > deadline:
                    raise TimeoutError(f"stack not ready after {timeout} s; logs in "
                                       f"{self.data_dir}/logs")
                time.sleep(0.2)

    def _client_session(self, deadline: float) -> zenoh.Session:
        """A client session, retried until `deadline` while a router process starts listening."""
        while True:
            try:
                return open_session(self.endpoint, config_file=self.config_for("client"))
            except zenoh.ZError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        """Send `sig` to one service's process (tests use SIGKILL and SIGSTOP)."""
        if name in self.services:
            raise ValueError(f"{name} runs in this process: no signal reaches it alone "
                             "(name it in the stack's `processes`)")
        self.procs[name].send_signal(sig)
        if sig in (signal.SIGKILL, signal.SIGTERM):
            self.procs[name].wait(timeout=10)

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM every process, wait for them, SIGKILL stragglers, stop the services of this
        process, close the router."""
        for p in self.procs.values():
            if p.poll() is None:
                try:
                    p.send_signal(signal.SIGCONT)
                    p.terminate()
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + timeout
        for p in self.procs.values():
            try:
                p.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
        self.procs.clear()
        for service, session in reversed(self.services.values()):
            service.stop()
            session.close()
        self.services.clear()
        if self.router is not None:
            self.router.close()
            self.router = None

    def __enter__(self) -> Stack:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()
