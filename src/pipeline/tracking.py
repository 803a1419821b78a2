"""MLflow: where runs go, what each run carries, and the CSDM models.

Default store: a SQLite file ``mlflow.db`` at the repository root, by absolute path, so that
``dvc exp run --queue`` and ``--temp`` runs (which run in a copy under ``.dvc/tmp/exps``) log
to the same place; ``MLFLOW_TRACKING_URI`` overrides it. Artifacts go to ``mlartifacts/``
beside it. One experiment per stage, tagged as model training (MLflow 3's UI then opens it on
its runs, not on GenAI traces); every run carries the stage's whole config as params and tags
with the git commit and the DVC experiment name, and is open while its work runs, so its
duration is the work's; where the work reports each step (``evaluate``, ``generalize``,
``mbrl``), a step's metrics are logged as it ends, and the UI shows a long stage's progress.

MLflow, pandas and scikit-learn are imported inside the functions that use them: ``grind
<stage> --help`` imports this module and must stay fast.
"""

from __future__ import annotations

import contextlib
import json
import os
import subprocess
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.console import console
from pipeline.errors import InputError
from pipeline.run_names import run_tag

if TYPE_CHECKING:
    import mlflow
    import pandas as pd

    from pipeline.models.csdm import CSDM

EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
"""The experiment tag MLflow 3's UI reads to pick an experiment's view (its "experiment type"
switch writes it; see ``mlflow/assistant/skills/mlflow-onboarding/SKILL.md``)."""
MODEL_TRAINING = "custom_model_development"
"""Its value for classic model training: runs, metrics and models (``genai_development`` opens on
traces and prompts)."""

SKOPS_TRUSTED_TYPES = [
    "sklearn.gaussian_process.kernels.ConstantKernel",
    "sklearn.gaussian_process.kernels.RBF",
    "sklearn.gaussian_process.kernels.WhiteKernel",
    "sklearn.gaussian_process.kernels.Sum",
    "sklearn.gaussian_process.kernels.Product",
    "sklearn.gaussian_process.kernels.Hyperparameter",
]
"""Kernel classes a CSDM's GP holds; skops refuses to load types not listed as trusted."""


def repo_root(start: str | Path | None = None) -> Path:
    """The repository root, seen through DVC's temporary experiment copies.

    DVC sets ``DVC_ROOT`` for every stage it runs, to the parent repository even when
    ``dvc exp run --temp`` or a queued experiment runs in ``<root>/.dvc/tmp/exps/<tmp>``.
    Outside DVC the root is found from the working directory (the copy's path, if any, is
    cut at ``.dvc/tmp/exps``).
    """
    if start is None and os.environ.get("DVC_ROOT"):
        return Path(os.environ["DVC_ROOT"]).resolve()
    here = Path(start or Path.cwd()).resolve()
    text = str(here)
    marker = f"{os.sep}.dvc{os.sep}tmp{os.sep}exps{os.sep}"
    if marker in text:
        return Path(text.split(marker)[0])
    for candidate in (here, *here.parents):
        if (candidate / ".dvc").is_dir() or (candidate / ".git").exists():
            return candidate
    return here


def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI`` if set, else the repository's SQLite store by absolute path."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


def _artifact_root() -> str | None:
    uri = tracking_uri()
    if uri.startswith("sqlite:///"):
        return (Path(uri.removeprefix("sqlite:///")).parent / "mlartifacts").as_uri()
    return None


def git_commit() -> str:
    """The current git commit, or ``unknown`` outside a repository."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True, timeout=10
        )
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(params: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config as flat ``a.b.c -> str`` params (MLflow values are strings)."""
    flat: dict[str, str] = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, f"{name}."))
        else:
            flat[name] = str(value)[:6000]
    return flat


def _experiment_id(name: str) -> str:
    """The experiment ``name``, created if absent, tagged as model training.

    An existing experiment without the kind tag (made before the tag was set) gets it; one
    whose kind someone chose in the UI keeps that choice.
    """
    import mlflow

    exp = mlflow.get_experiment_by_name(name)
    if exp is None:
        return mlflow.create_experiment(
            name, artifact_location=_artifact_root(), tags={EXPERIMENT_KIND_TAG: MODEL_TRAINING}
        )
    if EXPERIMENT_KIND_TAG not in exp.tags:
        mlflow.MlflowClient().set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, MODEL_TRAINING)
    return exp.experiment_id


@contextlib.contextmanager
def stage_run(
    stage: str, run_name: str, params: Mapping[str, Any], tags: Mapping[str, str] | None = None
) -> Iterator[mlflow.ActiveRun]:
    """An MLflow run in the stage's experiment, with params and provenance tags.

    Open it when the work starts and log inside it as the work goes (:func:`log_step`): the
    run's start and end times are the work's, and the UI shows a long stage's progress.
    """
    import mlflow

    mlflow.set_tracking_uri(tracking_uri())
    experiment_id = _experiment_id(f"grind-{stage}")
    all_tags = {
        "stage": stage,
        "git_commit": git_commit(),
        "dvc_experiment": os.environ.get("DVC_EXP_NAME", "workspace"),
        **(tags or {}),
    }
    with mlflow.start_run(experiment_id=experiment_id, run_name=run_name, tags=all_tags) as run:
        mlflow.log_params(flatten(params))
        yield run


def log_step(name: str, value: float, step: int) -> None:
    """Log one step of a metric into the active run, stamped now; a non-finite value is skipped."""
    import mlflow

    if np.isfinite(value):
        mlflow.log_metric(name, float(value), step=step)


MAX_BATCH = 1000
"""MLflow's limit of metrics per ``log_batch`` request."""


def log_curve(name: str, values: Any, start: int = 0) -> None:
    """Log a whole curve as one metric with ``step = start + i`` into the active run, in one
    ``log_batch`` request (for values that only exist when the work is done; otherwise
    :func:`log_step` as each arrives). Non-finite values are skipped, as by :func:`log_step`.

    One request, not one ``log_metric`` (one SQLite transaction) per step: a 31-step curve took
    0.65 s step by step and 0.11 s as a batch, measured, paid some 290 times by the MBRL and
    robot stages in their own process while the workers sat idle.
    """
    import time

    import mlflow
    from mlflow.entities import Metric

    run = mlflow.active_run()
    if run is None:
        raise RuntimeError("no active MLflow run to log into")
    stamp = int(time.time() * 1000)
    metrics = [
        Metric(name, float(v), stamp, start + i)
        for i, v in enumerate(np.asarray(values, dtype=np.float64))
        if np.isfinite(v)
    ]
    client = mlflow.MlflowClient()
    for lo in range(0, len(metrics), MAX_BATCH):
        client.log_batch(run.info.run_id, metrics=metrics[lo : lo + MAX_BATCH])


@contextlib.contextmanager
def _quiet_feature_names() -> Iterator[None]:
    """MLflow checks the input example (a DataFrame, for the signature's column names) against
    the model, which was fitted on arrays; scikit-learn warns about that on every save."""
    import warnings

    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message="X has feature names", category=UserWarning)
        yield


def _requirements() -> list[str]:
    """Pinned requirements of a CSDM model (given, so MLflow does not infer them slowly)."""
    from importlib.metadata import version

    return [f"{name}=={version(name)}" for name in ("scikit-learn", "skops", "numpy", "scipy")]


def _example(csdm: CSDM) -> pd.DataFrame:
    import pandas as pd

    centre = np.zeros((1, len(csdm.inputs)))
    scaler = csdm.gps[0][0]
    centre[0] = scaler.mean_
    return pd.DataFrame(centre, columns=list(csdm.inputs))


def _signature(csdm: CSDM) -> Any:
    from mlflow.models import infer_signature

    example = _example(csdm)
    return infer_signature(example, csdm.gps[0].predict(example.to_numpy()))


def _metadata(csdm: CSDM) -> dict[str, Any] | None:
    """The stop model rides in the MLmodel file's metadata (a handful of numbers)."""
    return None if csdm.stop is None else {"stop_model": csdm.stop.to_dict()}


def save_csdm(csdm: CSDM, path: str | Path) -> Path:
    """Save a one-output CSDM in MLflow's model format (sklearn flavour) at ``path``.

    The directory is written beside its destination and renamed into place, so an
    interrupted save leaves the previous model.
    """
    import shutil
    import tempfile

    import mlflow.sklearn

    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    shutil.rmtree(tmp)
    try:
        with _quiet_feature_names():
            mlflow.sklearn.save_model(
                csdm.gps[0],
                str(tmp),
                signature=_signature(csdm),
                input_example=_example(csdm),
                serialization_format="skops",
                skops_trusted_types=SKOPS_TRUSTED_TYPES,
                pip_requirements=_requirements(),
                metadata=_metadata(csdm),
            )
        if dest.exists():
            shutil.rmtree(dest)
        tmp.rename(dest)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return dest


def log_csdm(csdm: CSDM, name: str, step: int = 0) -> str:
    """Log a CSDM to the active run; returns the model URI."""
    import mlflow.sklearn

    with _quiet_feature_names():
        info = mlflow.sklearn.log_model(
            csdm.gps[0],
            name=name,
            signature=_signature(csdm),
            input_example=_example(csdm),
            serialization_format="skops",
            skops_trusted_types=SKOPS_TRUSTED_TYPES,
            pip_requirements=_requirements(),
            metadata=_metadata(csdm),
            step=step,
        )
    return str(info.model_uri)


def register_csdm(model_uri: str, name: str, alias: str) -> int:
    """Register a logged CSDM under ``name`` and point ``alias`` at it; returns the version."""
    import mlflow
    from mlflow import MlflowClient

    version = mlflow.register_model(model_uri, name)
    MlflowClient().set_registered_model_alias(name, alias, version.version)
    return int(version.version)


def load_csdm(uri_or_path: str | Path) -> CSDM:
    """Load a CSDM from a local MLflow model directory or a ``models:/`` URI.

    The input column names come from the model's signature, the stop model (if any) from
    its metadata.
    """
    import mlflow.sklearn
    from mlflow.models import get_model_info

    from pipeline.models.csdm import CSDM
    from pipeline.models.stop import StopModel

    uri = str(uri_or_path)
    if uri.startswith("models:/"):
        mlflow.set_tracking_uri(tracking_uri())
    info = get_model_info(uri)
    inputs = info.signature.inputs.input_names()
    pipeline = mlflow.sklearn.load_model(uri)
    stop = (info.metadata or {}).get("stop_model")
    return CSDM.from_pipelines(inputs, [pipeline], None if stop is None else StopModel.from_dict(stop))


@dataclass(frozen=True)
class LoadedCSDM:
    model: CSDM
    source: str
    data_steps: int
    reference_error: float


def load_trained(
    models_dir: Path, seeds: tuple[int, ...], alpha: float, episodes_back: int
) -> list[LoadedCSDM]:
    """The CSDMs of the last ``episodes_back`` episodes of each seed.

    The final episode's comes from the MLflow registry by name and version (as
    ``grind mbrl`` recorded them); earlier ones from the local model folders. If the
    registry is unreachable the local copy of the final one is used, and that is said.
    """
    out = []
    for seed in seeds:
        folder = models_dir / run_tag(seed, alpha)
        info_path = folder / "registered.json"
        if not info_path.is_file():
            raise InputError("no trained CSDM here (run `grind mbrl` for this seed and alpha)", folder)
        info = json.loads(info_path.read_text(encoding="utf-8"))
        final = int(info["episode"])
        for episode in range(final - episodes_back + 1, final + 1):
            local = folder / f"episode_{episode:02d}"
            if not local.is_dir():
                raise InputError("CSDM model folder missing", local)
            source = str(local)
            if episode == final:
                uri = f"models:/{info['name']}/{info['version']}"
                try:
                    model = load_csdm(uri)
                    source = uri
                except Exception as exc:  # registry gone or moved: the local copy is the same model
                    console.print(f"evaluate: {uri} not loadable ({type(exc).__name__}); using {local}")
                    model = load_csdm(local)
            else:
                model = load_csdm(local)
            steps = int(info["data_steps"]) if episode == final else -1
            out.append(LoadedCSDM(model, source, steps, float(info["reference_error"])))
    return out


def mlflow_record(
    stage: str, obj_name: str, config: dict[str, Any], seed: int
) -> Callable[[str, int], contextlib.AbstractContextManager[Callable[[str, float, int], None]]]:
    """An episode record (:data:`pipeline.algorithms.comparison.EpisodeRecord`) that makes each
    (method, run) an MLflow run of the stage's experiment, open while its episode runs."""

    @contextlib.contextmanager
    def record(method: str, r: int) -> Iterator[Callable[[str, float, int], None]]:
        tags = {"object": obj_name, "method": method, "seed": str(seed + r), "run": str(r)}
        with stage_run(stage, f"{stage}-{obj_name}-{method}-run{r}", config, tags):
            yield log_step

    return record
