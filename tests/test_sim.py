"""The virtual grinding cell: the resistance model's documented laws, the simulator's step,
its determinism for a seed, and the Gymnasium environment's contract."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from pipeline.geometry import chamfer, overcuts, psi_s, removal_features
from pipeline.sim import GrindingSimulator, ResistanceModel
from pipeline.sim.env import GrindingEnv

LOWER = np.array([-25.0, -25.0, 14.0])
UPPER = np.array([25.0, 25.0, 28.0])
INFO_KEYS = {
    "commanded_action",
    "actual_action",
    "deviation_mm",
    "features",
    "normal_force_n",
    "tangential_force_n",
    "protective_stop",
    "overcut",
    "shape_error",
}


def _features(v_geom, depth=None):
    """(K, 4) features with the given V_geom (and depth d, default 2 V); w, h arbitrary."""
    v = np.atleast_1d(np.asarray(v_geom, dtype=np.float64))
    d = v * 2.0 if depth is None else np.broadcast_to(depth, v.shape)
    return np.stack([v, np.full_like(v, 30.0), np.full_like(v, 25.0), d], axis=1)


def _actions(roll, n, pitch=0.0, z=15.0):
    """(n, 3) copies of one commanded action."""
    return np.tile(np.array([roll, pitch, z], dtype=np.float64), (n, 1))


# -- the resistance model -----------------------------------------------------------------


def test_normal_force_and_deviation_follow_the_documented_formula():
    """F_n = (k / S_g) V (1 + gamma V), F_t = lambda F_n, dz = F_n / (K0 exp(kappa sin roll))."""
    m = ResistanceModel()
    v = np.array([0.3, 1.0, 2.5])
    roll = 12.0
    f_n = m.specific_energy / m.belt_speed_mps * v * (1 + m.clogging_per_mm * v)
    k = m.stiffness_n_per_mm * np.exp(m.stiffness_roll_gain * np.sin(np.deg2rad(roll)))
    phys = m.physics(_features(v), _actions(roll, 3))
    np.testing.assert_allclose(phys.normal_force_n, f_n, rtol=1e-14)
    np.testing.assert_allclose(phys.tangential_force_n, m.force_ratio * f_n, rtol=1e-14)
    np.testing.assert_allclose(phys.deviation_mm, f_n / k, rtol=1e-14)
    assert not phys.protective_stop.any()


def test_deviation_grows_with_removal_volume():
    """At fixed roll and below the stop, dz strictly increases with V_geom, super-linearly."""
    m = ResistanceModel()
    v = np.linspace(0.05, 3.0, 40)
    assert m.normal_force(v).max() <= m.force_limit_n  # all below the stop
    for roll in (-25.0, 0.0, 25.0):
        dz = m.mean_deviation(_features(v), _actions(roll, v.size))
        assert (np.diff(dz) > 0).all()
        assert (np.diff(dz, 2) > 0).all()  # gamma > 0: convex in V


def test_deviation_depends_on_roll_through_the_stiffness():
    """dz(roll) / dz(0) = exp(-kappa sin roll): the arm is stiffer rolled positive, so the
    deviation at -25 deg is exp(2 kappa sin 25) (about 2) times that at +25 deg; pitch, w and
    h do not matter."""
    m = ResistanceModel()
    rolls = np.linspace(-25.0, 25.0, 11)
    feats = _features(np.full(rolls.size, 1.5))
    acts = np.c_[rolls, np.zeros_like(rolls), np.full_like(rolls, 15.0)]
    dz = m.mean_deviation(feats, acts)
    dz0 = m.mean_deviation(_features(1.5), _actions(0.0, 1))[0]
    np.testing.assert_allclose(
        dz / dz0, np.exp(-m.stiffness_roll_gain * np.sin(np.deg2rad(rolls))), rtol=1e-13
    )
    assert (np.diff(dz) < 0).all()
    assert dz[0] / dz[-1] == pytest.approx(np.exp(2 * 0.8 * np.sin(np.deg2rad(25.0))), rel=1e-13)
    other = feats.copy()
    other[:, 1:3] = [[3.0, 70.0]]
    acts_pitched = acts.copy()
    acts_pitched[:, 1] = 20.0
    np.testing.assert_array_equal(m.mean_deviation(other, acts_pitched), dz)


def test_no_contact_no_deviation_even_with_noise():
    """A plane that removes nothing (V_geom = 0) deviates by exactly 0, noise included."""
    m = ResistanceModel(noise_std_mm=1.0)
    feats = np.zeros((5, 4))
    acts = _actions(10.0, 5)
    np.testing.assert_array_equal(m.mean_deviation(feats, acts), np.zeros(5))
    dz, phys = m.sample_deviation(feats, acts, np.random.default_rng(0))
    np.testing.assert_array_equal(dz, np.zeros(5))
    np.testing.assert_array_equal(phys.normal_force_n, np.zeros(5))
    assert not phys.protective_stop.any()


def test_protective_stop_triggers_exactly_above_the_force_limit():
    """With k / S_g = 1 and gamma = 0, F_n = V exactly: F_n = force_limit is no stop, the next
    float above is. A stopped step deviates by (1 - stop_residual) d and carries no noise."""
    m = ResistanceModel(
        specific_energy=12.0, belt_speed_mps=12.0, clogging_per_mm=0.0, force_limit_n=2.0, noise_std_mm=0.5
    )
    v = np.array([2.0, np.nextafter(2.0, np.inf), 1.0])
    feats = _features(v, depth=np.array([4.0, 4.0, 4.0]))
    acts = _actions(0.0, 3)
    phys = m.physics(feats, acts)
    np.testing.assert_array_equal(phys.normal_force_n, v)
    np.testing.assert_array_equal(phys.protective_stop, [False, True, False])
    assert phys.deviation_mm[1] == pytest.approx((1.0 - m.stop_residual) * 4.0, rel=1e-15)
    assert phys.deviation_mm[0] == pytest.approx(2.0 / m.stiffness_n_per_mm, rel=1e-15)
    dz, _ = m.sample_deviation(feats, acts, np.random.default_rng(1))
    assert dz[1] == phys.deviation_mm[1]  # no noise on a stop
    assert dz[0] != phys.deviation_mm[0] and dz[2] != phys.deviation_mm[2]  # noise elsewhere


def test_invalid_constants_are_rejected():
    """validate() rejects constants outside their physical range."""
    ResistanceModel().validate()
    for bad in ({"stop_residual": 1.5}, {"belt_speed_mps": 0.0}, {"noise_std_mm": -0.1}):
        with pytest.raises(ValueError):
            ResistanceModel(**bad).validate()


# -- the simulator ------------------------------------------------------------------------


def test_step_cuts_the_commanded_plane_lifted_by_the_deviation(workpiece):
    """One step: features of the commanded plane on the old shape, actual = commanded + [0, 0,
    dz], and the new shape is exactly Psi_s(old, actual)."""
    initial, target = workpiece
    sim = GrindingSimulator(initial, target, ResistanceModel(), np.random.default_rng(0))
    action = np.array([5.0, -3.0, 18.5])
    result = sim.step(action)
    assert not result.protective_stop
    np.testing.assert_array_equal(result.features, removal_features(initial, action))
    assert result.deviation_mm > 0.0
    np.testing.assert_array_equal(result.actual, action + np.array([0.0, 0.0, result.deviation_mm]))
    np.testing.assert_array_equal(result.cloud, psi_s(initial, result.actual))
    np.testing.assert_array_equal(sim.cloud, result.cloud)
    assert result.shape_error == pytest.approx(float(chamfer(result.cloud, target)), rel=1e-15)
    assert result.overcut == bool(overcuts(target, result.actual))
    assert result.tangential_force_n == pytest.approx(0.6 * result.normal_force_n)


def test_stopped_step_removes_next_to_nothing(workpiece):
    """A plane deep enough to exceed the force limit triggers the protective stop, and no point
    moves by more than stop_residual times the commanded depth d."""
    initial, target = workpiece
    model = ResistanceModel()
    sim = GrindingSimulator(initial, target, model, np.random.default_rng(0))
    action = np.array([0.0, 0.0, 14.0])  # V_geom = mean of removed heights, well above 3 mm
    result = sim.step(action)
    d = result.features[3]
    assert result.protective_stop
    assert result.normal_force_n > model.force_limit_n
    assert d == pytest.approx(6.0)
    moved = np.linalg.norm(result.cloud - initial, axis=1)
    assert moved.max() <= model.stop_residual * d + 1e-9
    assert moved.max() > 0.0  # "next to nothing", not nothing
    assert result.deviation_mm == pytest.approx((1.0 - model.stop_residual) * d, rel=1e-12)


def test_simulator_is_deterministic_for_a_seed(workpiece):
    """Two simulators with generators of the same seed give identical clouds and deviations
    over several steps; a different seed gives different deviations."""
    initial, target = workpiece
    actions = np.array([[5.0, -3.0, 19.0], [-10.0, 4.0, 18.0], [0.0, 12.0, 17.5], [20.0, 0.0, 17.0]])

    def run(seed):
        sim = GrindingSimulator(initial, target, ResistanceModel(), np.random.default_rng(seed))
        results = [sim.step(a) for a in actions]
        return np.array([r.deviation_mm for r in results]), np.stack([r.cloud for r in results])

    dz_a, clouds_a = run(11)
    dz_b, clouds_b = run(11)
    dz_c, clouds_c = run(12)
    np.testing.assert_array_equal(dz_a, dz_b)
    np.testing.assert_array_equal(clouds_a, clouds_b)
    assert (dz_a != dz_c).all()
    assert not np.array_equal(clouds_a, clouds_c)


def test_reset_restores_the_initial_workpiece(workpiece):
    """reset() gives back the initial cloud after steps, and a new generator if given."""
    initial, target = workpiece
    sim = GrindingSimulator(initial, target, ResistanceModel(), np.random.default_rng(0))
    sim.step(np.array([0.0, 0.0, 18.0]))
    assert not np.array_equal(sim.cloud, initial)
    rng = np.random.default_rng(5)
    np.testing.assert_array_equal(sim.reset(rng), initial)
    assert sim.rng is rng
    assert sim.shape_error() == pytest.approx(float(chamfer(initial, target)))


def test_sensor_noise_touches_the_observation_not_the_state(workpiece):
    """With sensor noise, observe() differs from the true cloud, which stays exact."""
    initial, target = workpiece
    sim = GrindingSimulator(initial, target, ResistanceModel(sensor_noise_mm=0.1), np.random.default_rng(0))
    obs = sim.observe()
    assert not np.array_equal(obs, initial)
    assert (obs - initial).std() == pytest.approx(0.1, rel=0.1)
    np.testing.assert_array_equal(sim.cloud, initial)


def test_non_finite_action_is_rejected(workpiece):
    """A NaN action raises instead of silently cutting nothing."""
    initial, target = workpiece
    sim = GrindingSimulator(initial, target, ResistanceModel(), np.random.default_rng(0))
    with pytest.raises(ValueError, match="finite"):
        sim.step(np.array([0.0, np.nan, 18.0]))


# -- the Gymnasium environment ------------------------------------------------------------


def _env(workpiece, max_steps=3, **model):
    """A GrindingEnv on the box workpiece with the test bounds and the given model constants."""
    initial, target = workpiece
    return GrindingEnv(initial, target, ResistanceModel(**model), LOWER, UPPER, max_steps=max_steps)


def test_env_reset_and_step_contract(workpiece):
    """reset(seed) returns the initial cloud and its shape error; step returns (obs, -shape
    error, terminated False, truncated only at max_steps, info with every documented key)."""
    initial, target = workpiece
    env = _env(workpiece, max_steps=3)
    obs, info = env.reset(seed=0)
    np.testing.assert_array_equal(obs, initial)
    assert obs.shape == env.observation_space.shape
    assert info["shape_error"] == pytest.approx(float(chamfer(initial, target)))
    actions = [[0.0, 0.0, 19.0], [3.0, -2.0, 18.0], [0.0, 5.0, 17.0]]
    for t, a in enumerate(actions, start=1):
        obs, reward, terminated, truncated, info = env.step(np.array(a))
        assert set(info) >= INFO_KEYS
        assert reward == -info["shape_error"]
        assert info["shape_error"] == pytest.approx(float(chamfer(obs, target)), rel=1e-15)
        assert terminated is False
        assert truncated is (t == 3)
        np.testing.assert_array_equal(info["commanded_action"], a)
        assert info["actual_action"][2] == pytest.approx(a[2] + info["deviation_mm"])
        assert info["features"].shape == (4,)
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, initial)


def test_env_clips_actions_to_the_bounds(workpiece):
    """An action outside the box is clipped before it is commanded."""
    env = _env(workpiece)
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([40.0, -90.0, 50.0]))
    np.testing.assert_array_equal(info["commanded_action"], [25.0, -25.0, 28.0])


def test_env_same_seed_same_trajectory(workpiece):
    """reset(seed=s) twice with the same actions gives the same observations, rewards and
    deviations; another seed gives other deviations."""
    actions = [np.array([5.0, -3.0, 19.0]), np.array([-10.0, 4.0, 18.0]), np.array([0.0, 12.0, 17.5])]

    def run(seed):
        env = _env(workpiece)
        env.reset(seed=seed)
        out = [env.step(a) for a in actions]
        return (
            np.stack([o[0] for o in out]),
            np.array([o[1] for o in out]),
            np.array([o[4]["deviation_mm"] for o in out]),
        )

    a, b, c = run(7), run(7), run(8)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert (a[2] != c[2]).all()


def test_env_before_reset_is_an_error(workpiece):
    """Stepping before reset raises a clear error."""
    env = _env(workpiece)
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.array([0.0, 0.0, 19.0]))


def test_env_passes_gymnasium_checker(workpiece):
    """gymnasium's env_checker accepts the environment ((D, 3) float64 Box observations)."""
    from gymnasium.utils.env_checker import check_env

    env = _env(workpiece, max_steps=2, sensor_noise_mm=0.01)
    with warnings.catch_warnings():
        # Advisory warnings only: unbounded observation Box, non-normalised action Box.
        warnings.simplefilter("ignore")
        check_env(env, skip_render_check=True)
