"""The kind registries import a kind's module at its first lookup and resolve every kind."""

from __future__ import annotations

import subprocess
import sys

import pytest

from orchestrator.learners import LEARNERS
from schemas.registry import LazyRegistry
from services.store.lookups import LOOKUPS
from workers.executors import EXECUTORS


def test_a_module_is_imported_at_its_kinds_first_lookup():
    code = ("import sys; from schemas.registry import LazyRegistry; "
            "r = LazyRegistry({'hsv': 'colorsys:rgb_to_hsv'}); "
            "assert 'colorsys' not in sys.modules and list(r) == ['hsv'] and len(r) == 1; "
            "f = r['hsv']; assert 'colorsys' in sys.modules and f(1, 0, 0) == (0.0, 1.0, 1.0); "
            "assert r['hsv'] is f and r.get('rgb') is None")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr


def test_an_unknown_kind_is_a_key_error():
    with pytest.raises(KeyError):
        LazyRegistry({"a": "colorsys:rgb_to_hsv"})["b"]


def test_every_registered_kind_resolves():
    assert all(isinstance(EXECUTORS[k], type) and callable(EXECUTORS[k].run) for k in EXECUTORS)
    assert all(hasattr(LEARNERS[k], "from_state") for k in LEARNERS)
    assert all(callable(LOOKUPS[k]) for k in LOOKUPS)


def test_a_worker_process_starts_without_the_camera_or_dmp_code():
    code = ("import sys, workers.runtime, orchestrator.service, services.store.service; "
            "heavy = {'cv2', 'workers.executors.novelty', 'workers.executors.dmp', "
            "'orchestrator.learners.dmp', 'services.store.shape_match'} & set(sys.modules); "
            "assert not heavy, heavy")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
