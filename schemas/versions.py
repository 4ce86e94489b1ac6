"""Data versions: the layout every checkpoint, stored primitive and recording was written with.

Readers migrate older data one version step at a time (orchestrator/migrations.py for
checkpoints, services/store/migrations.py for primitives) and refuse newer data with a clear
error, deleting nothing. Bump a version with every change of its layout, and add its step.

History: version 1 is release bcf9a82 (unversioned files; tests/data/v1 holds a data directory
it wrote); version 0 is the layout before it (an ES checkpoint's `entries`, novelty shapes
without `twins`). Version 2 keeps an ES entry's history in log rows and records versions.
Version 3: a novelty job's memory may start from the store (its spec's `memory`, its shapes'
`stored_id` and `met`), and a stored shape keeps its pushed and unpushed faces.
"""

from __future__ import annotations

CHECKPOINT_VERSION = 3
"""Layout of a learner's checkpoint (the job row's state, its parts and their logs; v3: a
novelty shape knows whether it came from the store)."""

PRIMITIVE_VERSION = 3
"""Layout of a stored primitive (v2: an ES entry's `reached` means its stored f met the
threshold; v3: a shape's `pushed_faces` and `unpushed_faces`)."""

RECORDING_VERSION = 2
"""Layout of a job's MCAP recording (its `dexlab` metadata record says which)."""


class NewerDataError(ValueError):
    """Data written by a newer Dexlab than this one: refused, and left as it is."""

    def __init__(self, what: str, version: int, supported: int) -> None:
        super().__init__(f"{what} was written with data version {version}; this Dexlab reads "
                         f"versions up to {supported}: upgrade Dexlab to use it (nothing was "
                         f"changed or deleted)")
        self.version = version
