"""The layer order of docs/DESIGN.md, enforced: no module of torchrl_bldg imports a later layer,
and no two modules of the package import each other, directly or through others (no import cycle).

Every ``.py`` file of the package is parsed (``ast``); every import counts — module level,
inside functions, under ``TYPE_CHECKING``, absolute or relative (resolved against the
importing module). ``recipes/``, ``analysis/``, ``benchmarks/`` and ``tests/`` sit outside
the package and may import anything.

The known back edges of today are listed in :data:`KNOWN_BACK_EDGES`, each with the move
that removes it; after the move, delete the entry (the test then fails if the edge is still
there, so the list cannot go stale).
"""

from __future__ import annotations

import ast
import re
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "torchrl_bldg"
PACKAGE_DIR = ROOT / PACKAGE

#: the layer order (docs/DESIGN.md "Layers"): a layer may import itself and earlier layers.
#: Layers on one line share a rank (siblings may import each other).
LAYERS: tuple[tuple[str, ...], ...] = (
    ("cli",),  # torchrl_bldg/cli.py: the command-line error convention; imports no layer
    ("building",),  # constants, ROM, power, costs, sysid: physics only
    ("energyplus",),  # the real plant (co-simulation of any controller)
    ("data",),  # dataset files, DR events, evaluation cases, synthetic stand-in
    ("envs",),  # batched TorchRL env, Gymnasium face
    ("modules",),  # policy networks
    ("es", "ppo", "dpc"),  # learning algorithms
    ("control",),  # classical controllers: rule-based, MPC (Pyomo)
    ("evaluation",),  # protocol, KPIs, closed loop on ROM / EnergyPlus
    ("generation",),  # dataset generation: runs controllers on EnergyPlus, fits and selects the ROM
    ("tracking",),  # MLflow runs, store, registry, checkpoints, policy files
    ("harness",),  # the recipe library: configs on Hydra's schema, the RecipeRun skeleton
)
RANK: dict[str, int] = {name: i for i, names in enumerate(LAYERS) for name in names}

#: modules whose folder is not yet their layer: module → (the layer it belongs to, the move).
#: Imports *of* these count as imports of that layer. Delete an entry after its move.
MISPLACED: dict[str, tuple[str, str]] = {}

#: (importing module, imported layer) edges that break the order today, with the move that
#: removes each. The integrator deletes an entry after its move (the test fails on a stale one).
KNOWN_BACK_EDGES: dict[tuple[str, str], str] = {}


def module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> str | None:
    """``torchrl_bldg.<layer>...`` → ``<layer>`` (its folder); the package root and other names → None."""
    parts = module.split(".")
    if parts[0] != PACKAGE or len(parts) < 2:
        return None
    return parts[1]


def imported_layer(module: str) -> str | None:
    """The layer an import of ``module`` reaches: its :data:`MISPLACED` layer, else its folder."""
    for name, (layer, _) in MISPLACED.items():
        if module == name or module.startswith(name + "."):
            return layer
    return layer_of(module)


def imported_modules(source: str, module: str, is_package: bool) -> list[tuple[int, str]]:
    """``(line, absolute module)`` of every import in ``source`` (relative ones resolved)."""
    tree = ast.parse(source)
    base = module.split(".") if is_package else module.split(".")[:-1]
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, alias.name) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                target = ".".join(anchor + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if node.module is None or layer_of(target) is None:
                # ``from .. import envs`` / ``from torchrl_bldg import envs``: the names may be layers
                out.extend((node.lineno, f"{target}.{alias.name}") for alias in node.names)
            out.append((node.lineno, target))
    return out


def back_edges(files: dict[str, tuple[str, bool]]) -> list[tuple[str, str, int, str]]:
    """``(importer, imported layer, line, imported module)`` for every import of a later layer.

    Args:
        files: module name → (source, is_package).
    Raises:
        AssertionError: a module is in no layer, or imports an unknown layer.
    """
    found = []
    for module, (source, is_pkg) in sorted(files.items()):
        own = layer_of(module)
        if own is None:  # the package root: must import no layer at all
            for line, target in imported_modules(source, module, is_pkg):
                assert layer_of(target) is None or target == PACKAGE, (
                    f"{module} (the package root) imports {target} (line {line}); it must stay import-free"
                )
            continue
        assert own in RANK, f"{module}: layer {own!r} is not in LAYERS (docs/DESIGN.md); add it there and here"
        for line, target in imported_modules(source, module, is_pkg):
            other = imported_layer(target)
            if other is None or other == own:
                continue
            if other not in RANK:
                # ``from ..building import constants`` expands to torchrl_bldg.building.constants too;
                # only top-level names that are not layers end up here (e.g. ENV_ID from the root)
                if (
                    target.count(".") == 1
                    and not (PACKAGE_DIR / other).exists()
                    and not (PACKAGE_DIR / f"{other}.py").exists()
                ):
                    continue
                raise AssertionError(f"{module} imports {target} (line {line}): layer {other!r} is not in LAYERS")
            if RANK[other] > RANK[own]:
                found.append((module, other, line, target))
    return found


def package_files() -> dict[str, tuple[str, bool]]:
    return {
        module_name(p): (p.read_text(encoding="utf-8"), p.name == "__init__.py")
        for p in sorted(PACKAGE_DIR.rglob("*.py"))
        if "__pycache__" not in p.parts
    }


def test_no_layer_imports_a_later_one():
    edges = back_edges(package_files())
    unexpected = [e for e in edges if (e[0], e[1]) not in KNOWN_BACK_EDGES]
    assert not unexpected, "back edges (a layer imports a later one; docs/DESIGN.md):\n" + "\n".join(
        f"  {m} line {line}: imports {t} (layer {o!r})" for m, o, line, t in unexpected
    )


def test_known_back_edges_still_exist():
    """An allowlist entry whose edge is gone must be deleted (keeps the list honest)."""
    present = {(m, o) for m, o, _, _ in back_edges(package_files())}
    stale = [f"{k}: {why}" for k, why in KNOWN_BACK_EDGES.items() if k not in present]
    assert not stale, "delete these KNOWN_BACK_EDGES entries (the edge is gone):\n" + "\n".join(stale)


def test_misplaced_modules_still_exist():
    """A MISPLACED entry whose file has moved must be deleted."""
    stale = [
        f"{m}: {why}"
        for m, (_, why) in MISPLACED.items()
        if not (ROOT / (m.replace(".", "/") + ".py")).exists() and not (ROOT / m.replace(".", "/")).is_dir()
    ]
    assert not stale, "delete these MISPLACED entries (the module moved):\n" + "\n".join(stale)


def test_layers_match_design_doc():
    """docs/DESIGN.md lists the same layers in the same order."""
    text = (ROOT / "docs" / "DESIGN.md").read_text(encoding="utf-8")
    block = text.split("## Layers", 1)[1].split("```", 2)[1]
    order = []
    for line in block.splitlines():
        head = re.split(r"\s{2,}|/ ", line.strip() + "  ")[0]  # the folder column
        for token in head.split(","):
            name = token.strip().removeprefix(f"{PACKAGE}/").strip("/").removesuffix(".py")
            if name in RANK:
                order.append(name)
    assert order == [n for names in LAYERS for n in names], order


# ----------------------------------------------------------------------------- import cycles
def module_imports(files: dict[str, tuple[str, bool]]) -> dict[str, set[str]]:
    """Module → the modules of ``files`` it imports (every import counts, as above;
    ``from pkg import sub`` counts ``pkg`` and, when it is a module, ``pkg.sub``)."""
    graph: dict[str, set[str]] = {}
    for module, (source, is_pkg) in files.items():
        base = module.split(".") if is_pkg else module.split(".")[:-1]
        found: set[str] = set()
        for node in ast.walk(ast.parse(source)):
            if isinstance(node, ast.Import):
                found.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    anchor = base[: len(base) - (node.level - 1)] if node.level > 1 else base
                    target = ".".join(anchor + ([node.module] if node.module else []))
                else:
                    target = node.module or ""
                found.add(target)
                found.update(f"{target}.{alias.name}" for alias in node.names)
        graph[module] = {m for m in found if m in files and m != module}
    return graph


def import_cycles(files: dict[str, tuple[str, bool]]) -> list[list[str]]:
    """Every import cycle: the strongly connected components of more than one module
    (Tarjan), each as one closed path ``[a, b, …, a]`` through it."""
    graph = module_imports(files)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                components.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    cycles = []
    for comp in components:  # a closed path: breadth-first from the first module back to it
        members, start = set(comp), comp[0]
        parent: dict[str, str] = {}
        frontier, end = [start], None
        while frontier and end is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & members):
                    if w == start:
                        end = v
                        break
                    if w not in parent:
                        parent[w] = v
                        nxt.append(w)
                if end is not None:
                    break
            frontier = nxt
        back = [end]
        while back[-1] != start:
            back.append(parent[back[-1]])
        cycles.append(back[::-1] + [start])
    return cycles


def test_no_import_cycles_in_the_package():
    cycles = import_cycles(package_files())
    assert not cycles, (
        "import cycles between modules of the package (every import counts, TYPE_CHECKING too):\n"
        + "\n".join("  " + " -> ".join(c) for c in cycles)
    )


# ----------------------------------------------------------------------------- the checker itself
def _files(**sources: str) -> dict[str, tuple[str, bool]]:
    out = {}
    for dotted, src in sources.items():
        name = dotted.replace("__", ".")
        is_pkg = name.endswith(".init")
        out[name.removesuffix(".init")] = (textwrap.dedent(src), is_pkg)
    return out


@pytest.mark.parametrize(
    "src",
    [
        "from torchrl_bldg.control import mpc\n",  # absolute
        "import torchrl_bldg.evaluation.closed_loop\n",  # plain import
        "from ..tracking import run\n",  # relative
        "from .. import control\n",  # relative, layer as a name
        "def f():\n    from ..control.mpc import MPCController\n    return MPCController\n",  # function level
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from ..evaluation import closed_loop\n",
    ],
)
def test_checker_flags_a_synthetic_back_edge(src):
    files = _files(torchrl_bldg__envs__fake=src, torchrl_bldg__building__ok="from .constants import N_ZONES\n")
    edges = back_edges(files)
    assert [(m, o) for m, o, _, _ in edges] in (
        [("torchrl_bldg.envs.fake", "control")],
        [("torchrl_bldg.envs.fake", "evaluation")],
        [("torchrl_bldg.envs.fake", "tracking")],
    )


def test_checker_accepts_forward_edges_and_resolves_packages():
    files = _files(
        torchrl_bldg__evaluation__init="from . import closed_loop\nfrom ..envs import BuildingEnv\n",
        torchrl_bldg__evaluation__closed_loop="from ..control import mpc\nfrom ..building.costs import energy\n",
        torchrl_bldg__es__core="from ..ppo import x\n",  # siblings share a rank
    )
    assert back_edges(files) == []
    # a relative import from a package's __init__ resolves against the package itself
    files = _files(torchrl_bldg__building__init="from .rom import ARXModel\nfrom ..envs import BuildingEnv\n")
    assert [(m, o, t) for m, o, _, t in back_edges(files)] == [("torchrl_bldg.building", "envs", "torchrl_bldg.envs")]


def test_checker_counts_imports_of_misplaced_modules_at_their_layer(monkeypatch):
    # a module declared misplaced (it belongs to control/ while it still sits in building/)
    monkeypatch.setitem(MISPLACED, "torchrl_bldg.building.some_controller", ("control", "move it to control/"))
    files = _files(torchrl_bldg__data__gen="def f():\n    from ..building.some_controller import Controller\n")
    assert [(m, o) for m, o, _, _ in back_edges(files)] == [("torchrl_bldg.data.gen", "control")]


def test_checker_rejects_unknown_layers_and_a_heavy_root():
    with pytest.raises(AssertionError, match="not in LAYERS"):
        back_edges(_files(torchrl_bldg__newthing__mod="import os\n"))
    with pytest.raises(AssertionError, match="import-free"):
        back_edges(_files(torchrl_bldg__init="from .envs import BuildingEnv\n"))


@pytest.mark.parametrize(
    "sources, cycle",
    [
        (  # the env <-> adapter cycle of old: one side only under TYPE_CHECKING
            {
                "torchrl_bldg__envs__building_env": "from .controllers import ControllerPolicy\n",
                "torchrl_bldg__envs__controllers": (
                    "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from .building_env import BuildingEnv\n"
                ),
            },
            ["torchrl_bldg.envs.building_env", "torchrl_bldg.envs.controllers", "torchrl_bldg.envs.building_env"],
        ),
        (  # three modules, a function-level import and a module named in ``from pkg import mod``
            {
                "torchrl_bldg__evaluation__a": "from . import b\n",
                "torchrl_bldg__evaluation__b": "import torchrl_bldg.evaluation.c\n",
                "torchrl_bldg__evaluation__c": "def f():\n    from .a import g\n    return g\n",
            },
            [
                "torchrl_bldg.evaluation.a",
                "torchrl_bldg.evaluation.b",
                "torchrl_bldg.evaluation.c",
                "torchrl_bldg.evaluation.a",
            ],
        ),
        (  # a package whose __init__ imports a submodule that imports the package
            {
                "torchrl_bldg__envs__init": "from .sim import BuildingSim\n",
                "torchrl_bldg__envs__sim": "from ..envs import core\n",
                "torchrl_bldg__envs__core": "",
            },
            ["torchrl_bldg.envs", "torchrl_bldg.envs.sim", "torchrl_bldg.envs"],
        ),
    ],
)
def test_cycle_checker_finds_synthetic_cycles(sources, cycle):
    assert import_cycles(_files(**sources)) == [cycle]


def test_cycle_checker_accepts_a_package_importing_its_modules():
    files = _files(
        torchrl_bldg__envs__init=(
            "from .building_env import BuildingEnv\nfrom .sim import BuildingSim\nfrom . import controllers\n"
        ),
        torchrl_bldg__envs__building_env=(
            "from .sim import BuildingSim\nfrom .controllers import controller_obs\nfrom ..building import constants\n"
        ),
        torchrl_bldg__envs__sim="from .core import get_core\n",
        torchrl_bldg__envs__core="from ..building.constants import N_ZONES\n",
        torchrl_bldg__envs__controllers="from .layout import OBS_SLICES\n",
        torchrl_bldg__building__constants="",
        torchrl_bldg__evaluation__rollout="def f():\n    from ..envs import controller_obs\n",
    )
    assert import_cycles(files) == []
    assert module_imports(files)["torchrl_bldg.envs.building_env"] == {
        "torchrl_bldg.envs.sim",
        "torchrl_bldg.envs.controllers",
        "torchrl_bldg.building.constants",
    }
