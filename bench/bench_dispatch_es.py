"""Dispatch cost with the ES learner in the loop, before and after batching (issue 9).

    .venv/bin/python bench/bench_dispatch_es.py [--workers 1,2,4,8] [--seconds 8]
    # the same against the code before batching (commit bcf9a82), from a worktree of it:
    git worktree add /tmp/before bcf9a82
    PYTHONPATH=/tmp/before .venv/bin/python bench/bench_dispatch_es.py

`dexlab bench dispatch` measures the platform with `null` jobs; this measures what an
`es_table` job costs the orchestrator when workers answer at once: stand-in worker processes
(no MuJoCo: each answers an `es_trial` lease with a made-up perception, so the learner never
reaches its threshold) speak whichever lease protocol the code on the path has: one trial
per lease and per result put before, batches after. Prints counted trials/s and orchestrator
CPU ms per counted trial for each worker count; `--json` ends with one JSON line.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path


def _result(seed: int):
    from schemas.es import EsTrialResult

    wobble = (seed % 97) / 97.0
    return EsTrialResult(perception=[wobble] * 6 + [1.0] * 4, true_perception=[wobble] * 10,
                         hand_config=[0.1] * 16, grasp_forces=[1.0] * 4, sim_steps=190,
                         wall_s=0.0)


def stand_in_worker(endpoint: str, prefix: str, name: str, stop_at: float) -> None:
    """A worker that answers every `es_trial` lease at once with a made-up result."""
    from bus import open_session, request
    from schemas.codec import encode
    from schemas.keys import Keys
    from schemas.trials import LeaseReply, LeaseRequest, TrialOutcome

    keys = Keys(prefix)
    session = open_session(endpoint)
    token = session.liveliness().declare_token(keys.worker(name))
    batched = "max_trials" in LeaseRequest.model_fields
    ask = (LeaseRequest(worker_id=name, kinds=["es_trial"], wait_s=2.0, max_trials=64)
           if batched else LeaseRequest(worker_id=name, kinds=["es_trial"], wait_s=2.0))
    while time.time() < stop_at:
        try:
            reply = request(session, keys.lease, ask, LeaseReply, timeout=7.0)
        except Exception:
            time.sleep(0.05)
            continue
        leases = reply.leases if batched else [reply.lease] if reply.lease else []
        outcomes = [TrialOutcome(job_id=le.job_id, trial_id=le.trial_id, worker_id=name,
                                 attempt=le.attempt, result=_result(le.request.seed))
                    for le in leases]
        if batched and outcomes:
            from schemas.trials import TrialOutcomes

            session.put(keys.trial_results(outcomes[0].job_id),
                        encode(TrialOutcomes(job_id=outcomes[0].job_id, outcomes=outcomes)))
        for o in [] if batched else outcomes:
            session.put(keys.trial_result(o.job_id, o.trial_id), encode(o))
    token.undeclare()
    session.close()


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run(workers: int, seconds: float, port: int) -> dict[str, float]:
    """Counted trials/s and orchestrator CPU per trial of a 8 x 8 es_table, `workers`
    stand-ins."""
    from client import Client
    from dexlab.stack import Stack
    from schemas.es import EsGoal, EsTableJob, ObjectSpec, OptimizerSpec

    endpoint = f"tcp/127.0.0.1:{port}"
    with tempfile.TemporaryDirectory() as d, Stack(Path(d), endpoint, workers=0,
                                                   router_in_process=False) as st, \
            Client(connect=endpoint, timeout=30) as dx:
        stop_at = time.time() + seconds + 3
        ctx = mp.get_context("spawn")  # a forked zenoh session does not work
        procs = [ctx.Process(target=stand_in_worker, args=(endpoint, st.prefix, f"w{i}", stop_at))
                 for i in range(workers)]
        for p in procs:
            p.start()
        st.wait_ready(timeout=60, workers=workers)
        spec = EsTableJob(objects=[ObjectSpec(size_mm=(60 + i, 40, 40)) for i in range(8)],
                          goals=[EsGoal(pose=(g, 0, 0, 0, 0, 0)) for g in range(8)],
                          optimizer=OptimizerSpec(max_generations=10_000, threshold=0.0))
        job = dx.submit(spec)
        time.sleep(1.0)  # warm up
        orch = st.procs["orchestrator"].pid
        c0, n0, t0 = cpu_s(orch), job.status().trials_done, time.perf_counter()
        time.sleep(seconds)
        c1, n1, t1 = cpu_s(orch), job.status().trials_done, time.perf_counter()
        job.cancel()
        for p in procs:
            p.join(timeout=20)
    counted = n1 - n0
    return {"workers": workers, "trials_per_s": counted / (t1 - t0),
            "orchestrator_cpu_ms_per_trial": (c1 - c0) * 1e3 / max(1, counted)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", default="1,2,4,8")
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--port", type=int, default=7680)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    from schemas.trials import LeaseRequest

    batched = "max_trials" in LeaseRequest.model_fields
    print(f"protocol: {'batched leases and results' if batched else 'one trial per lease'}")
    runs = []
    for i, n in enumerate(int(v) for v in args.workers.split(",")):
        r = run(n, args.seconds, args.port + i)
        runs.append(r)
        print(f"{n} stand-in workers: {r['trials_per_s']:7.0f} counted trials/s, "
              f"orchestrator {r['orchestrator_cpu_ms_per_trial']:.3f} ms CPU per trial",
              flush=True)
    if args.json:
        print(json.dumps({"batched": batched, "runs": runs}))


if __name__ == "__main__":
    main()
