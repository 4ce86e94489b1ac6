"""The orchestrator service: the job API, the lease desk and the job driver on one session.

Zenoh wiring: one queryable on `jobs/**` (orchestrator.api), the `trials/lease` queryable
workers pull batches from (orchestrator.leases), a subscriber on result batches feeding the
job driver's inbox (orchestrator.driver), and a liveliness subscriber on the workers' tokens.
Several processes can share the work as shards, each owning the jobs whose ids hash to it
(bus.shards) in its own SQLite file.
"""

from __future__ import annotations

import logging
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import zenoh

from bus import serve, trace, undeclare_all
from bus.shards import Shard
from bus.throttle import Throttle
from orchestrator.api import JobsApi
from orchestrator.driver import DriverConfig, JobDriver
from orchestrator.jobdb import JobDB
from orchestrator.leases import LeaseDesk
from orchestrator.scheduler import Scheduler
from schemas.codec import WireError, decode
from schemas.keys import Keys
from schemas.trials import TrialOutcomes

log = logging.getLogger(__name__)


@dataclass
class OrchestratorConfig:
    """Where the orchestrator keeps its state, which shard it is, and the driver's limits."""

    data_dir: Path
    keys: Keys = field(default_factory=Keys)
    shard: Shard = field(default_factory=Shard)
    driver: DriverConfig = field(default_factory=DriverConfig)
    max_parked_leases: int = 4096


class Orchestrator:
    """One orchestrator process (or shard): starts and stops its parts on a zenoh session."""

    def __init__(self, session: zenoh.Session, config: OrchestratorConfig) -> None:
        self.session = session
        self.cfg = config
        self.keys = config.keys
        self.shard = config.shard
        self.db = JobDB(config.data_dir / config.shard.db_name)
        self.sched = Scheduler()
        self.desk = LeaseDesk(self.sched, lambda: len(self.driver.workers.alive),
                              config.max_parked_leases,
                              lambda w: w in self.driver.workers.departed)
        self.driver = JobDriver(session, self.keys, self.db, self.sched, self.desk.wake,
                                config.driver)
        self.api = JobsApi(session, self.keys, self.driver, self.shard,
                           config.driver.store_timeout_s)
        self.warn = Throttle(log)
        """What it logs per received message, once per key and interval with a count."""
        self._decls: list[Any] = []

    @property
    def active(self) -> dict[str, Any]:
        """The jobs this orchestrator is running now, by id."""
        return self.driver.active

    def start(self) -> Orchestrator:
        """Resume unfinished jobs from their checkpoints, then start serving."""
        self.driver.start()
        k = self.keys
        self._decls = [
            self.session.liveliness().declare_token(self.keys.service(
                "orchestrator", f"{self.shard.name}-{uuid.uuid4().hex[:8]}")),
            serve(self.session, f"{k.prefix}/jobs/**", self.api.on_query),
            serve(self.session, k.lease, self.desk.on_query),
            self.session.declare_subscriber(k.all_trial_results, self._on_results),
            self.session.liveliness().declare_subscriber(k.all_workers, self._on_liveliness,
                                                         history=True),
        ]
        log.info("orchestrator shard %d/%d serving under %s with %d resumed jobs (%d left "
                 "as they are for a newer Dexlab)", self.shard.index, self.shard.count, k.prefix,
                 len(self.active), len(self.driver.refused))
        return self

    def stop(self) -> None:
        self.driver.stop()
        self.desk.close()
        undeclare_all(self._decls)
        self.db.close()
        self.warn.flush()

    def _on_results(self, sample: zenoh.Sample) -> None:
        """A worker's batch: dropped unless its key names one job this shard owns (a wildcard
        put names none), else to the driver."""
        trace.mark("orchestrator.results")
        key = str(sample.key_expr)
        job_id = Keys.last(key, 2)
        if (not Keys.is_concrete(key) or not self.shard.owns(job_id)
                or job_id not in self.driver.active):
            return
        try:
            batch = decode(TrialOutcomes, sample.payload.to_bytes())
        except WireError as exc:
            self.warn.warn(f"dropped malformed result batches on {sample.key_expr}", f": {exc}")
            return
        trace.mark("orchestrator.decoded")
        if batch.job_id != job_id:
            self.warn.warn(f"dropped result batches of another job put on {sample.key_expr}",
                           f"; the last of {batch.job_id[:80]!r}")
            return
        self.driver.offer(batch.outcomes)

    def _on_liveliness(self, sample: zenoh.Sample) -> None:
        worker, alive = Keys.last(str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT
        self.driver.workers.changed(worker, alive)
        if not alive:
            self.desk.forget(worker)
