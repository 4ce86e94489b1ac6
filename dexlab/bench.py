"""`dexlab bench dispatch`: what one orchestrator (or N shards) can feed, measured on this machine.

In the spirit of Ray's microbenchmarks: a whole stack (router, orchestrator shards, store,
recorder as processes) and `null` workers, whose trials return at once, so every second of CPU
the services spend is dispatch cost. For 1, 2, 4 and 8 workers it prints counted trials/s, the
orchestrator's CPU per counted trial and the lease round trip seen by a probe worker; then one
trial's synchronous round trip, and one real `es_trial` executor's time per trial, measured in
the same run, so `feed_ratio` (how many real ES workers one orchestrator can feed) compares two
figures from one machine.
"""

from __future__ import annotations

import json
import socket
import statistics
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from bus import request_all
from client import Client
from dexlab.bench_es import ES_PRIMITIVE_JOBS, EsRunFigures, es_load_run
from dexlab.bench_sim import SimRunFigures, sim_run
from dexlab.proc_cpu import cpu_s
from dexlab.stack import Stack
from schemas.codec import encode
from schemas.null import NullJob, NullTrialRequest
from schemas.trials import LeaseReply, LeaseRequest, TrialOutcome, TrialOutcomes
from workers.executors.null import NullExecutor


@dataclass
class RunFigures:
    """One load run: `workers` null workers on null jobs of `trials` trials in all."""

    workers: int
    trials: int
    trials_per_s: float
    orchestrator_cpu_ms_per_trial: float
    router_cpu_ms_per_trial: float
    recorder_cpu_ms_per_trial: float
    lease_p50_ms: float
    lease_p99_ms: float
    sync_round_trip_ms: float | None = None
    """One trial at a time on the same stack afterwards (`sync_round_trip_ms`), if asked."""


def _probe(dx: Client, stop: threading.Event, rtts: list[float]) -> None:
    """A slow extra worker: leases one trial every 20 ms, times the round trip, answers it."""
    ex = NullExecutor()
    ask = LeaseRequest(worker_id="bench-probe", kinds=["null"], max_trials=1)
    token = dx.session.liveliness().declare_token(dx.keys.worker("bench-probe"))
    try:
        while not stop.wait(0.02):
            t0 = time.perf_counter()
            try:  # every shard's reply: one not read would strand its leases until they expire
                replies = request_all(dx.session, dx.keys.lease, ask, LeaseReply, timeout=5.0)
            except Exception:
                continue
            rtts.append(time.perf_counter() - t0)
            for lease in (le for r in replies for le in r.leases):
                assert isinstance(lease.request, NullTrialRequest)
                outcome = TrialOutcome(job_id=lease.job_id, trial_id=lease.trial_id,
                                       worker_id="bench-probe", attempt=lease.attempt,
                                       result=ex.run(lease.request))
                batch = encode(TrialOutcomes(job_id=lease.job_id, outcomes=[outcome]))
                dx.session.put(dx.keys.trial_results(lease.job_id), batch)
                dx.session.put(dx.keys.trial_recordings(lease.job_id), batch)  # as workers do
    finally:
        token.undeclare()


def _endpoint(port: int) -> str:
    """`tcp/127.0.0.1:PORT`, a free port when `port` is 0."""
    if port == 0:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
    return f"tcp/127.0.0.1:{port}"


def _pids(st: Stack, prefix: str) -> list[int]:
    return [p.pid for name, p in st.procs.items() if name.startswith(prefix)]


def load_run(workers: int, trials: int, shards: int, port: int, sync: bool = False
             ) -> RunFigures:
    """Counted trials/s and CPU per trial (all shards together) of the services with `workers`
    null workers, on two null jobs a shard submitted at once; with `sync`, then one trial's
    synchronous round trip on the same stack (one stack less to start)."""
    with tempfile.TemporaryDirectory() as d, Stack(
            Path(d), _endpoint(port), workers=0, orchestrators=shards,
            router_in_process=False) as st, Client(connect=st.endpoint, timeout=30) as dx:
        for _ in range(workers):
            st.start_worker(kinds=["null"])
        st.wait_ready(timeout=60, workers=workers)
        dx.submit(NullJob(trials=200, width=64)).wait(timeout=60)  # warm every process
        services = {name: _pids(st, name) for name in ("orchestrator", "router", "recorder")}
        before = {n: sum(cpu_s(p) for p in pids) for n, pids in services.items()}
        rtts: list[float] = []
        stop = threading.Event()
        probe = threading.Thread(target=_probe, args=(dx, stop, rtts), daemon=True)
        t0 = time.perf_counter()
        probe.start()
        jobs = [dx.submit(NullJob(trials=trials // (2 * shards), width=1024 // shards, lease_s=60))
                for _ in range(2 * shards)]  # two jobs a shard, on average, to spread them
        statuses = [job.wait(timeout=600) for job in jobs]
        wall = time.perf_counter() - t0
        stop.set()
        probe.join(timeout=10)
        used = {n: sum(cpu_s(p) for p in pids) - before[n] for n, pids in services.items()}
        sync_ms = _one_at_a_time_ms(dx) if sync else None
    counted = sum(s.trials_done + s.trials_failed for s in statuses)
    rtts.sort()
    return RunFigures(
        workers=workers, trials=counted, trials_per_s=counted / wall,
        orchestrator_cpu_ms_per_trial=used["orchestrator"] * 1e3 / counted,
        router_cpu_ms_per_trial=used["router"] * 1e3 / counted,
        recorder_cpu_ms_per_trial=used["recorder"] * 1e3 / counted,
        lease_p50_ms=rtts[len(rtts) // 2] * 1e3 if rtts else float("nan"),
        lease_p99_ms=rtts[int(len(rtts) * 0.99)] * 1e3 if rtts else float("nan"),
        sync_round_trip_ms=sync_ms)


def sync_round_trip_ms(port: int) -> float:
    """One trial at a time on a stack of its own with one worker (`_one_at_a_time_ms`)."""
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), _endpoint(port), workers=1) as st, \
            Client(connect=st.endpoint, timeout=30) as dx:
        return _one_at_a_time_ms(dx)


def _one_at_a_time_ms(dx: Client, trials: int = 200) -> float:
    """One trial at a time (width 1): lease, run, result, tell, ask, lease; ms a trial."""
    dx.submit(NullJob(trials=20, width=1)).wait(timeout=60)
    t0 = time.perf_counter()
    dx.submit(NullJob(trials=trials, width=1)).wait(timeout=300)
    return (time.perf_counter() - t0) * 1e3 / trials


def es_trial_ms(trials: int = 200) -> float:
    """Median wall time of one real `es_trial`: random commands of up to 0.1 rad from the
    cached grasp of the default box, as `bench/bench_es_worker.py` times them (warm)."""
    import numpy as np

    from schemas.es import EsTrialRequest
    from workers.executors.es import EsTrialExecutor

    ex = EsTrialExecutor()
    ex.run(EsTrialRequest())  # compile and grasp once, as a warm worker has
    rng = np.random.default_rng(0)
    times = []
    for seed in range(trials):
        req = EsTrialRequest(command=rng.uniform(-0.1, 0.1, 6).tolist(), seed=seed)
        t0 = time.perf_counter()
        ex.run(req)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3


KINDS = ("null", "es_table", "es_primitive")


def dispatch(workers: list[int], trials: int, shards: int, port: int, as_json: bool,
             kinds: tuple[str, ...] = ("null",), warm: str = "default",
             seconds: float = 8.0) -> list[dict[str, Any]]:
    """Run every measurement for each of `kinds`, print a table per kind, and return (and with
    `as_json` print, a line per kind) the summaries; one real `es_trial` and one synchronous
    round trip are measured once, in the same run, for every kind's `feed_ratio`."""
    per_kind: dict[str, list[Any]] = {}
    for kind in kinds:
        if kind == "null":
            per_kind[kind] = _null_runs(workers, trials, shards, port)
        else:
            per_kind[kind] = _es_runs(kind, warm, workers, seconds, port)
    null = per_kind.get("null")
    sync_ms = (null[0].sync_round_trip_ms if null and null[0].sync_round_trip_ms is not None
               else sync_round_trip_ms(port + len(workers) if port else 0))
    es_ms = es_trial_ms()
    print(f"one trial's synchronous round trip: {sync_ms:.2f} ms")
    print(f"one real es_trial: {es_ms:.2f} ms")
    summaries = []
    for kind, runs in per_kind.items():
        best = max(runs, key=lambda r: r.trials_per_s)
        cpu = best.orchestrator_cpu_ms_per_trial
        summaries.append({
            "kind": kind, "warm": warm if kind == "es_table" else None,
            "workers": "null" if kind == "null" else "stand-in (no simulation)",
            "shards": shards if kind == "null" else 1, "trials_per_s": best.trials_per_s,
            "orchestrator_cpu_ms_per_trial": cpu, "es_trial_ms": es_ms,
            "feed_ratio": es_ms / cpu if cpu > 0 else None, "sync_round_trip_ms": sync_ms,
            "runs": [r.__dict__ for r in runs]})
        print(f"{kind}: feed ratio (one real es_trial / the orchestrator's CPU per {kind} "
              "trial): " + (f"{es_ms / cpu:.1f}" if cpu > 0 else
                            "not measured (the run used less CPU than /proc can count: "
                            "give it more --trials)"))
    if as_json:
        for summary in summaries:
            print(json.dumps(summary))
    return summaries


def _null_runs(workers: list[int], trials: int, shards: int, port: int) -> list[RunFigures]:
    """The null kind's load runs, a table row each."""
    runs = []
    print(f"dispatch with {shards} orchestrator shard(s), null workers, {trials} trials a run",
          flush=True)
    print(f"{'workers':>7} {'trials/s':>9} {'orch ms/trial':>13} {'router':>7} {'recorder':>8} "
          f"{'lease p50':>9} {'p99 ms':>7}", flush=True)
    for i, n in enumerate(workers):
        r = load_run(n, trials, shards, port + i if port else 0, sync=i == 0 and shards == 1)
        runs.append(r)
        print(f"{r.workers:>7} {r.trials_per_s:>9.0f} {r.orchestrator_cpu_ms_per_trial:>13.3f} "
              f"{r.router_cpu_ms_per_trial:>7.3f} {r.recorder_cpu_ms_per_trial:>8.3f} "
              f"{r.lease_p50_ms:>9.2f} {r.lease_p99_ms:>7.2f}", flush=True)
    return runs


def _es_runs(kind: str, warm: str, workers: list[int], seconds: float, port: int
             ) -> list[EsRunFigures]:
    """An ES kind's timed windows on stand-in workers, a table row each."""
    what = (f"an 8 x 8 es_table, warm start {warm}" if kind == "es_table"
            else f"{ES_PRIMITIVE_JOBS} es_primitive jobs")
    print(f"dispatch of {what}: the real learner, stand-in workers (no simulation), "
          f"{seconds:g} s windows", flush=True)
    print(f"{'workers':>7} {'trials/s':>9} {'orch ms/trial':>13}", flush=True)
    runs = []
    for i, n in enumerate(workers):
        r = es_load_run(kind, warm if kind == "es_table" else "-", n, seconds,
                        _endpoint(port + 100 + i if port else 0))
        runs.append(r)
        print(f"{r.workers:>7} {r.trials_per_s:>9.0f} {r.orchestrator_cpu_ms_per_trial:>13.3f}",
              flush=True)
    return runs


def simulate(workers: list[int], trial_ms: float, shards: int, seconds: float,
             as_json: bool) -> list[SimRunFigures]:
    """Simulated workers (no simulation: sleeps) against 1 shard and `shards`: a row per run,
    with the ideal rate and the busiest process; with `as_json` a JSON line per run."""
    print(f"simulated workers (null trials of {trial_ms:g} ms, no simulation), "
          f"{seconds:g} s windows", flush=True)
    print(f"{'workers':>7} {'shards':>6} {'trials/s':>9} {'ideal':>7} {'of ideal':>8} "
          f"{'cores busy':>10}  saturates first (orchestrator's CPU share)", flush=True)
    runs = []
    for n_shards in sorted({1, shards}):
        for n in workers:
            r = sim_run(n, trial_ms, n_shards, seconds, _endpoint(0))
            runs.append(r)
            print(f"{r.workers:>7} {r.shards:>6} {r.trials_per_s:>9.0f} {r.ideal_per_s:>7.0f} "
                  f"{r.efficiency:>8.1%} {r.cores_busy:>5.2f} of {r.cores:<2}  {r.saturating} "
                  f"({r.cpu_share['orchestrator']:.2f})", flush=True)
            if as_json:
                print(json.dumps(r.__dict__), flush=True)
    return runs
