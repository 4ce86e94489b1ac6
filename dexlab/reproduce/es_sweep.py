"""What the ES settings benchmarks (bench/es_settings.py, bench/es_early_phase.py) share: their
command line, and their runs, `dexlab reproduce fuentes`'s es_primitive jobs of Table 2 goals
spread over processes."""

from __future__ import annotations

import argparse
from collections.abc import Hashable
from concurrent.futures import ProcessPoolExecutor, as_completed
from typing import Any

from tqdm import tqdm

from dexlab.reproduce.fuentes import learn_primitive
from schemas.es import EsGoal, OptimizerSpec


def sweep_parser(doc: str, seeds: int, generations: int) -> argparse.ArgumentParser:
    """The options every sweep takes: --seeds per goal and setting, --generations (each run's
    budget) and --workers (processes), with these defaults (2 workers)."""
    ap = argparse.ArgumentParser(description=doc)
    ap.add_argument("--seeds", type=int, default=seeds)
    ap.add_argument("--generations", type=int, default=generations)
    ap.add_argument("--workers", type=int, default=2)
    return ap


def learn_sweep(label: str, runs: list[tuple[Hashable, EsGoal, int, OptimizerSpec]],
                workers: int) -> dict[Hashable, list[dict[str, Any]]]:
    """`learn_primitive` for every (key, goal, seed, optimizer) of `runs` on `workers`
    processes (a tqdm bar over runs), each job named "{label} {key} {goal}": the outcomes by
    key, each key's in the order they finished."""
    out: dict[Hashable, list[dict[str, Any]]] = {key: [] for key, *_ in runs}
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = {pool.submit(learn_primitive, f"{label} {key} {goal.name}", goal, seed,
                               optimizer): key for key, goal, seed, optimizer in runs}
        for fut in tqdm(as_completed(futures), total=len(futures), desc="runs"):
            out[futures[fut]].append(fut.result())
    return out
