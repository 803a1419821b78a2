"""``grind <command> --help`` imports nothing heavy: each command's help, in a fresh interpreter,
names its options and leaves torch, MLflow, scikit-learn, Open3D and numba unimported.

How fast the help is, is measured by hand (``time grind evaluate --help``), never asserted here.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import typer
import typer.main

from pipeline.cli import STAGES, app

HEAVY = ("torch", "mlflow", "sklearn", "open3d", "numba")
"""Modules a command imports only when it runs."""

HELP = """
import json, sys
from typer.testing import CliRunner
from pipeline.cli import app
result = CliRunner().invoke(app, [sys.argv[1], "--help"])
print(json.dumps({"exit_code": result.exit_code, "output": result.output,
                  "imported": [m for m in sys.argv[2:] if m in sys.modules]}))
"""


def params_of(name: str) -> tuple[list[str], list[str]]:
    """The command's option flags (the longest of each) and argument names, read in this process."""
    group = typer.main.get_command(app)
    command = group.get_command(typer.Context(group), name)  # type: ignore[attr-defined]
    assert command is not None
    options = [max(p.opts, key=len) for p in command.params if p.param_type_name == "option"]
    arguments = [str(p.name) for p in command.params if p.param_type_name == "argument"]
    return options, arguments


def help_in_fresh_interpreter(name: str) -> dict[str, object]:
    env = {**os.environ, "COLUMNS": "200", "NO_COLOR": "1"}
    out = subprocess.run(
        [sys.executable, "-c", HELP, name, *HEAVY], capture_output=True, text=True, env=env, timeout=120
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", list(STAGES))
def test_help_names_the_options_and_imports_nothing_heavy(name: str) -> None:
    answer = help_in_fresh_interpreter(name)
    assert answer["exit_code"] == 0, answer["output"]
    assert answer["imported"] == [], f"grind {name} --help imported {answer['imported']}"
    text = str(answer["output"])
    options, arguments = params_of(name)
    assert options, name
    for flag in [*options, "--help"]:
        assert flag in text, f"grind {name} --help does not name {flag}"
    for argument in arguments:
        assert argument.lower() in text.lower(), f"grind {name} --help does not name {argument}"


def test_objects_help_lists_the_objects_cad_builds() -> None:
    """The objects command writes the names out (its module must not import the CAD code)."""
    from pipeline.objects.cad import OBJECT_NAMES

    text = str(help_in_fresh_interpreter("objects")["output"])
    assert f"all of {', '.join(OBJECT_NAMES)}" in text
