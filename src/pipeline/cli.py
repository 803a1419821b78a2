"""The ``grind`` command line: one subcommand per pipeline stage (``grind <stage> --help``)."""

from __future__ import annotations

import typer

from pipeline.stages import bench, collect, evaluate, generalize, mbrl, prepare

app = typer.Typer(
    name="grind",
    help="Cutting-surface-aware MBRL for robotic grinding: the stages of the pipeline.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def _root() -> None:
    """Keep ``grind <stage>`` a group even while only one stage is registered."""


app.command("prepare")(prepare.command)
app.command("collect")(collect.command)
app.command("mbrl")(mbrl.command)
app.command("evaluate")(evaluate.command)
app.command("generalize")(generalize.command)
app.command("bench")(bench.command)


def main() -> None:
    """Console-script entry point."""
    app()


if __name__ == "__main__":
    main()
