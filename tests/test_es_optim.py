"""The modified ES of section 2.2 and its peers behind one ask/tell interface (pure numpy)."""

from __future__ import annotations

import base64
import json
import sys
import types
from collections.abc import Callable

import numpy as np
import pytest

from methods.es.optim import CmaES, ModifiedES, OnePlusOneES, Optimizer, cma_es, create, restore
from methods.es.optim.base import STEP_BOUNDS
from schemas.es import OptimizerSpec

DIM = 6
NOISE = 0.013  # perception noise per element: the noise floor is ~1/10 of THRESHOLD
THRESHOLD = 0.01  # true loss |x - x*|^2 to reach
BUDGET = 900  # evaluations


def optimum(seed: int) -> np.ndarray:
    return np.random.default_rng(1000 + seed).uniform(-1, 1, DIM)


def noisy_loss(x: np.ndarray, x_star: np.ndarray, rng: np.random.Generator) -> float:
    """|x - x* + e|^2 with e ~ N(0, NOISE^2 I): squared error of a noisy perception."""
    return float(np.sum((x - x_star + NOISE * rng.standard_normal(DIM)) ** 2))


def evals_to_threshold(opt: Optimizer, seed: int) -> int | None:
    """Evaluations until the recommendation's true loss is under THRESHOLD (None: never)."""
    x_star, rng, evals = optimum(seed), np.random.default_rng(seed + 77), 0
    while evals < BUDGET and not opt.stop():
        xs = opt.ask()
        opt.tell(xs, [noisy_loss(x, x_star, rng) for x in xs])
        evals += len(xs)
        if np.sum((opt.recommend() - x_star) ** 2) <= THRESHOLD:
            return evals
    return None


def random_search_true_loss(seed: int) -> float:
    """True loss of the best-measured of BUDGET uniform samples around the optimum's box."""
    x_star, rng = optimum(seed), np.random.default_rng(seed + 77)
    xs = rng.uniform(-1.5, 1.5, (BUDGET, DIM))
    measured = [noisy_loss(x, x_star, rng) for x in xs]
    return float(np.sum((xs[int(np.argmin(measured))] - x_star) ** 2))


def modified(seed: int, **kw: float) -> ModifiedES:
    return ModifiedES(np.zeros(DIM), 0.1, 0.1, max_generations=10_000, rng=seed, **kw)


@pytest.mark.parametrize("seed", range(5))
def test_modified_es_reaches_a_threshold_random_search_does_not(seed: int) -> None:
    evals = evals_to_threshold(modified(seed), seed)
    assert evals is not None and evals <= BUDGET
    assert random_search_true_loss(seed) > 10 * THRESHOLD


def test_plain_one_plus_one_keeps_lucky_parents_under_noise() -> None:
    """Without re-executing the parent, a lucky over-valued parent stalls the (1+1)-ES."""
    reached_mes = sum(evals_to_threshold(modified(s), s) is not None for s in range(5))
    reached_11 = sum(evals_to_threshold(OnePlusOneES(np.zeros(DIM), 0.1, max_generations=10_000,
                                                     rng=s), s) is not None for s in range(5))
    assert reached_mes == 5
    assert reached_11 <= 2


def test_cma_reaches_the_threshold_behind_the_same_interface() -> None:
    for seed in range(3):
        opt = CmaES(np.zeros(DIM), 0.1, max_generations=10_000, rng=seed)
        assert isinstance(opt, Optimizer)
        assert len(opt.ask()) == 3
        assert evals_to_threshold(opt, seed) is not None


def test_one_plus_one_converges_without_noise() -> None:
    opt = OnePlusOneES(np.zeros(DIM), 0.1, max_generations=300, rng=0)
    assert isinstance(opt, Optimizer)
    x_star = optimum(0)
    while not opt.stop():
        xs = opt.ask()
        opt.tell(xs, [float(np.sum((x - x_star) ** 2)) for x in xs])
    assert np.sum((opt.recommend() - x_star) ** 2) < 1e-4


def test_sigma_and_lambda_grow_on_a_linear_slope() -> None:
    """On f linear, half the mutations succeed (> 1/5): sigma * c_d every generation, up to
    the bound."""
    es = ModifiedES(np.zeros(DIM), 0.01, 0.01, max_generations=10_000, rng=0)
    slope = np.arange(1.0, DIM + 1)
    for _ in range(20):
        xs = es.ask()
        es.tell(xs, [float(slope @ x) for x in xs])
    assert es.sigma > 10 * 0.01
    assert es.lam > 10 * 0.01
    for _ in range(40):
        xs = es.ask()
        es.tell(xs, [float(slope @ x) for x in xs])
    assert es.sigma == es.lam == STEP_BOUNDS[1]


def test_sigma_and_lambda_shrink_at_the_optimum() -> None:
    """At the optimum no candidate succeeds: both step lengths divide by c_d each generation."""
    es = ModifiedES(np.zeros(DIM), 0.1, 0.1, c_d=1.2, max_generations=100, rng=0)
    for _ in range(20):
        xs = es.ask()
        es.tell(xs, [float(np.sum(x**2)) for x in xs])
    assert es.sigma == pytest.approx(0.1 / 1.2**20)
    assert es.lam == pytest.approx(0.1 / 1.2**20)
    assert np.all(es.x == 0)


def test_ask_follows_the_mutation_and_extrapolation_equations() -> None:
    es = ModifiedES(np.ones(DIM), 0.1, 0.3, z0=np.arange(DIM, dtype=float) + 1, rng=3)
    x, x_m, x_e = es.ask()
    assert np.array_equal(x, np.ones(DIM))  # the parent is re-executed
    assert np.linalg.norm(x_e - x) == pytest.approx(0.3)  # x_e = x + lambda z/|z|
    assert np.allclose((x_e - x) / 0.3, es.z / np.linalg.norm(es.z))
    assert not np.allclose(x_m, x)


def test_z_update_when_the_parent_moves_and_not_otherwise() -> None:
    z0 = np.eye(DIM)[0]
    es = ModifiedES(np.zeros(DIM), 0.1, 0.1, alpha=0.25, z0=z0, rng=0)
    x, x_m, x_e = es.ask()
    es.tell([x, x_m, x_e], [1.0, 0.5, 2.0])  # the mutant wins
    step = (x_m - x) / np.linalg.norm(x_m - x)
    assert np.allclose(es.z, 0.25 * z0 + 0.75 * step)
    assert np.array_equal(es.x, x_m)
    z1, x1 = es.z.copy(), es.x.copy()
    xs = es.ask()
    es.tell(xs, [0.1, 0.5, 0.5])  # the parent stays: z unchanged
    assert np.array_equal(es.z, z1) and np.array_equal(es.x, x1)
    assert es.parent_loss == 0.1  # the re-executed parent's value replaces the old one


def test_success_rate_uses_a_fixed_window() -> None:
    es = ModifiedES(np.zeros(DIM), 0.1, 0.1, window=4, rng=0)
    for losses in ([1.0, 0.5, 2.0], [1.0, 2.0, 2.0], [1.0, 2.0, 2.0], [1.0, 2.0, 2.0]):
        sigma = es.sigma
        es.tell(es.ask(), losses)
    assert es.sigma == pytest.approx(sigma * 1.2)  # 1 success in 4 > 1/5
    sigma = es.sigma
    es.tell(es.ask(), [1.0, 2.0, 2.0])  # the success leaves the window: 0/4
    assert es.sigma == pytest.approx(sigma / 1.2)
    assert len(es.mutation_successes) == 4


def _sigmas_at_the_optimum(schedule: str, generations: int) -> list[float]:
    """sigma after each generation when no candidate ever succeeds (f = |x|^2 from x = 0)."""
    es = ModifiedES(np.zeros(DIM), 0.1, 0.1, c_d=1.2, window=4, schedule=schedule, rng=0)
    sigmas = []
    for _ in range(generations):
        xs = es.ask()
        es.tell(xs, [float(np.sum(x**2)) for x in xs])
        sigmas.append(es.sigma)
    return sigmas


def test_every_window_schedule_changes_steps_once_per_window() -> None:
    """Issue 14: with "every_window" the 1/5 rule acts after generations 4, 8, 12 (window 4)
    and leaves sigma alone in between; "every_generation" divides it every generation."""
    windowed = _sigmas_at_the_optimum("every_window", 12)
    assert windowed == pytest.approx([0.1 / 1.2 ** (g // 4) for g in range(1, 13)])
    literal = _sigmas_at_the_optimum("every_generation", 12)
    assert literal == pytest.approx([0.1 / 1.2**g for g in range(1, 13)])


def test_step_schedule_comes_from_the_spec_and_survives_a_checkpoint() -> None:
    rng = np.random.default_rng(0)
    for schedule in ("every_generation", "every_window"):
        opt = create(OptimizerSpec(step_schedule=schedule), [0.0] * DIM, rng, 1.0)
        assert isinstance(opt, ModifiedES) and opt.schedule == schedule
        assert restore(json.loads(json.dumps(opt.state()))).schedule == schedule  # type: ignore[attr-defined]
    old = create(OptimizerSpec(), [0.0] * DIM, rng, 1.0).state()
    del old["schedule"]  # a checkpoint written before the setting existed
    assert restore(old).schedule == "every_generation"  # type: ignore[attr-defined]
    with pytest.raises(ValueError, match="schedule"):
        ModifiedES(np.zeros(DIM), 0.1, 0.1, schedule="sometimes")
    with pytest.raises(ValueError, match="step_schedule"):
        OptimizerSpec.model_validate({"step_schedule": "sometimes"})


def test_failed_candidates_are_never_selected() -> None:
    es = modified(0)
    x, x_m, x_e = es.ask()
    es.tell([x, x_m, x_e], [1.0, float("inf"), float("nan")])
    assert np.array_equal(es.x, x)
    es.tell(es.ask(), [float("inf")] * 3)  # even the re-execution failed: keep its old value
    assert np.array_equal(es.x, x) and es.best_loss == 1.0
    x, x_m, x_e = es.ask()
    es.tell([x, x_m, x_e], [float("inf"), 1.5, 0.5])  # only candidates better than 1.0 win
    assert np.array_equal(es.x, x_e) and es.best_loss == 0.5


def test_stops_at_target_on_the_re_executed_parent_and_at_the_budget() -> None:
    es = ModifiedES(np.zeros(DIM), 0.1, 0.1, target=0.5, max_generations=3, rng=0)
    es.tell(es.ask(), [1.0, 0.2, 2.0])  # a lucky mutant: selected, not yet a stop
    assert es.stop() == {}
    es.tell(es.ask(), [0.4, 0.3, 2.0])  # re-executed, it holds: stop, keep it
    assert es.stop() == {"target": 0.4}
    budget = ModifiedES(np.zeros(DIM), 0.1, 0.1, max_generations=3, rng=0)
    for _ in range(3):
        assert not budget.stop()
        budget.tell(budget.ask(), [1.0, 1.0, 1.0])
    assert budget.stop() == {"max_generations": 3.0}


FACTORIES: dict[str, Callable[[int], Optimizer]] = {
    "modified_es": modified,
    "one_plus_one": lambda s: OnePlusOneES(np.zeros(DIM), 0.1, max_generations=10_000, rng=s),
    "cma": lambda s: CmaES(np.zeros(DIM), 0.1, max_generations=10_000, rng=s),
}


def drive(opt: Optimizer, generations: int, rng: np.random.Generator,
          x_star: np.ndarray) -> tuple[Optimizer, list[np.ndarray]]:
    asked = []
    for _ in range(generations):
        xs = opt.ask()
        asked.extend(xs)
        opt.tell(xs, [noisy_loss(x, x_star, rng) for x in xs])
    return opt, asked


@pytest.mark.parametrize("method", sorted(FACTORIES))
def test_checkpoint_mid_run_continues_identically(method: str) -> None:
    x_star = optimum(0)
    straight, asked = drive(FACTORIES[method](4), 40, np.random.default_rng(9), x_star)
    noise = np.random.default_rng(9)
    first, asked_a = drive(FACTORIES[method](4), 20, noise, x_star)
    resumed = restore(json.loads(json.dumps(first.state())))
    second, asked_b = drive(resumed, 20, noise, x_star)
    assert all(np.array_equal(a, b) for a, b in zip(asked, asked_a + asked_b, strict=True))
    assert np.array_equal(second.recommend(), straight.recommend())
    assert second.generation == straight.generation == 40


def test_a_cma_checkpoint_pickled_before_the_move_to_methods_continues(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Jobs' stored CMA pickles name the optimiser's randn class at its old module path."""
    x_star = optimum(0)
    straight, asked = drive(FACTORIES["cma"](4), 40, np.random.default_rng(9), x_star)
    noise = np.random.default_rng(9)
    first, asked_a = drive(FACTORIES["cma"](4), 20, noise, x_star)
    old = types.ModuleType(cma_es._OLD_MODULE)
    old._GeneratorRandn = cma_es._GeneratorRandn  # type: ignore[attr-defined]
    with monkeypatch.context() as m:
        for name in ("orchestrator.optim", cma_es._OLD_MODULE):
            m.setitem(sys.modules, name, old)
        m.setattr(cma_es._GeneratorRandn, "__module__", cma_es._OLD_MODULE)
        state = json.loads(json.dumps(first.state()))
    assert cma_es._OLD_MODULE.encode() in base64.b64decode(state["pickle"])
    second, asked_b = drive(restore(state), 20, noise, x_star)
    assert all(np.array_equal(a, b) for a, b in zip(asked, asked_a + asked_b, strict=True))
    assert np.array_equal(second.recommend(), straight.recommend())


@pytest.mark.parametrize("method", sorted(FACTORIES))
def test_same_seed_same_asks_other_seed_other_asks(method: str) -> None:
    a, b, c = FACTORIES[method](1), FACTORIES[method](1), FACTORIES[method](2)
    xa, xb, xc = a.ask(), b.ask(), c.ask()
    assert all(np.array_equal(u, v) for u, v in zip(xa, xb, strict=True))
    assert not np.array_equal(xa[-1], xc[-1])


def test_create_builds_each_method_from_its_spec() -> None:
    rng = np.random.default_rng(0)
    for method, cls in (("modified_es", ModifiedES), ("one_plus_one", OnePlusOneES),
                        ("cma", CmaES)):
        opt = create(OptimizerSpec(method=method, max_generations=2), [0.0] * DIM, rng, 1.0)
        assert isinstance(opt, cls)
        while not opt.stop():
            xs = opt.ask()
            opt.tell(xs, [5.0 + float(np.sum(x**2)) for x in xs])
        assert opt.generation == 2


@pytest.mark.parametrize("method", sorted(FACTORIES))
def test_step_sizes_stay_bounded_and_asks_finite_under_pure_noise(method: str) -> None:
    """Told only noise, the 1/5 rule would grow the steps by c_d a generation until the
    commands overflow (issue 13: non-finite after ~3,000 generations); bounded, they never do."""
    opt, rng = FACTORIES[method](3), np.random.default_rng(3)
    generations = 400 if method == "cma" else 5000
    for _ in range(generations):
        xs = opt.ask()
        assert all(np.isfinite(x).all() for x in xs)
        opt.tell(xs, list(rng.normal(0.0, 1.0, len(xs))))
    steps = ([opt.sigma, opt.lam] if isinstance(opt, ModifiedES)
             else [opt.sigma] if isinstance(opt, OnePlusOneES)
             else [float(opt._es.sigma * np.max(opt._es.sm.variances) ** 0.5)])
    assert all(STEP_BOUNDS[0] <= s <= STEP_BOUNDS[1] * (1 + 1e-9) for s in steps), steps
    assert np.abs(opt.recommend()).max() < 1e3
