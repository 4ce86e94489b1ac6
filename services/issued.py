"""Which trials each job issued, as the recorder knows them: it records results only of those.

A job's trials are announced on `trials/{job}/requests` (after the orchestrator's commit, so a
fast trial's result may come first). A result of a trial not announced yet is held for a
moment; if its request still did not come, the orchestrator is asked (`jobs/{job}/trials`,
answered from its database), and what it says the job never issued is dropped and counted as
forged. Each (trial, attempt) is recorded once, so a batch a worker puts again (its recorder
had not acknowledged it) is written once. A job the recorder sees again after a restart reads
back from its files which trials they already hold.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import zenoh
from mcap.reader import NonSeekingReader

from bus import BusTimeout, DexlabError, request
from schemas.errors import ErrorCode
from schemas.keys import Keys
from schemas.trials import (
    MAX_BATCH,
    IssuedQuery,
    IssuedReply,
    IssuedTrial,
    TrialOutcome,
    TrialOutcomes,
)

log = logging.getLogger(__name__)

Ack = tuple[str, str]
"""(worker id, batch name): whom a recorder acknowledges which batch."""

_NOT_A_KEY_CHUNK = frozenset("/*$?#")
"""Characters a worker id may not hold if acknowledgements are to be put on a key it names."""


def ack_of(batch: TrialOutcomes) -> Ack | None:
    """The acknowledgement a batch asks for: its worker and name (None: an unnamed batch, or
    one whose outcomes name several workers or no worker a key can name)."""
    if batch.batch is None:
        return None
    worker = batch.outcomes[0].worker_id
    if (not worker or len(worker) > 128 or any(c in _NOT_A_KEY_CHUNK for c in worker)
            or any(o.worker_id != worker for o in batch.outcomes)):
        return None
    return worker, batch.batch


@dataclass
class Totals:
    """Results held for all jobs, against `Limits.held_results` and `held_results_bytes`."""

    trials: int = 0
    bytes: int = 0


@dataclass(slots=True)
class Held:
    """The results of one batch whose trials' requests are not known yet."""

    items: list[TrialOutcome]
    received: int
    """Unix ns the batch was received: each result's publish time."""
    size: int
    """Its share of the batch's bytes."""
    ack: Ack | None
    """Acknowledged once every item is written or found forged; None once one was dropped
    unconfirmed (its worker should put it again)."""
    since: float
    """Monotonic time it was held."""


@dataclass
class JobTrials:
    """What the recorder knows of one job's trials: those issued (id -> seq), the
    (trial, attempt) pairs recorded, and results held until their requests are known."""

    totals: Totals
    issued: dict[str, int] = field(default_factory=dict)
    recorded: set[tuple[str, int]] = field(default_factory=set)
    held: list[Held] = field(default_factory=list)
    asking: bool = False
    """A question about its held ids is out."""
    forged: int = 0
    """Results dropped because the job never issued their trials."""

    @property
    def size(self) -> int:
        """Entries remembered (issued ids and recorded pairs), against `Limits.ledger_trials`."""
        return len(self.issued) + len(self.recorded)

    def issue(self, trials: Iterable[IssuedTrial]) -> list[IssuedTrial]:
        """Note trials as issued; those not known before (the ones to write)."""
        new = []
        for t in trials:
            if t.trial_id not in self.issued:
                self.issued[t.trial_id] = t.seq
                new.append(t)
        return new

    def take(self, outcomes: Iterable[TrialOutcome]) -> tuple[list[TrialOutcome],
                                                              list[TrialOutcome], int]:
        """(results to write now, marked recorded; results of trials not known as issued;
        how many were recorded already)."""
        fresh, unknown, duplicates = [], [], 0
        for o in outcomes:
            pair = (o.trial_id, o.attempt)
            if pair in self.recorded:
                duplicates += 1
            elif o.trial_id in self.issued:
                self.recorded.add(pair)
                fresh.append(o)
            else:
                unknown.append(o)
        return fresh, unknown, duplicates

    def all_recorded(self, outcomes: Iterable[TrialOutcome]) -> bool:
        return all((o.trial_id, o.attempt) in self.recorded for o in outcomes)

    def hold(self, held: Held) -> None:
        self.held.append(held)
        self.totals.trials += len(held.items)
        self.totals.bytes += held.size

    def release(self) -> tuple[list[Held], list[Ack], int]:
        """Take out the held results whose trials are issued now: (them, as batches to write;
        acknowledgements of batches now wholly resolved; duplicates among them)."""
        out: list[Held] = []
        acks: list[Ack] = []
        duplicates = 0
        for h in list(self.held):
            fresh, unknown, dups = self.take(h.items)
            duplicates += dups
            if fresh:
                out.append(Held(fresh, h.received, 0, None, h.since))
            self._shrink(h, unknown, acks)
        return out, acks, duplicates

    def drop(self, ids: set[str], forged: bool) -> tuple[int, list[Ack]]:
        """Drop the held results of `ids`: never issued (`forged`: their batches are still
        acknowledged) or unconfirmed (nobody answered: their batches are not, so their workers
        put them again). (How many; acknowledgements of batches now wholly resolved.)"""
        n = 0
        acks: list[Ack] = []
        for h in list(self.held):
            keep = [o for o in h.items if o.trial_id not in ids]
            if len(keep) < len(h.items):
                n += len(h.items) - len(keep)
                if not forged:
                    h.ack = None
                self._shrink(h, keep, acks)
        self.forged += n if forged else 0
        return n, acks

    def clear(self) -> int:
        """Drop everything held (the job is forgotten); how many results."""
        n = sum(len(h.items) for h in self.held)
        for h in self.held:
            self.totals.bytes -= h.size
        self.totals.trials -= n
        self.held = []
        return n

    def _shrink(self, h: Held, keep: list[TrialOutcome], acks: list[Ack]) -> None:
        """Leave `keep` of a held batch; once nothing is left it goes (acknowledged)."""
        self.totals.trials -= len(h.items) - len(keep)
        h.items = keep
        if not keep:
            self.held.remove(h)
            self.totals.bytes -= h.size
            if h.ack is not None:
                acks.append(h.ack)

    def oldest(self) -> float | None:
        """When the longest-held result was held (None: none is)."""
        return min((h.since for h in self.held), default=None)

    def held_ids(self, limit: int = MAX_BATCH) -> list[str]:
        """The distinct trial ids of the held results, oldest first, at most `limit`."""
        ids: dict[str, None] = {}
        for h in self.held:
            for o in h.items:
                ids[o.trial_id] = None
                if len(ids) >= limit:
                    return list(ids)
        return list(ids)


class Ledgers:
    """Every job's `JobTrials`, the least recently used first: at most `max_jobs` jobs and
    about `max_trials` entries (trimmed by `trim`); a forgotten job's trials are read back
    from its files when it is seen again."""

    def __init__(self, max_jobs: int, max_trials: int) -> None:
        self.max_jobs, self.max_trials = max_jobs, max_trials
        self.totals = Totals()
        self._jobs: OrderedDict[str, JobTrials] = OrderedDict()

    def get(self, job_id: str) -> JobTrials | None:
        trials = self._jobs.get(job_id)
        if trials is not None:
            self._jobs.move_to_end(job_id)
        return trials

    def add(self, job_id: str) -> JobTrials:
        trials = self._jobs[job_id] = JobTrials(self.totals)
        return trials

    def holds(self, job_id: str) -> bool:
        """Whether the job holds results waiting for their requests (its place unchanged)."""
        trials = self._jobs.get(job_id)
        return trials is not None and bool(trials.held)

    def holding(self) -> list[tuple[str, JobTrials]]:
        """The jobs with held results."""
        return [(j, t) for j, t in self._jobs.items() if t.held]

    def trim(self) -> int:
        """Forget the least recently used jobs beyond the bounds (never the latest one); how
        many held results went with them."""
        dropped = 0
        total = sum(t.size for t in self._jobs.values())
        while len(self._jobs) > 1 and (len(self._jobs) > self.max_jobs
                                       or total > self.max_trials):
            _, trials = self._jobs.popitem(last=False)
            total -= trials.size
            dropped += trials.clear()
        return dropped

    def __contains__(self, job_id: object) -> bool:
        return job_id in self._jobs

    def __len__(self) -> int:
        return len(self._jobs)


def read_back(paths: list[Path], request_topic: str, result_topic: str
              ) -> tuple[dict[str, int], list[IssuedTrial], set[tuple[str, int]]]:
    """What a job's segment files hold already: (issued trial ids -> seq; the issued trials
    that recorded something, whose scenes their results show in; recorded (trial, attempt)
    pairs). An unfinished file (a crashed recorder's) is read as far as it goes."""
    issued: dict[str, int] = {}
    shown: list[IssuedTrial] = []
    recorded: set[tuple[str, int]] = set()
    for path in paths:
        with path.open("rb") as f:
            try:
                for _s, channel, message in NonSeekingReader(f).iter_messages(
                        topics=[request_topic, result_topic], log_time_order=False):
                    item = json.loads(message.data)
                    if channel.topic == request_topic:
                        issued[item["trial_id"]] = item["seq"]
                        if (item.get("request") or {}).get("record") is not None:
                            shown.append(IssuedTrial.model_validate(item))
                    else:
                        recorded.add((item["trial_id"], item.get("attempt", 1)))
            except Exception:
                log.debug("recording %s ends early", path, exc_info=True)
    return issued, shown, recorded


class IssuedAsker:
    """Asks the orchestrator (`jobs/{id}/trials`) which of some trial ids a job issued, on a
    thread of its own, retrying when nobody answers; hands each answer to `on_answer` (None:
    no answer after `tries` questions)."""

    def __init__(self, session: zenoh.Session, keys: Keys, timeout_s: float, tries: int,
                 retry_s: float,
                 on_answer: Callable[[str, list[str], IssuedReply | None], None]) -> None:
        self._session, self._keys = session, keys
        self._timeout_s, self._tries, self._retry_s = timeout_s, tries, retry_s
        self._on_answer = on_answer
        self._todo: queue.SimpleQueue[tuple[str, list[str]] | None] = queue.SimpleQueue()
        self._stopping = threading.Event()
        self._order = itertools.count()
        self._thread = threading.Thread(target=self._run, name="recorder-issued", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def ask(self, job_id: str, trial_ids: list[str]) -> None:
        self._todo.put((job_id, trial_ids))

    def stop(self) -> None:
        self._stopping.set()
        self._todo.put(None)
        self._thread.join()

    def _run(self) -> None:
        """Ask each question as it comes; retry unanswered ones later, doubling the wait."""
        due: list[tuple[float, int, int, str, list[str]]] = []
        """(when to ask, order, questions asked so far, job id, trial ids), soonest first."""
        while not self._stopping.is_set():
            wait = max(0.0, due[0][0] - time.monotonic()) if due else None
            try:
                todo = self._todo.get(timeout=wait)
                if todo is not None:
                    heapq.heappush(due, (time.monotonic(), next(self._order), 0, *todo))
            except queue.Empty:
                pass
            while due and due[0][0] <= time.monotonic() and not self._stopping.is_set():
                _, _, asked, job_id, ids = heapq.heappop(due)
                answer = self._ask(job_id, ids)
                if answer is None and asked + 1 < self._tries:
                    retry = time.monotonic() + self._retry_s * 2 ** asked
                    heapq.heappush(due, (retry, next(self._order), asked + 1, job_id, ids))
                else:
                    self._on_answer(job_id, ids, answer)

    def _ask(self, job_id: str, ids: list[str]) -> IssuedReply | None:
        """The orchestrator's answer; an empty one when it says there is no such job; None
        when it gave none (or an answer it cannot mean: an orchestrator without this API)."""
        try:
            reply = request(self._session, self._keys.job_trials(job_id),
                            IssuedQuery(trial_ids=ids), IssuedReply, timeout=self._timeout_s)
        except BusTimeout:
            return None
        except DexlabError as exc:
            if exc.code == ErrorCode.NOT_FOUND and exc.error.field == "job_id":
                return IssuedReply(job_id=job_id)
            return None
        except Exception:  # an answer that is no reply (WireError), the session closing
            log.debug("recorder could not ask about trials of %r", job_id, exc_info=True)
            return None
        return reply if reply.job_id == job_id else None
