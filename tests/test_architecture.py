"""The house's floors: imports only go down, no module imports itself back, and ``dvc.yaml``
lists every module a stage's command imports.

The floors, bottom up (the README's *Architecture* section shows the same list). A module may
import any module of its own package and of the packages on lower floors; nothing else. Every
``import`` counts, wherever it stands: at the top, inside a function (the lazy imports that keep
``--help`` fast) or under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
import re
from collections.abc import Iterable, Mapping
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
PACKAGE = SRC / "pipeline"

FLOORS: tuple[tuple[str, ...], ...] = (
    ("types", "constants", "errors"),  # names, tolerances, the one error type
    ("config", "seeds", "console", "run_names", "allocator"),  # params, generators, console, names, malloc
    ("executor",),  # independent runs over local worker processes or a Dask cluster
    ("geometry",),  # GCM, Chamfer, planes, the compiled kernels: pure arrays
    ("objects",),  # CAD shapes, surface sampling, action bounds, a prepared object
    ("sim",),  # the simulator, its resistance law, the virtual robot cell and scanner
    ("models",),  # CSDM, CSAM, deviation and stop models
    ("io",),  # files: clouds, meshes, bags, the step table, CSDM files
    ("tracking",),  # MLflow: runs, the model registry
    ("perception", "planning", "viz"),  # scans to states; MPC, cost, optimizers; pictures
    ("algorithms",),  # the MBRL loop, the methods, the paired evaluation, the cell lab
    ("directreg", "sac"),  # the learned baselines
    ("report",),  # the report from the stages' outputs
    ("stages",),  # one thin module per `grind` command
    ("cli",),  # the `grind` entry point
)
"""Floor of every top-level module or package of ``pipeline``, bottom up."""

FLOOR_OF = {name: i for i, names in enumerate(FLOORS) for name in names}


def module_name(path: Path) -> str:
    parts = list(path.relative_to(SRC).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def package_modules(root: Path = PACKAGE) -> dict[str, Path]:
    """Every module of the package by dotted name: ``pipeline.planning.mpc`` -> its file."""
    return {module_name(p): p for p in sorted(root.rglob("*.py"))}


def imports_of(path: Path, name: str, known: Iterable[str]) -> set[str]:
    """The package modules ``path`` (module ``name``) imports, anywhere in its body."""
    known = set(known)
    is_package = path.name == "__init__.py"
    here = name.split(".") if is_package else name.split(".")[:-1]
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = ".".join(here[: len(here) - node.level + 1]) if node.level else ""
            module = ".".join(p for p in (base, node.module or "") if p)
            named = [f"{module}.{alias.name}" for alias in node.names]
            # `from pipeline.planning import mpc` names the module mpc; `from x import f`, x.
            targets = [t for t in named if t in known] or [module]
            if len(targets) < len(named):
                targets.append(module)
        for target in targets:
            while target and target not in known:
                target = target.rpartition(".")[0]
            if target and target != name:
                out.add(target)
    return out


def import_graph(root: Path = PACKAGE) -> dict[str, set[str]]:
    modules = package_modules(root)
    return {name: imports_of(path, name, modules) for name, path in modules.items()}


def room(module: str) -> str:
    """``pipeline.planning.mpc`` -> ``planning``; ``pipeline`` itself -> ``pipeline``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def back_imports(graph: Mapping[str, set[str]], floor_of: Mapping[str, int] = FLOOR_OF) -> list[str]:
    """Every import that goes to a higher floor, or across rooms of one floor."""
    bad = []
    for module, targets in sorted(graph.items()):
        if module == "pipeline":
            continue
        for target in sorted(targets):
            a, b = room(module), room(target)
            if a == b or b == "pipeline":
                continue
            if a not in floor_of or b not in floor_of:
                bad.append(f"{module} -> {target}: {a if a not in floor_of else b} has no floor in FLOORS")
            elif floor_of[b] >= floor_of[a]:
                bad.append(f"{module} (floor {floor_of[a]}) -> {target} (floor {floor_of[b]})")
    return bad


def cycles(graph: Mapping[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's algorithm)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_every_room_has_a_floor() -> None:
    rooms = {room(m) for m in package_modules()} - {"pipeline"}
    assert rooms <= set(FLOOR_OF), f"add {sorted(rooms - set(FLOOR_OF))} to FLOORS (and the README)"


def test_imports_only_go_down() -> None:
    bad = back_imports(import_graph())
    assert not bad, "imports against the floors:\n" + "\n".join(bad)


def test_no_import_cycles() -> None:
    found = cycles(import_graph())
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_checks_catch_a_planted_back_import_and_cycle(tmp_path: Path) -> None:
    """The two checks on a tiny package: a model importing a stage, two modules importing each other."""
    pkg = tmp_path / "src" / "pipeline"
    for folder in ("models", "stages"):
        (pkg / folder).mkdir(parents=True)
        (pkg / folder / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "models" / "csdm.py").write_text("def fit():\n    from pipeline.stages.mbrl import run\n")
    (pkg / "stages" / "mbrl.py").write_text("from pipeline.models import csdm\n\ndef run(): ...\n")
    modules = {module_name_in(p, tmp_path / "src"): p for p in pkg.rglob("*.py")}
    graph = {name: imports_of(path, name, modules) for name, path in modules.items()}
    assert graph["pipeline.stages.mbrl"] == {"pipeline.models.csdm"}
    assert back_imports(graph) == ["pipeline.models.csdm (floor 6) -> pipeline.stages.mbrl (floor 13)"]
    assert cycles(graph) == [["pipeline.models.csdm", "pipeline.stages.mbrl"]]


def module_name_in(path: Path, src: Path) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


# --- dvc.yaml knows the code of every stage ------------------------------------------------------


def stage_commands() -> dict[str, str]:
    """Every stage of ``dvc.yaml`` (``foreach``/``matrix`` stages once) and its command text."""
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["stages"]
    out = {}
    for name, spec in stages.items():
        body = spec.get("do", spec)
        out[name] = str(body["cmd"])
    return out


def stage_deps(name: str) -> list[str]:
    spec = yaml.safe_load((ROOT / "dvc.yaml").read_text(encoding="utf-8"))["stages"][name]
    return [str(d) for d in spec.get("do", spec).get("deps", [])]


def closure(start: Iterable[str], graph: Mapping[str, set[str]]) -> set[str]:
    """``start`` and every module they import, directly or not, with the packages holding them
    (importing ``pipeline.a.b`` runs ``pipeline/__init__.py`` and ``pipeline/a/__init__.py``)."""
    seen: set[str] = set()
    todo = list(start)
    while todo:
        m = todo.pop()
        if m in seen:
            continue
        seen.add(m)
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)) if ".".join(parts[:i]) in graph)
        todo.extend(graph.get(m, ()))
    return seen


def uncovered(files: Iterable[Path], deps: Iterable[str]) -> list[str]:
    """The files no dependency names, itself or by a folder above it."""
    roots = [ROOT / d for d in deps]
    return sorted(str(f.relative_to(ROOT)) for f in files if not any(f == r or r in f.parents for r in roots))


def test_dvc_yaml_lists_every_module_a_stage_imports() -> None:
    from pipeline.cli import STAGES

    modules = package_modules()
    graph = {name: imports_of(path, name, modules) for name, path in modules.items()}
    missing = {}
    for stage, cmd in stage_commands().items():
        commands = re.findall(r"\bgrind ([a-z][a-z-]*)", cmd)
        assert commands, f"stage {stage}: no `grind` command in {cmd!r}"
        used = closure(["pipeline.cli", *(STAGES[c][0] for c in commands)], graph)
        gaps = uncovered((modules[m] for m in used), stage_deps(stage))
        if gaps:
            missing[stage] = gaps
    assert not missing, "dvc.yaml deps miss modules the stage imports:\n" + "\n".join(
        f"  {stage}: {', '.join(files)}" for stage, files in missing.items()
    )


def test_dvc_check_catches_a_missing_module() -> None:
    """The coverage rule itself: a folder covers what it holds, a file only itself."""
    files = [ROOT / "src/pipeline/planning/mpc_config.py", ROOT / "src/pipeline/stages/evaluate.py"]
    assert uncovered(files, ["src/pipeline/planning", "src/pipeline/stages/evaluate.py"]) == []
    assert uncovered(files, ["src/pipeline/stages/evaluate.py", "src/pipeline/planning/mpc.py"]) == [
        "src/pipeline/planning/mpc_config.py"
    ]


@pytest.mark.parametrize("limit", [450])
def test_modules_fit_in_one_sitting(limit: int) -> None:
    long = {
        str(p.relative_to(ROOT)): n
        for p in package_modules().values()
        if (n := len(p.read_text(encoding="utf-8").splitlines())) > limit
    }
    assert not long, f"modules over {limit} lines (split each along a line its name says): {long}"


def test_no_module_named_for_nothing() -> None:
    vague = {"shared", "common", "utils", "util", "helpers", "misc"}
    named = [str(p.relative_to(ROOT)) for p in PACKAGE.rglob("*.py") if p.stem in vague]
    assert not named, f"modules named by nothing they hold: {named}"
