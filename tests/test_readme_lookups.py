"""The README's lookups fall inside their tables: every README `es_apply` (and `store lookup`)
on table `default` lies between the entries of the default `es_table` job, and the README's
`boxes` apply between those of the README's `boxes` table, so none is extrapolated.

The entries' configurations are the real grasps of each table's objects (workers/grasp.py, the
j a learned entry stores); their commands do not change the reach, so no table is learned.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

from dexlab.cli import parser
from dexlab.commands.specs import spec_doc
from methods.es.lookup import interpolate
from schemas.es import (
    EsApplyJob,
    EsGoal,
    EsPrimitiveData,
    EsScene,
    EsTableJob,
    HandSpec,
    ObjectSpec,
)
from schemas.es_lookup import EsLookupAnswer
from schemas.jobs import JOB_SPEC, JobSpec
from workers.grasp import grasp

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_submits(kind: str) -> list[JobSpec]:
    """The job spec of every `dexlab submit KIND ...` line in the README's shell blocks."""
    specs = []
    for block in re.findall(r"```sh\n(.*?)```", README.read_text(), flags=re.S):
        for line in block.replace("\\\n", " ").splitlines():
            if line.startswith(f"dexlab submit {kind} "):
                args = parser().parse_args(shlex.split(line, comments=True)[1:])
                specs.append(JOB_SPEC.validate_python(spec_doc(args)))
    return specs


def configuration(scene: EsScene) -> tuple[float, ...]:
    """The hand configuration j after grasping the scene's object (deterministic; `grasp`
    caches it by scene)."""
    return tuple(grasp(scene).hand_config.tolist())


def entries(table: EsTableJob) -> list[tuple[str, EsPrimitiveData]]:
    """The table's cells with the configurations its entries would store (zero commands)."""
    out = []
    for i, obj in enumerate(table.objects):
        j = configuration(EsScene(hand=table.hand, object=obj, timestep_s=table.timestep_s))
        for k, goal in enumerate(table.goals):
            out.append((f"{table.table}.{i}.{k}", EsPrimitiveData(
                table=table.table, object=obj, hand_config=list(j), goal=list(goal.pose),
                command=[0.0] * 6, final_perception=[], f=-1.0, generations=1, trials=1,
                reached=True, hand=table.hand)))
    return out


def lookup(table: EsTableJob, scene: EsScene, goal: EsGoal) -> EsLookupAnswer:
    """What `es_apply` looks up for `scene`'s object and `goal` in the table's entries."""
    return interpolate(entries(table), configuration(scene), goal.pose, scene.hand, table.table)


def tables() -> dict[str, EsTableJob]:
    """The default table and every table the README learns, by name."""
    learned = {"default": EsTableJob()}
    for spec in readme_submits("es_table"):
        assert isinstance(spec, EsTableJob)
        assert learned.setdefault(spec.table, spec) == spec, spec.table  # one spec per name
    return learned


def test_every_readme_apply_interpolates_between_rows_and_goals_of_its_table() -> None:
    applies = readme_submits("es_apply")
    assert {a.table for a in applies} == {"default", "boxes"}, applies
    for apply in applies:
        assert isinstance(apply, EsApplyJob)
        table = tables()[apply.table]
        assert apply.scene.object not in table.objects  # a new object: between two rows
        answer = lookup(table, apply.scene, apply.goal)
        assert not answer.extrapolated, (apply.table, answer)
        assert 0 < answer.nearest_config_distance <= answer.config_spacing
        assert len({n.config_distance for n in answer.neighbours}) == 2  # both rows used


def test_the_readme_default_table_lookup_goal_is_inside_for_each_prototype() -> None:
    (query,) = re.findall(r"dexlab store lookup '(\{\"method\": \"es_table\".*?\})'",
                          README.read_text())
    goal = EsGoal(pose=[float(v) for v in re.search(r'"goal": \[(.*?)\]', query)[1].split(",")])
    assert '"table": "default"' in query
    table = EsTableJob()
    for obj in table.objects:
        answer = lookup(table, EsScene(object=obj), goal)
        assert not answer.extrapolated and answer.nearest_goal_distance == 0, answer


def test_one_box_and_one_goal_would_extrapolate_the_readme_apply() -> None:
    """Why the default spans two boxes and five goals: one entry covers only itself."""
    (apply,) = [a for a in readme_submits("es_apply") if a.table == "default"]
    single = EsTableJob(objects=[ObjectSpec()], goals=[EsGoal(pose=(25, 0, 0, 0, 0, 0))])
    assert lookup(single, apply.scene, apply.goal).extrapolated
    assert apply.scene.hand == HandSpec()
