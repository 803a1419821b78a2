"""DirectReg (issues 10, 20): the one-step prediction against "nothing changes" on held-out
data, one training rule (early stopping under caps) for every variant, the model in the MPC,
determinism, clean failure on bad files, the data set's file, and the stages end to end on the
tiny profile."""

from __future__ import annotations

import json
import shutil
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from pipeline.cli import app
from pipeline.directreg.autoencoder import chamfer_torch, match_to_target
from pipeline.directreg.config import DirectRegConfig
from pipeline.directreg.dataset import TransitionData, generate, subsample_index
from pipeline.directreg.evaluator import DirectRegEvaluator
from pipeline.directreg.policy import directreg_policy, load_directreg, load_variant
from pipeline.directreg.storage import load_transitions, save_model, save_transitions
from pipeline.directreg.training import (
    Architecture,
    TrainingRule,
    build_net,
    one_step_scores,
    split_rows,
    train_directreg,
)
from pipeline.errors import InputError
from pipeline.geometry import chamfer_bruteforce
from pipeline.objects.prepared import PreparedObject
from pipeline.planning.mpc_config import MPCConfig
from pipeline.sim.resistance import ResistanceModel
from pipeline.stages.directreg_train import METRICS_KEYS

ROOT = Path(__file__).resolve().parents[1]
LOWER = np.array([-25.0, -25.0, 14.0])
UPPER = np.array([25.0, 25.0, 21.0])
SMALL = Architecture(latent=8, encoder_widths=(16, 32), decoder_widths=(16, 16), transition_widths=(32,))
QUICK = TrainingRule(batch_size=16, eval_every=2, patience=2, max_train_s=1e6, max_steps=4)
"""A few gradient steps, ended by ``max_steps`` (never by the clock: repeatable)."""


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread() -> Iterator[None]:
    """Small networks train several times faster on one thread than on two on a shared machine
    (the two wait on each other); the setting is put back after this module."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture(scope="module")
def box_data(workpiece: tuple[np.ndarray, np.ndarray]) -> TransitionData:
    """80 random-action steps of the box workpiece, episodes of 8, clouds of 64 points."""
    initial, target = workpiece
    return generate("box", initial, target, LOWER, UPPER, ResistanceModel(), 80, 8, 64, seed=0)


def test_chamfer_in_torch_matches_the_reference() -> None:
    rng = np.random.default_rng(0)
    clouds, target = rng.normal(size=(5, 40, 3)) * 10, rng.normal(size=(30, 3)) * 10
    expected = chamfer_bruteforce(clouds, target)
    got = chamfer_torch(torch.from_numpy(clouds), torch.from_numpy(target)).numpy()
    np.testing.assert_allclose(got, expected, rtol=1e-12)
    fwd, idx, bwd = match_to_target(torch.from_numpy(clouds).float(), torch.from_numpy(target).float())
    assert idx is not None
    np.testing.assert_allclose((fwd.mean(1) + bwd.mean(1)).numpy(), expected, rtol=1e-4)


def test_data_set_round_trip_and_nesting(box_data: TransitionData, tmp_path: Path, workpiece) -> None:
    path = save_transitions(tmp_path / "d.npz", box_data)
    back = load_transitions(path)
    assert back is not None and back.objects == ("box",) and len(back) == 80
    for name in ("actions", "offsets", "initial", "index", "t", "episode", "dz", "stop"):
        np.testing.assert_array_equal(getattr(back, name), getattr(box_data, name))
    assert path.stat().st_size < 80 * 64 * 3 * 2  # compressed below the raw float16 clouds
    # Episode e depends on (seed, object, e) alone: the smaller data set is the larger one's head.
    initial, target = workpiece
    small = generate("box", initial, target, LOWER, UPPER, ResistanceModel(), 20, 8, 64, seed=0)
    np.testing.assert_array_equal(small.offsets, box_data.head(20).offsets)
    np.testing.assert_array_equal(small.actions, box_data.head(20).actions)
    # The states follow the episodes: s_1 is the initial cloud, s_{t+1} the previous next cloud.
    rows = np.arange(10)
    states, nxt = box_data.clouds(rows), box_data.next_clouds(rows)
    np.testing.assert_allclose(states[0].numpy(), initial[subsample_index(initial, 64)], atol=1e-5)
    np.testing.assert_array_equal(states[1:8].numpy(), nxt[:7].numpy())
    assert box_data.t[8] == 1 and torch.equal(states[8], states[0])
    assert (box_data.actions >= LOWER - 1e-4).all() and (box_data.actions <= UPPER + 1e-4).all()


def test_one_step_prediction_beats_nothing_changes_on_held_out_episodes(workpiece) -> None:
    """Trained on 320 steps of the box, scored on 10 held-out episodes (80 steps): the predicted
    next cloud is at least 20 % closer (Chamfer) to the true one than the current cloud is. The
    untrained network is "nothing changes" exactly (ratio 1), so a model that learned nothing fails."""
    initial, target = workpiece
    data = generate("box", initial, target, LOWER, UPPER, ResistanceModel(), 400, 8, 64, seed=0)
    rule = TrainingRule(
        batch_size=32, learning_rate=3e-3, val_fraction=0.2, eval_every=20, patience=5, max_steps=300
    )
    _, held_out = split_rows(data, rule.val_fraction)
    assert len(held_out) == 80
    untrained = one_step_scores(
        build_net(64, SMALL, torch.Generator().manual_seed(0)), data, held_out, torch.device("cpu")
    )
    assert untrained["chamfer_mm2"] == untrained["unchanged_chamfer_mm2"] > 0.1
    result = train_directreg(data, SMALL, rule)
    scores = one_step_scores(result.net, data, held_out, torch.device("cpu"))
    assert scores == result.scores  # the result's scores are the held-out rows' with the weights kept
    assert scores["unchanged_chamfer_mm2"] == untrained["unchanged_chamfer_mm2"]
    assert scores["chamfer_mm2"] < 0.8 * scores["unchanged_chamfer_mm2"], scores
    assert 0 < result.best_step <= result.gradient_steps <= 300


def _prepared(workpiece: tuple[np.ndarray, np.ndarray]) -> PreparedObject:
    initial, target = workpiece
    return PreparedObject("box", initial, target, LOWER, UPPER, {})


def test_latent_model_plans_through_the_mpc_on_a_tiny_budget(box_data: TransitionData, workpiece) -> None:
    result = train_directreg(box_data, SMALL, QUICK)
    obj = _prepared(workpiece)
    model = load_directreg_like(result.net)
    for sampling in ("surface", "fixed"):
        mpc_cfg = MPCConfig(n_samples=12, horizon=2, depth_sampling=sampling)
        policy = directreg_policy("DirectReg-S", model, obj, mpc_cfg, 3.0)
        decision = policy.act(obj.initial, np.random.default_rng(0))
        assert decision.action.shape == (3,) and np.isfinite(decision.action).all()
        assert (decision.action[:2] >= LOWER[:2]).all() and (decision.action[:2] <= UPPER[:2]).all()
        if sampling == "fixed":
            assert LOWER[2] <= decision.action[2] <= UPPER[2]
        assert np.isfinite(decision.predicted_shape_error) and decision.predicted_deviation == 0.0
    # The rollout's contract: shapes, no variance, and the plane rule agrees with the geometry.
    ev = DirectRegEvaluator(result.net, obj.target, obj.initial, overcut="plane")
    seq = np.random.default_rng(1).uniform(LOWER, UPPER, size=(7, 3, 3))
    out = ev.evaluate(obj.initial, seq, None, 3.0)  # type: ignore[arg-type]
    assert out.costs.shape == (7,) and out.chamfer.shape == (7, 3) and out.features.shape == (7, 3, 4)
    assert (out.variance == 0).all() and out.overcut.dtype == bool
    np.testing.assert_array_equal(out.commanded_z, seq[:, :, 2])
    from pipeline.geometry import overcuts

    np.testing.assert_array_equal(out.overcut[:, 0], overcuts(obj.target, seq[:, 0]))


def load_directreg_like(net):  # the in-memory model, as load_directreg returns it
    from pipeline.directreg.policy import DirectRegModel

    return DirectRegModel(net, "memory", {"overcut": "decoded", "overcut_tolerance_mm": 0.5})


def test_training_twice_with_one_seed_gives_the_same_weights(box_data: TransitionData) -> None:
    rule = replace(QUICK, seed=7, patience=100, max_steps=10)
    first, second = train_directreg(box_data, SMALL, rule), train_directreg(box_data, SMALL, rule)
    a, b = first.net.state_dict(), second.net.state_dict()
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)

    def no_clock(h: list[dict]) -> list[dict]:
        return [{k: x for k, x in r.items() if k != "elapsed_s"} for r in h]

    assert no_clock(first.history) == no_clock(second.history)
    c = train_directreg(box_data, SMALL, replace(rule, seed=8))
    key = "ae.decoder.point_in.weight"
    assert not torch.equal(c.net.state_dict()[key], a[key])


def test_early_stopping_keeps_the_best_weights_and_says_why_it_stopped(box_data: TransitionData) -> None:
    # A learning rate of 0 never lowers the validation Chamfer: patience ends the run, and the
    # weights kept are the untrained ones (step 0, "nothing changes").
    still = train_directreg(box_data, SMALL, replace(QUICK, learning_rate=0.0, patience=3, max_steps=0))
    assert (still.stopped_by, still.gradient_steps, still.best_step) == ("patience", 6, 0)
    assert [r["step"] for r in still.history] == [2, 4, 6]
    assert still.scores["ratio"] == 1.0
    assert still.epochs == pytest.approx(6 * 16 / still.train_rows)
    # The wall-clock cap: a clock that advances 1 s per reading stops the run after a few steps.
    ticks = iter(range(10**6))
    timed = train_directreg(
        box_data, SMALL, replace(QUICK, max_train_s=5.0, max_steps=0), clock=lambda: float(next(ticks))
    )
    assert timed.stopped_by == "time" and 0 < timed.gradient_steps < 6
    assert train_directreg(box_data, SMALL, QUICK).stopped_by in ("max_steps", "patience")


def test_every_variant_is_trained_by_one_rule() -> None:
    from pipeline.config import from_mapping, read_params

    for profile in ("params.yaml", "params.tiny.yaml"):
        section = read_params(ROOT / profile)["directreg"]
        cfg = from_mapping(DirectRegConfig, section, "directreg", profile)
        assert cfg.training_rule() == TrainingRule(
            cfg.batch_size, cfg.learning_rate, cfg.val_fraction, cfg.seed, cfg.eval_every,
            cfg.patience, float(cfg.max_train_s), cfg.max_steps,
        )  # fmt: skip
        # a variant names its data only: no per-variant epochs or budget to differ by
        assert all(set(v) == {"objects", "steps", "alias"} for v in cfg.all_variants.values())
    with pytest.raises(InputError, match=r"unknown key 'directreg\.variants\.DirectReg-S\.ae_epochs'"):
        bad = {
            **section,
            "variants": {"DirectReg-S": {"objects": ["A"], "steps": 9, "alias": "S", "ae_epochs": 3}},
        }
        from_mapping(DirectRegConfig, bad, "directreg", "params.yaml")


def test_held_out_rows_are_whole_last_episodes(box_data: TransitionData) -> None:
    train, val = split_rows(box_data, 0.2)
    assert set(box_data.episode[val]) == {8, 9} and len(train) + len(val) == len(box_data)


def test_missing_or_corrupt_model_fails_with_one_clear_line(box_data: TransitionData, tmp_path: Path) -> None:
    net = build_net(box_data.n_points, SMALL, torch.Generator().manual_seed(0))
    folder = save_model(net, tmp_path / "m" / "model", {"variant": "test"})
    model = load_directreg(tmp_path / "m")  # a stage's folder holds the MLflow model in model/
    assert torch.equal(model.net.state_dict()["ae.scale"], net.state_dict()["ae.scale"])
    with pytest.raises(InputError, match=r"not found|no DirectReg model") as missing:
        load_directreg(tmp_path / "nowhere")
    assert "\n" not in str(missing.value)
    (folder / "data" / "model.pth").write_bytes(b"not a torch file")
    with pytest.raises(InputError, match=r"model\.pth: not a loadable DirectReg model") as corrupt:
        load_directreg(folder)
    assert "\n" not in str(corrupt.value)
    (folder / "data" / "model.pth").unlink()
    with pytest.raises(InputError, match="weights missing"):
        load_directreg(folder)
    with pytest.raises(InputError, match="no trained DirectReg model"):
        load_variant(tmp_path / "m")


def test_cli_names_a_corrupt_data_set_in_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"garbage")
    params = tmp_path / "params.yaml"
    shutil.copy(ROOT / "params.tiny.yaml", params)
    result = CliRunner().invoke(
        app, ["directreg-train", "--params", str(params), "--variant", "DirectReg-S", "--data", str(bad),
              "--out-dir", str(tmp_path / "out")],
    )  # fmt: skip
    assert result.exit_code == 2
    lines = [line for line in result.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "bad.npz" in lines[0], result.output
    assert "Traceback" not in result.output and not (tmp_path / "out").exists()


def test_methods_per_object_follow_long_runs() -> None:
    from pipeline.config import from_mapping, read_params

    section = read_params(ROOT / "params.yaml")["directreg"]
    cfg = from_mapping(DirectRegConfig, {**section, "long_runs": False}, "directreg", "params.yaml")
    assert cfg.methods_for("A") == {"DirectReg-S": "DirectReg-S", "DirectReg-M": "DirectReg-M"}
    assert cfg.methods_for("B") == {"DirectReg-A": "DirectReg-M"}
    assert not cfg.enabled("DirectReg-L") and cfg.variant("DirectReg-AB").registered_name == "directreg-AB"
    long = from_mapping(DirectRegConfig, {**section, "long_runs": True}, "directreg", "params.yaml")
    assert set(long.methods_for("A")) == {"DirectReg-S", "DirectReg-M", "DirectReg-L"}
    assert long.methods_for("C") == {"DirectReg-A": "DirectReg-M", "DirectReg-AC": "DirectReg-AC"}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scratch project with the tiny profile, through prepare and every DirectReg stage."""
    if not (ROOT / "data/objects/A_initial.stl").exists():
        pytest.skip("data/objects meshes missing (run `grind objects`)")
    work = tmp_path_factory.mktemp("tiny-directreg")
    shutil.copytree(ROOT / "data/objects", work / "data/objects")
    shutil.copy(ROOT / "params.tiny.yaml", work / "params.yaml")
    mp = pytest.MonkeyPatch()
    mp.chdir(work)
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{work / 'mlflow.db'}")
    try:
        _invoke("prepare", "--params", "params.yaml", "--out-dir", "data/clouds")
        for variant in ("DirectReg-S", "DirectReg-M", "DirectReg-AB"):
            _invoke("directreg-data", "--variant", variant, "--out", f"data/directreg/{variant}.npz")
            _invoke(
                "directreg-train", "--variant", variant, "--data", f"data/directreg/{variant}.npz",
                "--out-dir", f"models/directreg/{variant}", "--metrics", f"reports/directreg/{variant}.json",
            )  # fmt: skip
        yield work
    finally:
        mp.undo()


def csv_steps(project: Path, variant: str) -> list[int]:
    return list(pd.read_csv(project / f"models/directreg/{variant}/history.csv")["step"])


def _invoke(*args: str) -> str:
    result = CliRunner().invoke(app, list(args))
    assert result.exit_code == 0, result.output
    return result.output


def test_tiny_stages_run_end_to_end(tiny: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import mlflow

    from pipeline.io.prepared import load_prepared

    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tiny / 'mlflow.db'}")
    data = load_transitions(tiny / "data/directreg/DirectReg-M.npz")
    assert data is not None and len(data) == 120 and data.n_points == 32
    assert load_transitions(tiny / "data/directreg/DirectReg-AB.npz") is None  # a long run, off
    assert (tiny / "models/directreg/DirectReg-AB/skipped.json").is_file()
    with pytest.raises(InputError, match="not trained"):
        load_variant(tiny / "models/directreg/DirectReg-AB")
    model = load_variant(tiny / "models/directreg/DirectReg-M")
    assert model.source == "models:/directreg-A/2" and model.metadata["variant"] == "DirectReg-M"
    by_alias = load_directreg("models:/directreg-A@S")
    assert by_alias.metadata["variant"] == "DirectReg-S"
    mlflow.set_tracking_uri(f"sqlite:///{tiny / 'mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["grind-directreg-train"])
    assert set(runs["tags.method"]) == {"DirectReg-S", "DirectReg-M"}
    run_id = runs[runs["tags.method"] == "DirectReg-M"].iloc[0]["run_id"]
    history = mlflow.MlflowClient().get_metric_history(run_id, "val_chamfer_mm2")
    csv = pd.read_csv(tiny / "models/directreg/DirectReg-M/history.csv")
    assert [m.step for m in history] == list(csv["step"]) and set(csv["step"]) <= {2, 4, 6}
    # The metrics: model and "nothing changes" on the same held-out rows, the steps the rule gave.
    reports = {
        v: json.loads((tiny / f"reports/directreg/{v}.json").read_text())
        for v in ("DirectReg-S", "DirectReg-M")
    }
    for v, m in reports.items():
        assert set(m) == set(METRICS_KEYS) and m["variant"] == v
        assert m["val_chamfer_ratio"] == pytest.approx(m["val_chamfer_mm2"] / m["val_unchanged_chamfer_mm2"])
        assert m["gradient_steps"] == csv_steps(tiny, v)[-1] and m["stopped_by"] in ("patience", "max_steps")
        assert m["epochs"] == pytest.approx(m["gradient_steps"] * 32 / m["train_rows"], abs=1e-3)
    assert reports["DirectReg-S"]["training_rule"] == reports["DirectReg-M"]["training_rule"]
    # DirectReg-A (M's model) plans on object B with the tiny profile's MPC.
    obj = load_prepared(tiny / "data/clouds", "B")
    policy = directreg_policy("DirectReg-A", model, obj, MPCConfig(n_samples=48, horizon=2), 3.0)
    decision = policy.act(obj.initial, np.random.default_rng(0))
    assert np.isfinite(decision.action).all() and np.isfinite(decision.predicted_shape_error)


def test_decoded_overcut_flags_a_point_moved_into_the_target(box_data: TransitionData, workpiece) -> None:
    _, target = workpiece
    net = build_net(box_data.n_points, SMALL, torch.Generator().manual_seed(0))
    ev = DirectRegEvaluator(net, target, overcut_tolerance_mm=0.5)
    on_top = target[target[:, 2] == target[:, 2].max()]
    top = on_top[np.argmin(np.abs(on_top[:, :2]).sum(axis=1))]  # the top face's centre
    from pipeline.directreg.evaluator import target_normals

    np.testing.assert_allclose(target_normals(target, top[None])[0], [0.0, 0.0, 1.0], atol=1e-9)
    recon = torch.as_tensor(ev.subsample(target), dtype=torch.float32)[None]  # on the target: depth 0
    i = int(
        torch.argmin(recon[0, :, :2].abs().sum(dim=1) - 100.0 * recon[0, :, 2])
    )  # on the top face, inside
    moved = recon.repeat(4, 1, 1)
    moved[0, i, 2] -= 1.0  # 1 mm into the target: over-cut
    moved[1, i, 2] -= 0.3  # within the tolerance
    moved[2, i, 2] += 2.0  # away from the target
    ref = torch.zeros(1, recon.shape[1])
    assert ev._overcut_decoded(moved, recon, ref).tolist() == [True, False, False, False]
