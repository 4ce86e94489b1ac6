"""`dexlab demo`: learn a small ES primitive table on the embedded stack, then generalise.

Starts the embedded stack (in-process router, SQLite, N worker processes), learns a
2 objects x 4 goals table with the modified ES on the workers (progress bar), then applies it
to an object that was not a prototype with an `es_apply` job (the workers grasp it, the
table's two-by-two interpolation of section 2.2 gives its command, the workers execute it),
and writes a report, learning curves and the MCAP recordings under `runs/<time>/`. While it
runs, the web dashboard shows the table being learned (its URL is printed).
"""

from __future__ import annotations

import os
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from client import Client
from dexlab.stack import Stack
from methods.es.quality import pose_errors
from schemas.es import EsGoal, EsTableJob, ObjectSpec, OptimizerSpec
from services.recorder_files import wait_recorded

PROTOTYPES = [ObjectSpec(shape="box", size_mm=(60, 40, 40), mass_g=75, name="box-40"),
              ObjectSpec(shape="box", size_mm=(60, 50, 40), mass_g=90, name="box-50")]
"""Prototypes differ in width along y, the thumb-fingers axis, so their grasps differ."""
NEW_OBJECT = ObjectSpec(shape="box", size_mm=(60, 45, 40), mass_g=80, name="box-45 (new)")
GOALS = [EsGoal(pose=(20, 0, 0, 0, 0, 0), name="+x"), EsGoal(pose=(-20, 0, 0, 0, 0, 0), name="-x"),
         EsGoal(pose=(0, 20, 0, 0, 0, 0), name="+y"), EsGoal(pose=(0, -20, 0, 0, 0, 0), name="-y")]


def _learning_curves(entries: list[dict], path: Path) -> None:
    fig, ax = plt.subplots(figsize=(7, 4))
    for e in entries:
        hist = np.asarray(e.get("history") or [], dtype=float)
        if hist.size:
            ax.plot(np.arange(1, hist.size + 1), hist, label=f"{e['object']} {e['goal']}")
    ax.set_yscale("symlog", linthresh=10)
    ax.set_xlabel("generation")
    ax.set_ylabel("f of the parent (0 is perfect)")
    ax.set_title("Modified ES, demo table (cf. the paper's Figures 6-8)")
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(out: Path, workers: int = 2, port: int = 7447, generations: int = 300,
        dashboard: str | None = None) -> Path:
    """Run the demo into `out` (with the web dashboard on `dashboard`, HOST:PORT); returns the
    report's path."""
    spec = EsTableJob(name="demo table", objects=PROTOTYPES, goals=GOALS, table="demo",
                      optimizer=OptimizerSpec(max_generations=generations))
    started = time.monotonic()
    print(f"starting the embedded stack with {workers} workers (data in {out / 'data'})")
    with Stack(out / "data", f"tcp/127.0.0.1:{port}", workers=workers,
               dashboard=dashboard) as stack, \
            Client(connect=stack.endpoint) as dx:
        if stack.dashboard_url:
            print(f"dashboard: {stack.dashboard_url}  (open it to watch the table being learned)")
        job = dx.submit(spec)
        print(f"learning {len(PROTOTYPES)} objects x {len(GOALS)} goals as job {job.id}")
        status = job.wait(progress=True)
        learn_s = time.monotonic() - started
        if status.state != "done":
            raise SystemExit(f"the table job ended {status.state}: {status.error}")
        entries = status.result["entries"]
        applied = dx.apply(NEW_OBJECT, GOALS[0], "demo", seed=1, timeout=120)
        record_dir = stack.data_dir / "records"
        if not wait_recorded([s.job_id for s in dx.jobs()], record_dir):
            print(f"the recorder had not finished every recording in {record_dir}")

    lines = ["# Dexlab demo: an ES primitive table and a new object", "",
             f"Learned {len(entries)} entries in {learn_s:.0f} s with {workers} workers "
             f"({status.trials_done} trials; {status.result['reached']} reached the threshold).",
             "", "| object | goal | final perception (x, y, z, az, el, roll) | pos. err (mm) | "
             "orient. err (deg) | generations |", "|---|---|---|---|---|---|"]
    for e in entries:
        p = e["perception"]
        pe, oe = pose_errors(e["pose_goal"], p)
        lines.append(f"| {e['object']} | {e['goal']} | {', '.join(f'{v:.2f}' for v in p[:6])} | "
                     f"{pe:.2f} | {oe:.2f} | {e['generations']} |")
    lines += ["", f"## Generalisation to {NEW_OBJECT.name} (not a prototype)", "",
              f"Goal {applied.goal}; looked-up command "
              f"{[round(v, 4) for v in applied.command]} from the neighbours:", ""]
    lines += [f"- {n.primitive_id}: configuration distance {n.config_distance:.4f} rad, goal "
              f"distance {n.goal_distance:.2f}, weight {n.weight:.3f}" for n in applied.neighbours]
    if applied.extrapolated:
        lines += ["", "**Warning: extrapolated.** The object or the goal lies outside the table "
                  "(farther from its nearest entry than the entries used are apart)."]
    lines += ["", f"Executed on the new object (es_apply): true pose "
              f"{[round(v, 2) for v in applied.true_perception[:6]]}, dropped={applied.dropped}: "
              f"**{applied.position_error_mm:.2f} mm, {applied.orientation_error_deg:.2f} deg** "
              "from the goal.", "",
              "Learning curves: `learning_curves.png`. MCAP recordings (open in Foxglove): "
              f"`{record_dir.relative_to(out)}/`."]
    _learning_curves(entries, out / "learning_curves.png")
    report = out / "report.md"
    report.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return report
