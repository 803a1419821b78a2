"""A CSDM saved in MLflow's model format, read straight from its folder.

``mlflow.sklearn.load_model`` on a local folder imports MLflow (about 3 s) and resolves the
model through its store (about 2 s more); an operator asking ``grind plan`` for the next cut
pays for neither. A saved CSDM is a folder whose ``MLmodel`` file (YAML) names the skops file of
the GP pipeline, its trusted kernel types, the input columns (the signature) and the stop
model (the metadata), all written by :func:`pipeline.tracking.save_csdm`; this module reads
exactly those. ``models:/`` URIs still go through :func:`pipeline.tracking.load_csdm`.
"""

from __future__ import annotations

import json
from pathlib import Path

import yaml

from pipeline.errors import InputError
from pipeline.models.csdm import CSDM
from pipeline.models.stop import StopModel


def read_csdm_folder(path: str | Path) -> CSDM:
    """Load the CSDM saved at ``path`` (a folder with an ``MLmodel`` file)."""
    import skops.io

    folder = Path(path)
    spec_path = folder / "MLmodel"
    if not spec_path.is_file():
        raise InputError("no MLflow model here (no MLmodel file)", folder)
    try:
        spec = yaml.safe_load(spec_path.read_text(encoding="utf-8"))
        flavor = spec["flavors"]["sklearn"]
        if flavor.get("serialization_format") != "skops":
            raise ValueError("not saved in the skops format")
        inputs = [column["name"] for column in json.loads(spec["signature"]["inputs"])]
        trusted = list(flavor.get("skops_trusted_types") or [])
        stop = (spec.get("metadata") or {}).get("stop_model")
    except (yaml.YAMLError, KeyError, TypeError, ValueError, json.JSONDecodeError) as exc:
        raise InputError(f"MLmodel is not a CSDM's ({type(exc).__name__}: {exc})", spec_path) from None
    model_file = folder / str(flavor.get("pickled_model", "model.skops"))
    try:
        pipeline = skops.io.load(model_file, trusted=trusted)
    except Exception as exc:  # skops raises several types for a missing, corrupt or untrusted file
        raise InputError(
            f"the GP could not be read ({type(exc).__name__}: {str(exc)[:120]})", model_file
        ) from None
    return CSDM.from_pipelines(inputs, [pipeline], None if stop is None else StopModel.from_dict(stop))
