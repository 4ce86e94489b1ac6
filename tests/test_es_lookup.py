"""Section 2.2's table lookup and section 2's primitive algebra, through a real SQLite store."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from methods.errors import LookupFailed
from methods.es.lookup import combine_commands, interpolate
from schemas.errors import ErrorCode
from schemas.es import EsPrimitiveData, ObjectSpec
from schemas.es_lookup import EsLookupQuery
from schemas.store import Primitive, Provenance
from services.store.db import PrimitiveDB
from services.store.lookups import LOOKUPS

J_DIM = 16
OBJECTS = [ObjectSpec(name="small", size_mm=(50, 30, 40)), ObjectSpec(name="box"),
           ObjectSpec(name="big", size_mm=(80, 60, 40))]
CONFIGS = [np.full(J_DIM, 0.2), np.full(J_DIM, 0.3), np.full(J_DIM, 0.9)]  # "big" is far away
GOALS = [[25.0, 0, 0, 0, 0, 0], [-25.0, 0, 0, 0, 0, 0], [0, 25.0, 0, 0, 0, 0]]


def command(i: int, j: int) -> list[float]:
    return np.random.default_rng(10 * i + j).normal(0, 0.2, 6).tolist()


def entry(i: int, j: int, f: float = -10.0, table: str = "t") -> EsPrimitiveData:
    return EsPrimitiveData(table=table, object=OBJECTS[i], hand_config=CONFIGS[i].tolist(),
                           goal=GOALS[j], command=command(i, j), final_perception=[0.0] * 10,
                           f=f, generations=50, trials=151, reached=True)


def table(rows: range = range(3), goals: range = range(3),
          skip: tuple[tuple[int, int], ...] = ()) -> list[tuple[str, EsPrimitiveData]]:
    return [(f"p{i}{j}", entry(i, j)) for i in rows for j in goals if (i, j) not in skip]


def test_exact_at_the_tables_own_entries() -> None:
    entries = table()
    for i in range(3):
        for j in range(3):
            answer = interpolate(entries, CONFIGS[i], GOALS[j])
            assert np.allclose(answer.command, command(i, j))
            top = max(answer.neighbours, key=lambda n: n.weight)
            assert top.primitive_id == f"p{i}{j}" and top.weight == pytest.approx(1.0)
            assert top.config_distance == pytest.approx(0, abs=1e-12) and top.goal_distance == 0


def test_midpoints_give_the_mean_of_the_neighbouring_commands() -> None:
    entries = table()
    mid_j = (CONFIGS[0] + CONFIGS[1]) / 2
    mid_g = np.add(GOALS[0], GOALS[1]) / 2  # the origin: g_0 and g_1 are its two nearest
    assert np.allclose(interpolate(entries, mid_j, GOALS[0]).command,
                       np.mean([command(0, 0), command(1, 0)], axis=0))
    assert np.allclose(interpolate(entries, CONFIGS[1], mid_g).command,
                       np.mean([command(1, 0), command(1, 1)], axis=0))
    both = interpolate(entries, mid_j, mid_g)
    assert np.allclose(both.command, np.mean([command(i, j) for i in (0, 1) for j in (0, 1)],
                                             axis=0))
    assert sorted(n.primitive_id for n in both.neighbours) == ["p00", "p01", "p10", "p11"]
    assert all(n.weight == pytest.approx(0.25) for n in both.neighbours)


def test_weights_follow_the_other_neighbours_distance() -> None:
    """A quarter of the way from j_0 to j_1: weights 3/4 and 1/4 (linear interpolation)."""
    quarter = CONFIGS[0] + (CONFIGS[1] - CONFIGS[0]) / 4
    answer = interpolate(table(), quarter, GOALS[2])
    assert np.allclose(answer.command, 0.75 * np.array(command(0, 2))
                       + 0.25 * np.array(command(1, 2)))


def test_one_configuration_or_one_goal_degenerates_to_one_neighbour_on_that_axis() -> None:
    one_row = table(rows=range(1, 2))
    answer = interpolate(one_row, CONFIGS[2], np.add(GOALS[0], GOALS[1]) / 2)
    assert np.allclose(answer.command, np.mean([command(1, 0), command(1, 1)], axis=0))
    far = float(np.linalg.norm(CONFIGS[2] - CONFIGS[1]))
    assert [n.config_distance for n in answer.neighbours] == pytest.approx([far, far])
    one_goal = table(goals=range(2, 3))
    answer = interpolate(one_goal, (CONFIGS[0] + CONFIGS[1]) / 2, GOALS[0])
    assert np.allclose(answer.command, np.mean([command(0, 2), command(1, 2)], axis=0))
    single = interpolate(table(rows=range(1), goals=range(1)), CONFIGS[2], GOALS[2])
    assert np.allclose(single.command, command(0, 0)) and len(single.neighbours) == 1


def test_missing_cells_are_left_out_and_the_weights_renormalised() -> None:
    entries = table(skip=((1, 1),))
    mid_j, mid_g = (CONFIGS[0] + CONFIGS[1]) / 2, np.add(GOALS[0], GOALS[1]) / 2
    answer = interpolate(entries, mid_j, mid_g)
    assert sorted(n.primitive_id for n in answer.neighbours) == ["p00", "p01", "p10"]
    assert np.allclose(answer.command, np.mean([command(0, 0), command(0, 1), command(1, 0)],
                                               axis=0))
    on_the_hole = interpolate(entries, CONFIGS[1], GOALS[1])  # every present weight is 0
    assert np.isclose(sum(n.weight for n in on_the_hole.neighbours), 1.0)
    assert "p11" not in {n.primitive_id for n in on_the_hole.neighbours}


def test_duplicate_cells_keep_the_best_entry() -> None:
    worse = entry(0, 0, f=-500.0).model_copy(update={"command": [9.0] * 6})
    answer = interpolate([("bad", worse), *table()], CONFIGS[0], GOALS[0])
    assert np.allclose(answer.command, command(0, 0))


def test_dimensions_that_do_not_fit_are_rejected_naming_the_field() -> None:
    entries = table()
    with pytest.raises(LookupFailed) as exc:
        interpolate(entries, [0.0] * 4, GOALS[0])
    assert exc.value.error.field == "hand_config" and "16" in exc.value.error.message
    with pytest.raises(LookupFailed) as exc:
        interpolate(entries, CONFIGS[0], [25.0, 0, 0])
    assert exc.value.error.field == "goal"
    mixed = [*entries, ("odd", entry(0, 0).model_copy(update={"hand_config": [0.1] * 4}))]
    with pytest.raises(LookupFailed) as exc:
        interpolate(mixed, CONFIGS[0], GOALS[0])
    assert exc.value.error.field == "table"
    with pytest.raises(LookupFailed) as exc:
        interpolate([], CONFIGS[0], GOALS[0])
    assert exc.value.error.code == ErrorCode.NOT_FOUND


def test_store_handler_reads_its_table_from_sqlite(tmp_path: Path) -> None:
    db = PrimitiveDB(tmp_path / "store.sqlite")
    prov = Provenance(job_id="j-1", job_kind="es_table", created_at=time.time())
    for pid, data in table():
        db.put(Primitive(id=pid, table="t", quality=data.f, provenance=prov, data=data))
    db.put(Primitive(id="other", table="elsewhere", provenance=prov,
                     data=entry(0, 0, table="elsewhere").model_copy(
                         update={"command": [5.0] * 6})))
    handler = LOOKUPS["es_table"]
    answer = handler(EsLookupQuery(table="t", hand_config=CONFIGS[0].tolist(), goal=GOALS[0]),
                     db)
    assert np.allclose(answer.command, command(0, 0))
    with pytest.raises(LookupFailed) as exc:
        handler(EsLookupQuery(table="empty", hand_config=CONFIGS[0].tolist(), goal=GOALS[0]), db)
    assert exc.value.error.field == "table" and exc.value.error.code == ErrorCode.NOT_FOUND
    db.close()


def test_combine_commands_scales_adds_and_subtracts() -> None:
    up, right = [0.1, 0.0, 0.2], [0.0, 0.3, -0.1]
    assert np.allclose(combine_commands([up, right], [2.0, -1.0]), [0.2, -0.3, 0.5])
    with pytest.raises(ValueError):
        combine_commands([up, [1.0]], [1.0, 1.0])
    with pytest.raises(ValueError):
        combine_commands([up], [1.0, 2.0])
