"""Depth sampled from the surface (``mpc.depth_sampling: surface``), finished parts, and the
share of idle candidates: every drawn plane touches the state, the conversion to z by hand,
fast kernels against the brute force, and the MPC's bookkeeping.

Under surface sampling a candidate's third component is a fraction f of the way from the
shape's highest point along the normal down to ``margin`` below the target's highest point."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.algorithms.episode import run_episode
from pipeline.algorithms.policies import MPCPolicy
from pipeline.geometry.planes import plane_frames
from pipeline.models.deviation import TrueDeviation, ZeroDeviation
from pipeline.planning.mpc import MPC
from pipeline.planning.optimizers import CEM, RandomShooting, uniform_sequences
from pipeline.planning.rollout import RolloutEvaluator
from pipeline.sim import GrindingSimulator, ResistanceModel

LOWER = np.array([-25.0, -25.0, 14.0])
UPPER = np.array([25.0, 25.0, 28.0])
FRACTIONS = (0.02, 1.0)
MARGIN = 3.0


def random_state(initial: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The test's 20 mm box with random lumps of up to 6 mm raised on its top face (over the 15 mm
    target box of the same footprint)."""
    pts = initial.copy()
    top = pts[:, 2] >= pts[:, 2].max() - 1e-9
    pts[top, 2] += 6.0 * rng.random(int(top.sum())) * (1.0 + np.sin(pts[top, 0] / 3.0)) / 2.0
    return pts


@pytest.mark.parametrize("backend", ["fast", "torch"])
def test_surface_planes_always_touch_the_state(workpiece, backend):
    """For random states and orientations, every plane of every horizon step drawn as a depth
    below the (predicted) shape's highest point removes material: V_geom > 0 throughout."""
    initial, target = workpiece
    ev = RolloutEvaluator(target, backend=backend, device="cpu")
    lo, hi = np.r_[LOWER[:2], FRACTIONS[0]], np.r_[UPPER[:2], FRACTIONS[1]]
    for seed in range(3):
        rng = np.random.default_rng(seed)
        state = random_state(initial, rng)
        seq = uniform_sequences(lo, hi, 60, 3, rng)
        r = ev.evaluate(state, seq, TrueDeviation(ResistanceModel()), 0.0, surface=True, margin=MARGIN)
        assert (r.features[..., 0] > 0.0).all()


def test_depth_to_z_by_hand():
    """A state with its top point at z = 21 over a target whose top is at 11: an untilted plane a
    quarter of the way down to 3 mm below the target's top lies at z = 21 - 0.25 (21 - 8) = 17.75;
    rolled by 30 degrees, both tops are the largest n.p, computed here by hand."""
    state = np.array([[0.0, 0.0, 20.0], [5.0, 8.0, 21.0], [-5.0, -8.0, 12.0]])
    target = state - [0.0, 0.0, 10.0]
    ev = RolloutEvaluator(target, backend="fast")
    seq = np.array([[[0.0, 0.0, 0.25]], [[30.0, 0.0, 0.25]]])
    given = seq.copy()
    r = ev.evaluate(state, seq, ZeroDeviation(), 0.0, surface=True, margin=3.0)
    np.testing.assert_array_equal(seq, given)  # the caller's fractions are not overwritten
    assert r.commanded_z[0, 0] == pytest.approx(21.0 - 0.25 * (21.0 - 8.0))
    n = plane_frames(np.array([[30.0, 0.0, 0.0]]))[0, 2]
    top = max(float(n @ p) for p in state)
    floor = max(float(n @ p) for p in target) - 3.0
    assert r.commanded_z[1, 0] == pytest.approx(top - 0.25 * (top - floor))
    # A fraction of 1 and no margin: the plane at the target's own top, which it touches, no deeper.
    r = ev.evaluate(state, np.array([[[0.0, 0.0, 1.0]]]), ZeroDeviation(), 0.0, surface=True)
    assert r.commanded_z[0, 0] == pytest.approx(11.0) and not r.overcut[0, 0]


def test_surface_fast_equals_bruteforce(workpiece):
    """With surface sampling the compiled kernels give the brute force's resolved z's, features
    and costs (the second step's z comes from the cut cloud, not the state)."""
    initial, target = workpiece
    rng = np.random.default_rng(7)
    lo, hi = np.r_[LOWER[:2], FRACTIONS[0]], np.r_[UPPER[:2], FRACTIONS[1]]
    seq = uniform_sequences(lo, hi, 40, 3, rng)
    dev = TrueDeviation(ResistanceModel())
    fast = RolloutEvaluator(target, backend="fast").evaluate(initial, seq, dev, 2.0, surface=True, margin=1.0)
    torch_ev = RolloutEvaluator(target, backend="torch", device="cpu")
    ref = torch_ev.evaluate(initial, seq, dev, 2.0, surface=True, margin=1.0)
    np.testing.assert_allclose(fast.commanded_z, ref.commanded_z, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.features, ref.features, rtol=0, atol=1e-9)
    np.testing.assert_allclose(fast.costs, ref.costs, rtol=1e-9)
    # The second plane's z differs from the one the state's top would give: it follows the cut.
    n1 = plane_frames(seq[:, 1])[:, 2]
    top, floor = (n1 @ initial.T).max(axis=1), (n1 @ target.T).max(axis=1) - 1.0
    from_state = top - seq[:, 1, 2] * (top - floor)
    assert np.abs(from_state - fast.commanded_z[:, 1]).max() > 0.1


def surface_mpc(target: np.ndarray, optimizer, finish: float | None = None) -> MPC:
    ev = RolloutEvaluator(target, backend="fast")
    return MPC(
        ev, optimizer, LOWER, UPPER, 2, 0.0, 0.0, 1.0,
        depth_sampling="surface", depth_margin=MARGIN, finish_improvement=finish,
    )  # fmt: skip


@pytest.mark.parametrize("optimizer", [RandomShooting(48), CEM(48, 2)], ids=["random_shooting", "cem"])
def test_surface_mpc_commands_a_resolved_cutting_plane(workpiece, optimizer):
    """The MPC's action is a plane [roll, pitch, z] with z resolved from the chosen fraction: it
    touches the state; no candidate idles (a fraction of exactly 0 has probability 0)."""
    initial, target = workpiece
    plan = surface_mpc(target, optimizer).plan(initial, ZeroDeviation(), np.random.default_rng(0))
    n = plane_frames(plan.action[None])[0, 2]
    top, floor = float((n @ initial.T).max()), float((n @ target.T).max()) - MARGIN
    assert plan.action[2] == pytest.approx(top - plan.sequence[0, 2] * (top - floor))
    assert 0.0 <= plan.sequence[0, 2] <= 1.0
    assert plan.idle_candidates == 0.0


def test_fixed_sampling_counts_idle_candidates(workpiece):
    """With the paper's fixed range, candidates whose first plane lies above the part are idle:
    here planes drawn in z in [14, 28] over a 20 mm box whose top is at 20, tilted: about 10 %
    pass over it entirely."""
    initial, target = workpiece
    ev = RolloutEvaluator(target, backend="fast")
    mpc = MPC(ev, RandomShooting(400), LOWER, UPPER, 1, 0.0, 0.0, 1.0)
    plan = mpc.plan(initial, ZeroDeviation(), np.random.default_rng(1))
    seq = uniform_sequences(LOWER, UPPER, 400, 1, np.random.default_rng(1))
    expected = (ev.evaluate(initial, seq, ZeroDeviation(), 0.0).features[:, 0, 0] <= 0).mean()
    assert plan.idle_candidates == pytest.approx(expected)
    assert 0.03 < plan.idle_candidates < 0.3


def test_a_part_at_its_target_is_finished_and_left_alone(workpiece):
    """From the target itself no plane lowers the error: the plan says finished, and an episode
    records finished steps (nothing cut, the error unchanged, no over-cut). From the initial
    shape it is not finished."""
    initial, target = workpiece
    mpc = surface_mpc(target, RandomShooting(48), finish=0.002)
    dev = TrueDeviation(ResistanceModel())
    assert not mpc.plan(initial, dev, np.random.default_rng(0)).finished
    done = mpc.plan(target, dev, np.random.default_rng(0))
    assert done.finished and done.best_improvement <= 0.002
    sim = GrindingSimulator(target, target, ResistanceModel(), np.random.default_rng(3))
    e = run_episode(sim, MPCPolicy("Proposed", mpc, dev), 3, np.random.default_rng(4))
    assert e.steps["finished"].all()
    assert not e.steps["overcut"].any()
    np.testing.assert_allclose(e.errors, e.errors[0])
