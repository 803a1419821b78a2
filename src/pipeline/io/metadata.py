"""Small JSON metadata files beside the data (``meta.json`` of ``grind prepare``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pipeline.errors import InputError


def read_meta(path: str | Path) -> dict[str, Any]:
    """Read a JSON object; a missing or corrupt file is an InputError naming it."""
    p = Path(path)
    if not p.is_file():
        raise InputError("metadata file not found (run `grind prepare` first)", p)
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"not valid JSON ({exc})", p) from None
    if not isinstance(data, dict):
        raise InputError("expected a JSON object", p)
    return data
