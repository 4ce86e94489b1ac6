"""Every zenoh key expression Dexlab uses, under one configurable prefix (docs/architecture.md)."""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_PREFIX = "dexlab/v1"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


@dataclass(frozen=True)
class Keys:
    """Key expressions of the bus; build one per prefix and pass it around."""

    prefix: str = DEFAULT_PREFIX

    def _k(self, *parts: str) -> str:
        return "/".join((self.prefix, *parts))

    # jobs
    @property
    def submit(self) -> str:
        return self._k("jobs", "submit")

    @property
    def jobs_list(self) -> str:
        return self._k("jobs", "list")

    def job(self, job_id: str) -> str:
        return self._k("jobs", job_id)

    def job_events(self, job_id: str) -> str:
        return self._k("jobs", job_id, "events")

    def job_cancel(self, job_id: str) -> str:
        return self._k("jobs", job_id, "cancel")

    def job_trials(self, job_id: str) -> str:
        """Where the recorder asks the job's orchestrator shard which of some trial ids the
        job issued (`IssuedQuery`, answered `IssuedReply` from its database)."""
        return self._k("jobs", job_id, "trials")

    @property
    def all_job_events(self) -> str:
        return self._k("jobs", "*", "events")

    # trials
    @property
    def lease(self) -> str:
        return self._k("trials", "lease")

    def trial_requests(self, job_id: str) -> str:
        """Where the orchestrator announces a job's new trials (`IssuedTrials`)."""
        return self._k("trials", job_id, "requests")

    def trial_results(self, job_id: str) -> str:
        """Where workers put a job's outcomes in batches (`TrialOutcomes`), without what the
        trials recorded for viewers: what the orchestrator counts."""
        return self._k("trials", job_id, "results")

    def trial_recordings(self, job_id: str) -> str:
        """Where workers put the same batches whole, recordings included, for the recorder and
        live views."""
        return self._k("trials", job_id, "recordings")

    def recording_acks(self, worker_id: str) -> str:
        """Where a recorder acknowledges a worker's recording batches (`RecordingAcks`) once
        they are written out: the worker keeps each batch (to put again when a recorder comes
        back) until then."""
        return self._k("recorder", "acks", worker_id)

    @property
    def all_trial_requests(self) -> str:
        return self._k("trials", "*", "requests")

    @property
    def all_trial_results(self) -> str:
        return self._k("trials", "*", "results")

    @property
    def all_trial_recordings(self) -> str:
        return self._k("trials", "*", "recordings")

    # workers (liveliness)
    def worker(self, worker_id: str) -> str:
        return self._k("workers", worker_id)

    @property
    def all_workers(self) -> str:
        return self._k("workers", "*")

    def service(self, name: str, instance: str) -> str:
        """Liveliness token of a running service (orchestrator, store, recorder)."""
        return self._k("services", name, instance)

    # recordings: every recorder shard lists and serves the files it wrote
    @property
    def records_list(self) -> str:
        """Where every recorder answers which segment files of some jobs it holds
        (`RecordsQuery`, answered `RecordsList`)."""
        return self._k("records", "list")

    def records_read(self, recorder: str) -> str:
        """Where one recorder instance answers a chunk of one of its files (`RecordRead`,
        answered `RecordChunk`)."""
        return self._k("records", recorder, "read")

    # store: one queryable per query kind
    def store(self, op: str) -> str:
        return self._k("store", op)

    @staticmethod
    def is_concrete(key: str) -> bool:
        """Whether `key` names one key, not a set: no `*`, `**` or `$*` chunk. A wildcard put
        or query reaches every matching subscriber or queryable, so services act only on
        concrete keys."""
        return "*" not in key and "$" not in key

    @staticmethod
    def last(key: str, n: int = 1) -> str:
        """The `n`-th chunk from the end of a concrete key (1 = last)."""
        return str(key).split("/")[-n]
