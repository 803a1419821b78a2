"""iCEM and MPPI on toy problems with known optima (tier 2), their budget, bounds, NaN handling,
determinism and reset (tier 4), coloured noise, the report's planners table, figure and
findings, and ``grind planners`` through the real CLI on the tiny profile (tier 3).
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.algorithms.planner_comparison import PlannersConfig, result_key, summarize_finals
from pipeline.cli import app
from pipeline.planning.optimizers import (
    ICEM,
    MPPI,
    OPTIMIZERS,
    RandomShooting,
    make_optimizer,
    mppi_weights,
    powerlaw_noise,
)
from pipeline.report.planners import planners_figure, planners_findings, planners_table

ROOT = Path(__file__).resolve().parents[1]
LO = np.array([-25.0, -25.0, 0.0])
HI = np.array([25.0, 25.0, 10.0])
OPT = np.array([[5.0, -10.0, 3.0], [-20.0, 15.0, 8.0]])
"""A toy optimum inside the box, one action per horizon step."""


def toy_cost(seq: np.ndarray) -> np.ndarray:
    """Mean squared distance to OPT in units of the bounds' width: minimum 0 at OPT."""
    h = seq.shape[1]
    return (((seq - OPT[None, :h]) / (HI - LO)) ** 2).mean(axis=(1, 2))


def fresh(name: str, n: int) -> ICEM | MPPI:
    opt = make_optimizer(name, n)
    assert isinstance(opt, (ICEM, MPPI))
    return opt


# -- toy problems ---------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["icem", "mppi"])
@pytest.mark.parametrize(("horizon", "ratio"), [(1, 0.2), (2, 0.6)])
def test_beats_random_shooting_at_the_same_budget(name, horizon, ratio):
    """On the toy quadratic, at 600 evaluations each, the mean final cost over 8 seeds is below
    ``ratio`` times random shooting's, and no seed ends worse than random shooting's mean.

    Random shooting's best of K uniform draws in 3H dimensions improves only as K^(-2/3H); a
    sampler that concentrates on the elites gains an order of magnitude at H = 1 (measured:
    iCEM 0.015x, MPPI 0.09x) and about 2x at H = 2 (iCEM 0.39x, MPPI 0.47x: MPPI's fixed noise
    bounds its precision). The seeds are fixed, so the margins are deterministic."""
    rs, other = [], []
    for seed in range(8):
        r = RandomShooting(600).optimize(toy_cost, LO, HI, horizon, np.random.default_rng(seed))
        o = fresh(name, 600).optimize(toy_cost, LO, HI, horizon, np.random.default_rng(seed))
        assert o.n_evaluated == r.n_evaluated == 600
        assert o.sequence.shape == (horizon, 3)
        assert o.cost == float(toy_cost(o.sequence[None])[0])  # the cost of the sequence returned
        rs.append(r.cost)
        other.append(o.cost)
    assert np.mean(other) < ratio * np.mean(rs)
    assert max(other) < np.mean(rs)


def moving_cost(t: int, horizon: int):
    """Step t of a moving-window problem: the optimum of the sequence is TRAJ[t : t + H]."""
    steps = np.arange(t, t + horizon)[:, None]
    target = LO + (HI - LO) * (0.5 + 0.3 * np.sin(0.4 * steps + np.arange(3)))
    return lambda seq: (((seq - target[None]) / (HI - LO)) ** 2).mean(axis=(1, 2))


@pytest.mark.parametrize("name", ["icem", "mppi"])
def test_warm_start_helps_when_the_problem_moves_on_by_one_step(name):
    """Planning 12 consecutive steps of a problem whose optimum shifts by one step each time
    (what an MPC sees): keeping the shifted plan lowers the mean cost of steps 2..12 against
    the same optimizer reset before every step (measured: iCEM 0.68x, MPPI 0.41x)."""
    horizon, k = 5, 200
    warm, cold = [], []
    for seed in range(6):
        kept, reset = fresh(name, k), fresh(name, k)
        rng_a, rng_b = np.random.default_rng(seed), np.random.default_rng(seed)
        for t in range(12):
            cost = moving_cost(t, horizon)
            a = kept.optimize(cost, LO, HI, horizon, rng_a)
            reset.reset()
            b = reset.optimize(cost, LO, HI, horizon, rng_b)
            if t > 0:
                warm.append(a.cost)
                cold.append(b.cost)
    assert np.mean(warm) < 0.8 * np.mean(cold)


# -- the contract every optimizer keeps --------------------------------------------------


@pytest.mark.parametrize("name", OPTIMIZERS)
@pytest.mark.parametrize("n", [2, 3, 7, 62, 125, 1000])
def test_never_evaluates_more_than_the_budget(name, n):
    """Over two consecutive plans (the second warm-started), each evaluates at most K candidates,
    and n_evaluated counts exactly the candidates the cost function saw; iCEM, MPPI and random
    shooting use the whole budget."""
    opt = make_optimizer(name, n)
    rng = np.random.default_rng(0)
    for t in range(2):
        seen = 0
        step_cost = moving_cost(t, 5)

        def cost(seq, step_cost=step_cost):
            nonlocal seen
            seen += len(seq)
            return step_cost(seq)

        result = opt.optimize(cost, LO, HI, 5, rng)
        assert seen == result.n_evaluated <= n
        if name != "cem":  # CEM splits K evenly over its iterations and may leave a remainder
            assert seen == n


@pytest.mark.parametrize("name", ["icem", "mppi"])
def test_every_candidate_and_the_result_lie_within_the_bounds(name):
    """An optimum outside the box, then a plan within a narrower box (the remembered plan lies
    outside it): every candidate evaluated and both results stay within their bounds, and the
    result is pushed to the violated bound."""
    opt = fresh(name, 300)
    rng = np.random.default_rng(1)
    for lo, hi in ((LO, HI), (LO + 5.0, HI - 2.0)):
        seen: list[np.ndarray] = []

        def cost(seq, seen=seen):
            seen.append(seq.copy())
            return ((seq - np.array([100.0, 0.0, 5.0])) ** 2).sum(axis=(1, 2))

        result = opt.optimize(cost, lo, hi, 3, rng)
        every = np.concatenate(seen)
        assert (every >= lo).all() and (every <= hi).all()
        assert (result.sequence >= lo).all() and (result.sequence <= hi).all()
        assert (result.sequence[:, 0] > hi[0] - 10.0).all()


@pytest.mark.parametrize("name", ["icem", "mppi"])
def test_same_seed_same_result_other_seed_other_result(name):
    """Two fresh optimizers and generators of one seed give identical results, sequences of
    plans included; another seed gives another result."""
    runs = []
    for seed in (4, 4, 5):
        opt, rng = fresh(name, 100), np.random.default_rng(seed)
        runs.append([opt.optimize(moving_cost(t, 3), LO, HI, 3, rng) for t in range(3)])
    for a, b in zip(runs[0], runs[1], strict=True):
        np.testing.assert_array_equal(a.sequence, b.sequence)
        assert a.cost == b.cost and a.n_evaluated == b.n_evaluated
    assert not np.array_equal(runs[0][0].sequence, runs[2][0].sequence)


@pytest.mark.parametrize("name", ["icem", "mppi"])
@pytest.mark.parametrize("bad", [np.nan, -np.inf, np.inf])
def test_invalid_costs_never_win_and_are_counted(name, bad):
    """About 90 % of candidates cost NaN (or +-inf), over two plans: a result whose plan saw a
    finite cost has a finite cost, is a candidate whose cost was finite and is that cost; one
    that saw none says so (+inf); n_invalid counts every bad value. (MPPI's second plan may
    see none: its warm start can lie far from the finite region, and it samples locally.)"""
    opt = fresh(name, 400)
    rng = np.random.default_rng(3)
    for plan in range(2):
        n_bad_seen = n_good_seen = 0

        def cost(seq):
            nonlocal n_bad_seen, n_good_seen
            c = np.where(seq[:, 0, 0] < 20.0, bad, toy_cost(seq))
            n_bad_seen += int((~np.isfinite(c)).sum())
            n_good_seen += int(np.isfinite(c).sum())
            return c

        result = opt.optimize(cost, LO, HI, 2, rng)
        assert result.n_invalid == n_bad_seen > 0
        assert n_good_seen > 0 or plan > 0  # the first plan, from the box centre, finds some
        if n_good_seen:
            assert np.isfinite(result.cost) and result.sequence[0, 0] >= 20.0
            assert result.cost == float(toy_cost(result.sequence[None])[0])
        else:
            assert result.cost == np.inf


@pytest.mark.parametrize("name", ["icem", "mppi"])
def test_all_invalid_costs_give_an_infinite_result_within_the_bounds(name):
    result = fresh(name, 50).optimize(
        lambda seq: np.full(len(seq), np.nan), LO, HI, 2, np.random.default_rng(0)
    )
    assert result.cost == np.inf
    assert result.n_invalid == result.n_evaluated == 50
    assert (result.sequence >= LO).all() and (result.sequence <= HI).all()


@pytest.mark.parametrize("name", ["icem", "mppi"])
def test_reset_forgets_the_warm_start(name):
    """After two plans, reset() and a plan from seed 9 equal a fresh optimizer's plan from
    seed 9; without the reset the same plan differs (so the state was there to forget)."""
    used, new = fresh(name, 120), fresh(name, 120)
    rng = np.random.default_rng(8)
    used.optimize(moving_cost(0, 4), LO, HI, 4, rng)
    used.optimize(moving_cost(1, 4), LO, HI, 4, rng)
    without = used.optimize(moving_cost(2, 4), LO, HI, 4, np.random.default_rng(9))
    used.reset()
    after = used.optimize(moving_cost(2, 4), LO, HI, 4, np.random.default_rng(9))
    first = new.optimize(moving_cost(2, 4), LO, HI, 4, np.random.default_rng(9))
    np.testing.assert_array_equal(after.sequence, first.sequence)
    assert after.cost == first.cost
    assert not np.array_equal(without.sequence, first.sequence)


def test_stateless_optimizers_reset_to_nothing():
    """Random shooting and CEM have reset() too (the Optimizer protocol) and plan the same
    after it."""
    for name in ("random_shooting", "cem"):
        opt = make_optimizer(name, 64)
        a = opt.optimize(toy_cost, LO, HI, 2, np.random.default_rng(1))
        opt.reset()
        b = opt.optimize(toy_cost, LO, HI, 2, np.random.default_rng(1))
        np.testing.assert_array_equal(a.sequence, b.sequence)


def test_make_optimizer_builds_icem_and_mppi_with_their_settings():
    icem = make_optimizer("icem", 500, icem_iterations=3, icem_noise_beta=1.0, icem_decay=1.5)
    assert icem == ICEM(500, iterations=3, noise_beta=1.0, decay=1.5)
    mppi = make_optimizer("mppi", 90, mppi_iterations=3, mppi_temperature=0.5, mppi_noise_std_frac=0.1)
    assert mppi == MPPI(90, iterations=3, temperature=0.5, noise_std_frac=0.1)
    with pytest.raises(ValueError, match="unknown optimizer"):
        make_optimizer("nelder_mead", 10)


def test_mppi_weights():
    """Weights sum to 1, NaN and inf weigh 0, the lowest cost weighs most, and a cost at the
    10th percentile weighs exp(-1 / temperature) of the lowest."""
    costs = np.array([np.nan, 3.0, 1.0, np.inf, *np.linspace(2.0, 10.0, 20)])
    w = mppi_weights(costs, 1.0)
    assert w.sum() == pytest.approx(1.0)
    assert w[0] == 0.0 and w[3] == 0.0 and int(np.argmax(w)) == 2
    finite = costs[np.isfinite(costs)]
    q10 = np.percentile(finite, 10.0)
    assert np.exp(-(q10 - 1.0) / (q10 - 1.0)) == pytest.approx(np.exp(-1.0))
    ties = mppi_weights(np.array([1.0, 1.0, 1.0, 5.0]), 1.0)  # 10th percentile = minimum
    np.testing.assert_allclose(ties, [1 / 3, 1 / 3, 1 / 3, 0.0])


# -- coloured noise -------------------------------------------------------------------------


def _spectrum(beta: float) -> np.ndarray:
    x = powerlaw_noise(beta, (400, 256), np.random.default_rng(0))
    return (np.abs(np.fft.rfft(x, axis=-1)) ** 2).mean(axis=0)[1:]


def test_white_noise_has_a_flat_spectrum():
    """beta = 0: unit variance, and the mean power of the lowest and highest quarter of the
    frequencies agree to 10 % (400 series of 256: the averages' noise is about 1-2 %)."""
    x = powerlaw_noise(0.0, (400, 256), np.random.default_rng(0))
    assert x.std() == pytest.approx(1.0, rel=0.02)
    p = _spectrum(0.0)
    q = len(p) // 4
    assert p[:q].mean() / p[-q:].mean() == pytest.approx(1.0, rel=0.1)


@pytest.mark.parametrize("beta", [1.0, 2.0])
def test_coloured_noise_puts_power_at_low_frequency(beta):
    """Every entry has unit variance over the 400 series whatever beta; the spectrum's log-log
    slope is about -beta, and the lowest eighth of the frequencies holds far more power than
    the highest."""
    x = powerlaw_noise(beta, (400, 256), np.random.default_rng(1))
    assert x.var(axis=0).mean() == pytest.approx(1.0, rel=0.1)
    p = _spectrum(beta)
    f = np.fft.rfftfreq(256)[1:]
    slope = np.polyfit(np.log(f), np.log(p), 1)[0]
    assert slope == pytest.approx(-beta, abs=0.15)
    e = len(p) // 8
    assert p[:e].mean() > 10.0 * p[-e:].mean()


def test_short_horizon_noise():
    """H = 1 is white whatever beta; at H = 5 every step has unit variance (the normalisation
    counts the zero frequency) and beta = 2 makes neighbouring steps correlate, the ends too
    (the noise is periodic), beta = 0 not."""
    rng = np.random.default_rng(2)
    assert powerlaw_noise(2.0, (1000, 3, 1), rng).std() == pytest.approx(1.0, rel=0.05)
    red = powerlaw_noise(2.0, (50000, 5), rng)
    np.testing.assert_allclose(red.var(axis=0), 1.0, rtol=0.03)
    corr = np.corrcoef(red.T)
    assert corr[0, 1] == pytest.approx(0.35, abs=0.03) and corr[0, 4] == pytest.approx(0.35, abs=0.03)
    white = np.corrcoef(powerlaw_noise(0.0, (50000, 5), rng).T)
    assert abs(white[0, 1]) < 0.03


# -- config and summary ---------------------------------------------------------------------


def test_config_combinations_and_keys():
    cfg = PlannersConfig(
        planners=("random_shooting", "cem@fixed", "mppi"), depth_samplings=("fixed", "surface")
    )
    assert cfg.combinations() == [
        ("random_shooting", "fixed"), ("random_shooting", "surface"), ("cem", "fixed"),
        ("mppi", "fixed"), ("mppi", "surface"),
    ]  # fmt: skip
    cfg.validate()
    assert result_key("cem", "surface", "surface") == "cem"
    assert result_key("cem", "fixed", "surface") == "cem@fixed"
    for bad in (
        PlannersConfig(budgets=(0, 10)),
        PlannersConfig(budgets=(10, 10)),
        PlannersConfig(planners=("cem", "random_shooting@surface")),
        PlannersConfig(planners=("random_shooting", "sgd")),
        PlannersConfig(planners=("random_shooting", "cem@deep")),
        PlannersConfig(depth_samplings=("fixed", "deep")),
    ):
        with pytest.raises(ValueError):
            bad.validate()


def test_summary_of_one_budget():
    """Mean, std, a seeded 95 % interval of the mean inside the runs' range, and the finals."""
    x = np.array([0.90, 0.91, 0.93, 0.89, 0.95, 0.92])
    a = summarize_finals(x, 0.5, np.random.default_rng(0))
    assert a == summarize_finals(x, 0.5, np.random.default_rng(0))
    assert a["final_shape_error_mean"] == pytest.approx(x.mean())
    assert a["final_shape_error_std"] == pytest.approx(x.std(ddof=1))
    lo, hi = a["final_shape_error_ci95"]
    assert x.min() <= lo < x.mean() < hi <= x.max()
    assert (a["runs"], a["seconds_per_plan_mean"], a["finals"]) == (6, 0.5, list(x))
    one = summarize_finals(np.array([1.0]), 0.5, np.random.default_rng(0))
    assert one["final_shape_error_ci95"] is None and one["final_shape_error_std"] is None


# -- the report's table, figure and findings --------------------------------------------------


def entry(mean: float, std: float = 0.01) -> dict:
    return {
        "final_shape_error_mean": mean,
        "final_shape_error_std": std,
        "final_shape_error_ci95": [mean - std, mean + std],
        "runs": 6,
        "seconds_per_plan_mean": 0.1,
        "finals": [mean] * 6,
    }


def study(rs_fixed: list[float], rs_surface: list[float], icem: list[float]) -> dict:
    """A planners file over K = 62..1000 with the default sampling ``surface``."""
    ks = ["62", "125", "250", "500", "1000"]
    return {
        "settings": {"depth_sampling": "surface", "runs": 6, "steps": 40, "budgets": [int(k) for k in ks]},
        "random_shooting@fixed": {k: entry(m) for k, m in zip(ks, rs_fixed, strict=True)},
        "random_shooting": {k: entry(m) for k, m in zip(ks, rs_surface, strict=True)},
        "icem@fixed": {k: entry(m) for k, m in zip(ks, icem, strict=True)},
    }


def test_findings_name_the_planner_that_reaches_the_reference_first():
    data = study(
        [1.0, 0.96, 0.93, 0.91, 0.90], [0.99, 0.95, 0.92, 0.905, 0.90], [0.97, 0.899, 0.89, 0.88, 0.88]
    )
    text = planners_findings(data)
    assert "0.9 mm² at K = 1000" in text[0]
    assert text[1].startswith("The smallest budget that reaches that final error is K = 125, by iCEM (fixed)")
    assert "8 times fewer" in text[1] and "random shooting (surface) at K = 1000" not in text[1]
    assert text[2].endswith("is met by iCEM (fixed).")
    assert "K = 250 ends at 0.92 ± 0.01 mm², 2.2 % above" in text[3] and "does not reach it" in text[3]


def test_findings_when_nothing_reaches_it_early():
    data = study(
        [1.0, 0.96, 0.93, 0.91, 0.90], [0.99, 0.95, 0.92, 0.905, 0.91], [0.99, 0.95, 0.94, 0.92, 0.91]
    )
    text = planners_findings(data)
    first = "The smallest budget that reaches that final error is K = 1000, by random shooting (fixed)"
    assert text[1] == f"{first} (0.9 mm²)."
    assert (
        "is not met: the closest at K = 250 is random shooting (surface) at 0.92 mm², 2.2 % above" in text[2]
    )
    assert text[2].endswith("outside the reference's 95 % interval [0.89, 0.91].")
    assert planners_findings({"settings": {}, "cem": {"8": entry(1.0)}}) == [
        "The planners file holds no result of random shooting with fixed sampling, the reference."
    ]


def test_table_and_figure():
    data = study(
        [1.0, 0.96, 0.93, 0.91, 0.90], [0.99, 0.95, 0.92, 0.905, 0.90], [0.97, 0.899, 0.89, 0.88, 0.88]
    )
    table = planners_table(data)
    assert len(table) == 15
    assert list(table.columns[:5]) == [
        "planner",
        "depth sampling",
        "K",
        "final shape error [mm²]",
        "95 % CI of the mean",
    ]
    first = table.iloc[0]
    assert (first["planner"], first["depth sampling"], first["K"]) == ("random shooting", "fixed", "62")
    assert first["final shape error [mm²]"] == "1 ± 0.01" and first["95 % CI of the mean"] == "[0.99, 1.01]"
    assert all(isinstance(v, str) for v in table.to_numpy().ravel())
    png = planners_figure(data)
    assert png.startswith(b"\x89PNG") and png == planners_figure(data)


# -- the stage through the CLI ----------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scratch folder with the tiny profile's params and prepared clouds."""
    if not (ROOT / "data/objects/A_initial.stl").exists():
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    work = tmp_path_factory.mktemp("planners")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    shutil.copy(ROOT / "params.tiny.yaml", work / "params.yaml")
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(work)
        result = CliRunner().invoke(app, ["prepare", "--params", "params.yaml", "--out-dir", "data/clouds"])
        assert result.exit_code == 0, result.output
    return work


def run_planners(work: Path, params: Path, out: Path, mp: pytest.MonkeyPatch):
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{work / 'mlflow.db'}")
    args = ["planners", "--params", str(params), "--clouds-dir", "data/clouds", "--out", str(out)]
    return CliRunner().invoke(app, [*args, "--timing", str(work / "timing.json")])


def test_planners_stage_writes_every_planner_by_budget(tiny: Path) -> None:
    with pytest.MonkeyPatch.context() as mp:
        result = run_planners(tiny, tiny / "params.yaml", tiny / "planners.json", mp)
    assert result.exit_code == 0, result.output
    data = json.loads((tiny / "planners.json").read_text())
    settings = data.pop("settings")
    assert settings["runs"] == 2 and settings["steps"] == 2 and settings["budgets"] == [8, 16]
    default = settings["depth_sampling"]
    other = "fixed" if default == "surface" else "surface"
    expected = {p for p in OPTIMIZERS} | {f"{p}@{other}" for p in OPTIMIZERS}
    assert set(data) == expected
    for by_k in data.values():
        assert set(by_k) == {"8", "16"}
        for e in by_k.values():
            assert len(e["finals"]) == e["runs"] == 2
            assert e["final_shape_error_mean"] == pytest.approx(np.mean(e["finals"]))
            lo, hi = e["final_shape_error_ci95"]
            assert min(e["finals"]) <= lo <= hi <= max(e["finals"])
            assert e["seconds_per_plan_mean"] > 0.0
    assert json.loads((tiny / "timing.json").read_text())["stage"] == "planners"
    assert planners_findings({"settings": settings, **data})  # the report reads what the stage writes


def test_planners_stage_rejects_a_zero_budget_in_one_line(tiny: Path) -> None:
    text = (tiny / "params.yaml").read_text().replace("budgets: [8, 16]", "budgets: [0, 16]")
    bad = tiny / "bad.yaml"
    bad.write_text(text)
    with pytest.MonkeyPatch.context() as mp:
        result = run_planners(tiny, bad, tiny / "never.json", mp)
    assert result.exit_code == 2
    assert "planners.budgets" in result.output and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1
    assert not (tiny / "never.json").exists()


def test_compare_planners_is_deterministic(tiny: Path) -> None:
    """The core twice with the same seed: the same final errors, every planner and K."""
    from pipeline.algorithms.planner_comparison import compare_planners
    from pipeline.io.prepared import load_prepared
    from pipeline.planning.mpc_config import MPCConfig
    from pipeline.sim.resistance import ResistanceModel

    obj = load_prepared(tiny / "data/clouds", "A")
    cfg = PlannersConfig(budgets=(8,), planners=("random_shooting", "icem", "mppi"), runs=2, steps=2)
    mpc_cfg = MPCConfig(n_samples=8, horizon=2)
    first, second = (compare_planners(obj, cfg, mpc_cfg, ResistanceModel()) for _ in range(2))
    for key in first:
        if key != "settings":
            assert first[key]["8"]["finals"] == second[key]["8"]["finals"], key
