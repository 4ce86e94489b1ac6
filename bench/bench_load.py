"""Load (issue 6, item 4): store lookups at the highest rate clients can drive, while a job runs.

    .venv/bin/python bench/bench_load.py [--seconds 60] [--clients 2] [--workers 1]
    .venv/bin/python bench/bench_load.py --jobs 1000      # 1,000 jobs submitted at once

Prints the lookup count, errors, rate, latency p50/p99 and the resident memory of the router,
store and orchestrator processes before and after. tests/test_load.py runs a short version.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
from tqdm import tqdm

from bus import request
from client import Client, DexlabError
from dexlab.stack import Stack
from schemas.es import (
    EsGoal,
    EsPrimitiveData,
    EsPrimitiveJob,
    EsTableJob,
    ObjectSpec,
    OptimizerSpec,
)
from schemas.es_lookup import EsLookupQuery
from schemas.jobs import JobState
from schemas.store import Primitive, Provenance, PutReply

MEASURED = ("router", "store", "orchestrator")
LOOKUP = EsLookupQuery(table="load", hand_config=[0.15] * 16, goal=[7.0, 0, 0, 0, 0, 0])


def rss_mib(pid: int) -> float:
    """Resident memory of a process (MiB), from /proc."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


def seed_table(dx: Client, rows: int = 4, goals: int = 6) -> None:
    """An ES table of `rows` x `goals` entries for the lookups to interpolate."""
    for c in range(rows):
        for g in range(goals):
            request(dx.session, dx.keys.store("put"), Primitive(
                id=f"load.{c}.{g}", table="load", quality=-1.0,
                provenance=Provenance(job_id="load", job_kind="es_table", created_at=time.time()),
                data=EsPrimitiveData(table="load", object=ObjectSpec(size_mm=(60 + c, 40, 40)),
                                     hand_config=[0.1 * c] * 16, goal=[5.0 * g, 0, 0, 0, 0, 0],
                                     command=[0.01 * g] * 6, final_perception=[0.0] * 10,
                                     f=-1.0, generations=1, trials=3, reached=True)), PutReply)


@dataclass
class LoadResult:
    """What one load run saw."""

    seconds: float
    latencies_s: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    rss_before: dict[str, float] = field(default_factory=dict)
    rss_after: dict[str, float] = field(default_factory=dict)
    job_trials: int = 0
    """Trials the job counted while the lookups ran (it had started before they began)."""
    job_state: str = ""

    @property
    def lookups(self) -> int:
        return len(self.latencies_s)

    def percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.latencies_s, q) * 1e3) if self.latencies_s else 0.0

    def report(self) -> str:
        mem = ", ".join(f"{n} {self.rss_before[n]:.0f} -> {self.rss_after[n]:.0f} MiB"
                        for n in self.rss_before)
        return (f"{self.lookups} lookups in {self.seconds:.0f} s ({self.lookups / self.seconds:.0f}"
                f"/s), {len(self.errors)} errors, p50 {self.percentile_ms(50):.2f} ms, p99 "
                f"{self.percentile_ms(99):.2f} ms; RSS {mem}; the job ran {self.job_trials} "
                f"trials meanwhile ({self.job_state})")


def drive_lookups(st: Stack, seconds: float, clients: int, result: LoadResult) -> None:
    """`clients` threads, each with its own session, looking up back to back for `seconds`."""
    stop = time.monotonic() + seconds
    lock = threading.Lock()

    def one_client() -> None:
        with Client(connect=st.endpoint, prefix=st.prefix, timeout=5.0) as c:
            mine, errs = [], []
            while time.monotonic() < stop:
                t0 = time.perf_counter()
                try:
                    c.store.lookup(LOOKUP)
                    mine.append(time.perf_counter() - t0)
                except DexlabError as exc:
                    errs.append(str(exc))
            with lock:
                result.latencies_s += mine
                result.errors += errs

    threads = [threading.Thread(target=one_client) for _ in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()


def run_load(data_dir: Path, endpoint: str, seconds: float, clients: int = 1,
             workers: int = 1) -> LoadResult:
    """Start a stack, run a long ES table job, drive lookups for `seconds`, measure memory."""
    result = LoadResult(seconds=seconds)
    with Stack(data_dir, endpoint, workers=workers, router_in_process=False) as st, \
            Client(connect=st.endpoint, prefix=st.prefix) as dx:
        seed_table(dx)
        job = dx.submit(EsTableJob(
            name="background", objects=[ObjectSpec(), ObjectSpec(size_mm=(56, 40, 40))],
            goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)), EsGoal(pose=(0, 10, 0, 0, 0, 0))],
            optimizer=OptimizerSpec(max_generations=10_000, threshold=-1e-9), table="bg"))
        for _ in range(20):
            dx.store.lookup(LOOKUP)  # warm the store's reader connection
        deadline = time.monotonic() + 120  # the worker has compiled the scenes and runs trials
        while (started := job.status().trials_done) == 0 and time.monotonic() < deadline:
            time.sleep(0.2)
        result.rss_before = {n: rss_mib(st.procs[n].pid) for n in MEASURED}
        drive_lookups(st, seconds, clients, result)
        result.rss_after = {n: rss_mib(st.procs[n].pid) for n in MEASURED}
        status = job.status()
        result.job_trials, result.job_state = status.trials_done - started, str(status.state)
        job.cancel()
    return result


@dataclass
class QueueResult:
    """What happened to N jobs submitted at once."""

    accepted: list[str] = field(default_factory=list)
    refused: list[DexlabError] = field(default_factory=list)
    submit_s: float = 0.0
    drain_s: float = 0.0
    final: dict[str, int] = field(default_factory=dict)


def submit_many(dx: Client, specs: list, threads: int = 8) -> QueueResult:
    """Submit every spec at once from `threads` threads; each is accepted or refused."""
    out = QueueResult()
    lock = threading.Lock()

    def submit(spec) -> None:
        try:
            job_id = dx.submit(spec).id
            with lock:
                out.accepted.append(job_id)
        except DexlabError as exc:
            with lock:
                out.refused.append(exc)

    t0 = time.perf_counter()
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(submit, specs))
    out.submit_s = time.perf_counter() - t0
    return out


def drain(dx: Client, job_ids: list[str], timeout: float, progress: bool = False
          ) -> dict[str, int]:
    """Wait until every job is final (one `jobs/list` a poll); returns the count per state."""
    deadline = time.monotonic() + timeout
    wanted = set(job_ids)
    bar = tqdm(total=len(job_ids), desc="draining", unit="job") if progress else None
    while True:
        listed = [s for s in dx.jobs(limit=10_000) if s.job_id in wanted]
        final = [s for s in listed if s.state.final]
        if bar is not None:
            bar.update(len(final) - bar.n)
        if len(final) == len(wanted) or time.monotonic() > deadline:
            break
        time.sleep(0.5)
    if bar is not None:
        bar.close()
    states: dict[str, int] = {}
    for s in final:
        states[str(s.state)] = states.get(str(s.state), 0) + 1
    if len(final) < len(wanted):
        states["unfinished"] = len(wanted) - len(final)
    return states


def run_queue(data_dir: Path, endpoint: str, n: int, workers: int) -> QueueResult:
    """`n` one-generation primitive jobs submitted at once, then drained by `workers` workers."""
    spec = EsPrimitiveJob(goal=EsGoal(pose=(10, 0, 0, 0, 0, 0)),
                          optimizer=OptimizerSpec(max_generations=1))
    with Stack(data_dir, endpoint, workers=workers) as st, \
            Client(connect=st.endpoint, prefix=st.prefix, timeout=30.0) as dx:
        out = submit_many(dx, [spec.model_copy(update={"name": f"q{i}"}) for i in range(n)])
        t0 = time.perf_counter()
        out.final = drain(dx, out.accepted, timeout=3600, progress=True)
        out.drain_s = time.perf_counter() - t0
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--clients", type=int, default=1)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--jobs", type=int, default=0, help="instead: submit this many jobs at once")
    ap.add_argument("--port", type=int, default=7493)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        endpoint = f"tcp/127.0.0.1:{args.port}"
        if args.jobs:
            q = run_queue(Path(d), endpoint, args.jobs, args.workers)
            reasons = {str(e) for e in q.refused}
            print(f"{args.jobs} jobs submitted at once in {q.submit_s:.1f} s: "
                  f"{len(q.accepted)} accepted, {len(q.refused)} refused {sorted(reasons)[:3]}; "
                  f"drained in {q.drain_s:.1f} s with {args.workers} workers: {q.final}")
            return
        result = run_load(Path(d), endpoint, args.seconds, args.clients, args.workers)
        print(result.report())
        if result.errors:
            print("errors:", sorted(set(result.errors))[:5])
        if result.job_state == str(JobState.FAILED):
            raise SystemExit("the background job failed")


if __name__ == "__main__":
    main()
