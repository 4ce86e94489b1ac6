"""Chaos soak: jobs of every kind on the embedded stack while processes are killed, frozen and
restarted at random; then check that nothing was lost.

    .venv/bin/python bench/chaos.py --minutes 30 [--workers 3] [--seed 0] [--json]

The router runs as a process too, so it can be killed. While the faults run, a client keeps
about `--in-flight` jobs going (null, es_primitive, es_table, es_apply, som_calibrate,
novelty_explore, dmp_demonstrate, dmp_reproduce; the ones that need a stored primitive start
once one exists) and rides out the outages. Every 1-4 s one process (a worker, the
orchestrator, the store, the recorder or the router) is SIGKILLed and restarted after 0.2-2 s,
or SIGSTOPped and resumed after 0.5-3 s. Then the faults stop and every job must finish. The
checks: every job reached a final state (and which); each trial was counted exactly once (the
job's counters equal its concluded trial rows, no trial left pending, a null job's learner
counted exactly its trials); every primitive the orchestrator announced is in the store and
every finished job's outbox is empty; every MCAP segment reads. Prints one line per minute and
a summary (the last line with `--json` is one JSON object); exits 1 when a check fails.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import random
import signal
import sqlite3
import sys
import tempfile
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

import zenoh

from client import Client, DexlabError
from dexlab.stack import Stack
from orchestrator.learners import LEARNERS
from schemas.codec import decode
from schemas.dmp import DmpDemonstrateJob, DmpRefineJob, DmpReproduceJob, OperatorMotion
from schemas.es import EsApplyJob, EsGoal, EsPrimitiveJob, EsTableJob, ObjectSpec, OptimizerSpec
from schemas.jobs import JobEvent, JobSpec, JobStatus
from schemas.novelty import NoveltyExploreJob, PushWorld, SomCalibrateJob
from schemas.null import NullJob
from services.recorder_files import summarize
from services.segments import segments

WORLD = PushWorld(image_width=320, image_height=240, vision_period_s=0.05)
SHORT = OperatorMotion(translation_mm=(-5.0, 0.0, 0.0), move_s=0.5, duration_s=0.8)
FINAL = ("done", "failed", "cancelled")


class Faults:
    """Kills, freezes and restarts the stack's processes at random until stopped; `pace`
    scales every wait (between faults, a process down, a process frozen)."""

    def __init__(self, st: Stack, rng: random.Random, pace: float = 1.0) -> None:
        self.st = st
        self.rng = rng
        self.pace = pace
        self.injected: Counter[str] = Counter()
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="faults", daemon=True)

    def _restart(self, name: str) -> None:
        if name == "router":
            self.st._spawn("router", "router", "--listen", self.st.endpoint)
        elif name == "orchestrator":
            self.st.start_orchestrator()
        elif name == "store":
            self.st.start_store()
        elif name == "recorder":
            self.st.start_recorder()
        else:
            self.st.start_worker(name)

    def _run(self) -> None:
        while not self._stop.wait(self.pace * self.rng.uniform(1.0, 4.0)):
            name = self.rng.choice(sorted(self.st.procs))
            proc = self.st.procs[name]
            try:
                if self.rng.random() < 0.6:
                    proc.kill()
                    proc.wait(timeout=10)
                    self._stop.wait(self.pace * self.rng.uniform(0.2, 2.0))
                    self._restart(name)
                    self.injected[f"kill {name.split('-')[0]}"] += 1
                else:
                    proc.send_signal(signal.SIGSTOP)
                    self._stop.wait(self.pace * self.rng.uniform(0.5, 3.0))
                    proc.send_signal(signal.SIGCONT)
                    self.injected[f"stop {name.split('-')[0]}"] += 1
            except Exception as exc:  # the soak reports it; it must not end the run
                self.errors.append(f"{name}: {type(exc).__name__}: {exc}")

    def start(self) -> Faults:
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop injecting; resume every frozen process, restart every dead one."""
        self._stop.set()
        self._thread.join()
        for name, proc in list(self.st.procs.items()):
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
            else:
                self._restart(name)


class Mix:
    """Submits jobs of every kind, riding out outages, and remembers what it submitted."""

    def __init__(self, dx: Client, rng: random.Random) -> None:
        self.dx = dx
        self.rng = rng
        self.jobs: dict[str, str] = {}  # job id -> kind
        self.submit_errors = 0
        self.needs: dict[str, str] = {}  # what later kinds need: som id, dmp id, es table

    def _specs(self) -> list[Callable[[], JobSpec]]:
        seed = self.rng.randrange(2**31)
        specs: list[Callable[[], JobSpec]] = [
            lambda: NullJob(trials=150, width=16, sleep_s=0.01, seed=seed),
            lambda: EsPrimitiveJob(optimizer=OptimizerSpec(max_generations=6), seed=seed,
                                   table="chaos-p"),
            lambda: EsTableJob(objects=[ObjectSpec()], table="chaos", seed=seed,
                               goals=[EsGoal(pose=(10, 0, 0, 0, 0, 0)),
                                      EsGoal(pose=(0, 10, 0, 0, 0, 0))],
                               optimizer=OptimizerSpec(max_generations=5)),
            lambda: SomCalibrateJob(world=WORLD, samples=200, batch=100, rows=8, cols=8,
                                    epochs=10, test_points=20, seed=seed),
            lambda: DmpDemonstrateJob(motion=SHORT, table="chaos", seed=seed),
        ]
        if "som" in self.needs:
            specs.append(lambda: NoveltyExploreJob(som_id=self.needs["som"], world=WORLD,
                                                   max_trials=5, seed=seed, table="chaos"))
        if "dmp" in self.needs:
            specs.append(lambda: DmpReproduceJob(dmp_id=self.needs["dmp"], repetitions=1,
                                                 seed=seed))
            specs.append(lambda: DmpRefineJob(dmp_id=self.needs["dmp"], repetitions=1,
                                              popsize=3, budget=3, seed=seed, table="chaos"))
        if "es" in self.needs:
            specs.append(lambda: EsApplyJob(table="chaos", goal=EsGoal(pose=(8, 0, 0, 0, 0, 0)),
                                            seed=seed))
        return specs

    def submit_one(self) -> None:
        """Submit a job of a kind not submitted yet if there is one, else of a random kind."""
        made = [make() for make in self._specs()]
        fresh = [spec for spec in made if spec.kind not in self.jobs.values()]
        spec = self.rng.choice(fresh or made)
        try:
            self.jobs[self.dx.submit(spec).id] = spec.kind
        except DexlabError:
            self.submit_errors += 1  # nothing answered (an outage): nothing was started

    def learn_needs(self) -> None:
        """Note the first stored SOM, DMP and ES table entry, for the kinds that need one."""
        for kind in ("som", "dmp", "es"):
            if kind in self.needs:
                continue
            try:
                found = self.dx.store.list(kind=kind, table=None if kind == "som" else "chaos")
            except DexlabError:
                return
            if found:
                self.needs[kind] = found[0].id

    def running(self) -> int | None:
        """How many of the submitted jobs are not final (None while nothing answers)."""
        try:
            listed = self.dx.jobs(limit=10_000)
        except DexlabError:
            return None
        return sum(1 for s in listed if s.job_id in self.jobs and not s.state.final)

    def statuses(self) -> dict[str, JobStatus]:
        """The statuses that answered now (an outage leaves some out)."""
        out = {}
        for job_id in self.jobs:
            with contextlib.suppress(DexlabError):
                out[job_id] = self.dx.job(job_id).status(timeout=2.0)
        return out


def _announced(session: zenoh.Session, st: Stack, into: set[str]) -> Any:
    """Collect every primitive id the orchestrator announces on `jobs/*/events`."""
    def on_event(sample: zenoh.Sample) -> None:
        try:
            event = decode(JobEvent, sample.payload.to_bytes())
        except Exception:
            return
        if event.type == "primitive" and event.data:
            into.add(event.data["primitive_id"])

    return session.declare_subscriber(st.keys.job_events("*"), on_event)


def check(st: Stack, dx: Client, mix: Mix, announced: set[str]) -> dict[str, Any]:
    """The end-of-run checks; `problems` lists every one that failed."""
    problems: list[str] = []
    statuses = mix.statuses()
    if len(statuses) != len(mix.jobs):
        problems.append(f"{len(mix.jobs) - len(statuses)} jobs did not answer")
    states = Counter(s.state.value for s in statuses.values())
    for job_id, s in statuses.items():
        if s.state.value not in FINAL:
            problems.append(f"{job_id} ({mix.jobs[job_id]}) never finished: {s.state}")
    db = sqlite3.connect(st.data_dir / "orchestrator.sqlite")
    trials = 0
    for job_id, s in statuses.items():
        rows = dict(db.execute("SELECT state, COUNT(*) FROM trials WHERE job_id=? GROUP BY "
                               "state", (job_id,)).fetchall())
        trials += rows.get("done", 0) + rows.get("failed", 0)
        if s.state.value == "done" and rows.get("pending"):
            problems.append(f"{job_id}: {rows['pending']} trials still pending")
        if s.state.value == "done" and (rows.get("done", 0), rows.get("failed", 0)) != (
                s.trials_done, s.trials_failed):
            problems.append(f"{job_id}: counted {s.trials_done}+{s.trials_failed}, concluded "
                            f"{rows.get('done', 0)}+{rows.get('failed', 0)}")
        if mix.jobs[job_id] == "null" and s.state.value == "done" and s.result != {
                "trials": 150, "failed": 0}:
            problems.append(f"{job_id}: the null learner counted {s.result}")
    outbox = db.execute("SELECT COUNT(*) FROM outbox").fetchone()[0]
    done_ids = [j for j, s in statuses.items() if s.state.value == "done"]
    if done_ids:
        marks = ",".join("?" * len(done_ids))
        left = db.execute(f"SELECT COUNT(*) FROM outbox WHERE job_id IN ({marks})",
                          done_ids).fetchone()[0]
        if left:
            problems.append(f"{left} primitives of done jobs are still in the outbox")
    db.close()
    stored = {p.id for p in dx.store.list(limit=100_000)}
    missing = sorted(announced - stored)
    if missing:
        problems.append(f"{len(missing)} announced primitives are not in the store: "
                        f"{missing[:5]}")
    unreadable = []
    files = 0
    for job_id in mix.jobs:
        for path in segments(job_id, st.data_dir / "records"):
            files += 1
            try:
                summarize(path)
            except Exception as exc:
                unreadable.append(f"{path.name}: {exc}")
    if unreadable:
        problems.append(f"{len(unreadable)} MCAP files do not read: {unreadable[:3]}")
    return {"jobs": len(mix.jobs), "states": dict(states),
            "kinds": dict(Counter(mix.jobs.values())), "trials": trials,
            "primitives_announced": len(announced), "primitives_missing": len(missing),
            "outbox_left": outbox, "mcap_files": files, "mcap_unreadable": len(unreadable),
            "problems": problems}


def run(minutes: float, workers: int = 3, seed: int = 0, in_flight: int = 6,
        data_dir: Path | None = None, port: int = 17950, finish_s: float = 180.0,
        progress: Callable[[str], None] = print, enough_faults: int = 0,
        pace: float = 1.0) -> dict[str, Any]:
    """Run the soak; returns the summary (its `problems` empty when nothing was lost). The
    faults run for `minutes`, or, with `enough_faults`, only until that many were injected and
    a job of every kind was submitted (a test's soak: as short as the machine allows, and as
    thorough on a slow one, within `minutes`); `pace` < 1 brings the faults closer together."""
    rng = random.Random(seed)
    tmp = None
    if data_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="dexlab-chaos-")
        data_dir = Path(tmp.name)
    st = Stack(data_dir, f"tcp/127.0.0.1:{port}", workers=workers, prefix="dexlab/chaos",
               router_in_process=False)
    started = time.monotonic()
    announced: set[str] = set()
    try:
        st.start()
        with Client(connect=st.endpoint, prefix=st.prefix, timeout=5) as dx:
            sub = _announced(dx.session, st, announced)
            mix = Mix(dx, rng)
            faults = Faults(st, rng, pace).start()
            end = started + minutes * 60
            next_line = started + 60
            while time.monotonic() < end and not (
                    enough_faults and sum(faults.injected.values()) >= enough_faults
                    and set(mix.jobs.values()) >= set(LEARNERS)):
                mix.learn_needs()
                running = mix.running()
                for _ in range(0 if running is None else max(0, in_flight - running)):
                    mix.submit_one()
                if time.monotonic() >= next_line:
                    progress(f"{(time.monotonic() - started) / 60:.0f} min: {len(mix.jobs)} jobs, "
                             f"{sum(faults.injected.values())} faults")
                    next_line += 60
                time.sleep(1.0)
            faults.stop()
            st.wait_ready(timeout=60)  # a process restarted by the last fault may still start
            progress(f"faults stopped after {sum(faults.injected.values())}; waiting for "
                     f"{len(mix.jobs)} jobs to finish")
            deadline = time.monotonic() + finish_s
            while time.monotonic() < deadline and mix.running() != 0:
                time.sleep(1.0)
            summary = check(st, dx, mix, announced)
            sub.undeclare()
        summary.update(minutes=minutes, workers=workers, seed=seed,
                       wall_s=round(time.monotonic() - started, 1),
                       faults=sum(faults.injected.values()), fault_kinds=dict(faults.injected),
                       fault_errors=faults.errors, submit_errors=mix.submit_errors)
        return summary
    finally:
        st.stop()
        if tmp is not None:
            tmp.cleanup()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=2.0)
    p.add_argument("--workers", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--in-flight", type=int, default=6)
    p.add_argument("--port", type=int, default=17950)
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    summary = run(args.minutes, args.workers, args.seed, args.in_flight, port=args.port,
                  progress=lambda line: print(line, file=sys.stderr, flush=True))
    if args.json:
        print(json.dumps(summary))
    else:
        for k, v in summary.items():
            print(f"{k}: {v}")
    sys.exit(1 if summary["problems"] else 0)


if __name__ == "__main__":
    main()
