"""The pipeline's stages, one module each, behind the ``grind`` CLI and the DVC stages.

A stage module holds a frozen config dataclass for its params section, a pure ``run``
function that returns its result, and a thin typer ``command`` that parses paths, loads the
config, builds generators, calls ``run`` and writes files.
"""
