"""Store benchmarks (the scale-out issue): ES table lookups as the table grows, and under load.

    .venv/bin/python bench/bench_store.py [--big 100000] [--seconds 3] [--json]

For ES tables of 24 (4 objects x 6 goals), 4,096 (64 x 64) and `--big` (1,000 objects x
big/1,000 goals, stored by put_many; 0 skips it) entries, prints the lookup p50/p99 over the bus
from one client and p50(4096)/p50(24); the lookup called in-process at each size; lookups/s
from 1, 2 and 4 client processes on the 4,096 table; and the same for lookup_many in batches of
100. `--no-batch` stores one primitive a request and skips lookup_many, so the same script
measures code that has neither (run it from that checkout with PYTHONPATH pointing there).
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from bus import request
from client import Client
from dexlab.stack import Stack
from schemas.es import EsPrimitiveData, ObjectSpec
from schemas.es_lookup import EsLookupQuery
from schemas.store import Primitive, Provenance, PutReply
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS

BATCH = 100
"""Queries per lookup_many request."""


def es_table(name: str, rows: int, goals: int, seed: int = 0) -> list[Primitive]:
    """A table of `rows` objects x `goals` goals: random configurations, goals and commands."""
    rng = np.random.default_rng(seed)
    configs = rng.uniform(0, 1, (rows, 16))
    goal_set = rng.uniform(-30, 30, (goals, 6))
    prov = Provenance(job_id=f"bench-{name}", job_kind="es_table", created_at=time.time())
    return [Primitive(id=f"{name}.{r}.{g}", table=name, quality=-1.0, provenance=prov,
                      data=EsPrimitiveData(table=name, object=ObjectSpec(name=f"o{r}"),
                                           hand_config=configs[r].tolist(),
                                           goal=goal_set[g].tolist(),
                                           command=rng.normal(0, 0.2, 6).tolist(),
                                           final_perception=[0.0] * 10, f=-1.0, generations=1,
                                           trials=3, reached=True))
            for r in range(rows) for g in range(goals)]


def queries(table: str, n: int, seed: int = 1) -> list[EsLookupQuery]:
    """`n` lookups at random configurations and goals inside the table's ranges."""
    rng = np.random.default_rng(seed)
    return [EsLookupQuery(table=table, hand_config=rng.uniform(0, 1, 16).tolist(),
                          goal=rng.uniform(-30, 30, 6).tolist()) for _ in range(n)]


def store(dx: Client, primitives: list[Primitive], batch: bool) -> float:
    """Put `primitives` (by put_many in thousands, or one a request); returns seconds."""
    t0 = time.perf_counter()
    if batch:
        for k in range(0, len(primitives), 1000):
            dx.store.put_many(primitives[k:k + 1000])
    else:
        for p in primitives:
            request(dx.session, dx.keys.store("put"), p, PutReply, timeout=30)
    return time.perf_counter() - t0


def sample_ms(fn: Callable[[int], Any], n: int, seconds: float) -> list[float]:
    """Times (ms, sorted) of up to `n` calls fn(k), stopping after `seconds` (3 calls at least)."""
    times: list[float] = []
    deadline = time.perf_counter() + seconds
    for k in range(n):
        t0 = time.perf_counter()
        fn(k)
        times.append((time.perf_counter() - t0) * 1e3)
        if k >= 2 and time.perf_counter() > deadline:
            break
    return sorted(times)


def p50_p99(times: list[float]) -> dict[str, float]:
    return {"p50_ms": times[len(times) // 2], "p99_ms": times[int(len(times) * 0.99)],
            "n": len(times)}


def _client(endpoint: str, table: str, batch: int, seconds: float, ready: Any, go: Any,
            counts: Any) -> None:
    """One client process: lookups (or lookup_many of `batch`) for `seconds` after `go`."""
    qs = queries(table, 256, seed=mp.current_process().pid or 0)
    with Client(connect=endpoint, timeout=60) as dx:
        dx.store.lookup(qs[0])
        ready.release()
        go.wait()
        done, k, deadline = 0, 0, time.perf_counter() + seconds
        while time.perf_counter() < deadline:
            if batch:
                dx.store.lookup_many([qs[(k + i) % len(qs)] for i in range(batch)])
                done += batch
            else:
                dx.store.lookup(qs[k % len(qs)])
                done += 1
            k += 1
        counts.put(done)


def rate(endpoint: str, table: str, clients: int, batch: int, seconds: float) -> float:
    """Lookups per second of `clients` processes together, each with its own `Client`."""
    ctx = mp.get_context("spawn")
    ready, go, counts = ctx.Semaphore(0), ctx.Event(), ctx.Queue()
    procs = [ctx.Process(target=_client, args=(endpoint, table, batch, seconds, ready, go, counts))
             for _ in range(clients)]
    for p in procs:
        p.start()
    for _ in procs:
        ready.acquire(timeout=120)
    go.set()
    total = sum(counts.get(timeout=seconds + 120) for _ in procs)
    for p in procs:
        p.join()
    return total / seconds


def in_process(rows: int, goals: int, lookups: int, seconds: float) -> dict[str, float]:
    """The es_table lookup called in this process on a PrimitiveDB of rows x goals entries:
    the first call (which builds the index) and p50/p99 after it."""
    prims = es_table("inproc", rows, goals)
    qs = queries("inproc", 256)
    with tempfile.TemporaryDirectory() as d:
        db = PrimitiveDB(Path(d) / "primitives.sqlite")
        if hasattr(db, "put_many"):
            for k in range(0, len(prims), 1000):
                db.put_many(prims[k:k + 1000])
        else:
            for p in prims:
                db.put(p)
        lookup = LOOKUPS["es_table"]
        t0 = time.perf_counter()
        lookup(qs[0], db)
        first = (time.perf_counter() - t0) * 1e3
        out = {"entries": len(prims), "first_ms": first,
               **p50_p99(sample_ms(lambda k: lookup(qs[k % len(qs)], db), lookups, seconds))}
        db.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lookups", type=int, default=1000, help="Lookups per latency figure.")
    ap.add_argument("--seconds", type=float, default=3.0, help="Time per figure at most.")
    ap.add_argument("--big", type=int, default=100_000, help="Entries of the big table; 0 skips.")
    ap.add_argument("--no-batch", action="store_true", help="No put_many, no lookup_many.")
    ap.add_argument("--port", type=int, default=7520)
    ap.add_argument("--json", action="store_true", help="End with one JSON object.")
    args = ap.parse_args()
    batch = not args.no_batch
    sizes = {"t24": (4, 6), "t4096": (64, 64)}
    if args.big:
        sizes[f"t{args.big}"] = (1000, args.big // 1000)
    out: dict[str, Any] = {"batch": batch, "bus": {}, "rate": {}, "batch_rate": {},
                           "in_process": {}}
    with tempfile.TemporaryDirectory() as d, \
            Stack(Path(d), f"tcp/127.0.0.1:{args.port}", workers=0) as st, \
            Client(connect=st.endpoint, timeout=120) as dx:
        for name, (rows, goals) in sizes.items():
            put_s = store(dx, es_table(name, rows, goals), batch)
            qs = queries(name, 256)
            t0 = time.perf_counter()
            dx.store.lookup(qs[0])
            first = (time.perf_counter() - t0) * 1e3
            times = sample_ms(lambda k, qs=qs: dx.store.lookup(qs[k % len(qs)]), args.lookups,
                              args.seconds)
            out["bus"][name] = {"entries": rows * goals, "put_s": put_s, "first_ms": first,
                                **p50_p99(times)}
            if batch:
                times = sample_ms(lambda k, qs=qs: dx.store.lookup_many(
                    [qs[(k * BATCH + i) % len(qs)] for i in range(BATCH)]),
                    max(args.lookups // 10, 3), args.seconds)
                out["bus"][name]["batch_of_100"] = p50_p99(times)
        for clients in (1, 2, 4):
            out["rate"][clients] = rate(st.endpoint, "t4096", clients, 0, args.seconds)
            if batch:
                out["batch_rate"][clients] = rate(st.endpoint, "t4096", clients, BATCH,
                                                  args.seconds)
    out["ratio_4096_24"] = out["bus"]["t4096"]["p50_ms"] / out["bus"]["t24"]["p50_ms"]
    for name, (rows, goals) in sizes.items():
        out["in_process"][name] = in_process(rows, goals, args.lookups, args.seconds)

    for r in out["bus"].values():
        line = (f"bus lookup, {r['entries']:>7,} entries: p50 {r['p50_ms']:8.2f} ms, p99 "
                f"{r['p99_ms']:8.2f} ms (n={r['n']}; first {r['first_ms']:.0f} ms, "
                f"stored in {r['put_s']:.1f} s)")
        if "batch_of_100" in r:
            b = r["batch_of_100"]
            line += f"; lookup_many of 100: p50 {b['p50_ms']:.2f} ms, p99 {b['p99_ms']:.2f} ms"
        print(line)
    print(f"p50(4096) / p50(24): {out['ratio_4096_24']:.2f}x")
    for ip in out["in_process"].values():
        print(f"in-process lookup, {ip['entries']:>7,} entries: p50 {ip['p50_ms']:7.3f} ms, "
              f"p99 {ip['p99_ms']:7.3f} ms (n={ip['n']}; first call {ip['first_ms']:.0f} ms)")
    for clients, r in out["rate"].items():
        line = f"4,096 table, {clients} client process(es): {r:8.0f} lookups/s"
        if clients in out["batch_rate"]:
            line += f", {out['batch_rate'][clients]:8.0f} queries/s by lookup_many of 100"
        print(line)
    if args.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
