"""The package's layers: the import graph read from the source follows the README's order
(docs/design.md §1).

Every ``import`` and ``from ... import`` of a hisrig module counts, at module level, inside
functions and under ``TYPE_CHECKING`` alike: a lazy import is still a dependency.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "hisrig"

LAYERS = ("core", "model", "identification", "sim", "io", "drivers", "plotting", "design", "campaign", "cli")
"""Lowest first: a module imports modules of its own layer or of lower ones (README, Layout).

``core`` is the package's top-level modules (errors, units, frames, jsondoc, ...); ``cli`` also
holds the package facade (``hisrig/__init__.py``, which re-exports, and ``__main__``)."""

ALLOWED_CYCLES: frozenset[frozenset[str]] = frozenset()

CAN_FREE = ("hisrig.campaign.analysis", "hisrig.drivers.limits", "hisrig.drivers.trajectories")
"""Offline analysis, the actuator's limits and setpoint shaping, and the test programs: nothing
they import outside :mod:`hisrig.io` (the recording reader) may need python-can."""


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def layer_of(module: str) -> str:
    parts = module.split(".")
    if len(parts) == 1 or parts[1] == "__main__":
        return "cli"
    if parts[1] in LAYERS:
        return parts[1]
    if parts[1] == "data":
        return "core"
    if not (PACKAGE / parts[1]).is_dir():
        return "core"
    raise AssertionError(f"{module}: a subpackage without a layer; add it to LAYERS")


def imported(source: str, module: str, is_package: bool, known: set[str]) -> Iterator[tuple[str, int]]:
    """(hisrig module, line) of every import in ``source``, resolved to the modules in ``known``."""
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = module.split(".") if is_package else module.split(".")[:-1]
                pkg = pkg[: len(pkg) - (node.level - 1)]
                base = ".".join([*pkg, base] if base else pkg)
            subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in known]
            targets = subs + ([base] if len(subs) < len(node.names) else [])
        else:
            continue
        for target in targets:
            parts = target.split(".")
            if parts[0] != "hisrig":
                continue
            while ".".join(parts) not in known:
                parts.pop()
            name = ".".join(parts)
            if name != module:
                yield name, node.lineno


def third_party(source: str) -> set[str]:
    """Top-level names of the non-hisrig modules ``source`` imports (absolute imports)."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out - {"hisrig"}


def _graph() -> tuple[dict[str, dict[str, int]], dict[str, set[str]]]:
    files = {module_name(p): p for p in PACKAGE.rglob("*.py")}
    known = set(files)
    edges: dict[str, dict[str, int]] = {}
    external: dict[str, set[str]] = {}
    for name, path in files.items():
        text = path.read_text(encoding="utf-8")
        edges[name] = dict(imported(text, name, path.name == "__init__.py", known))
        external[name] = third_party(text)
    return edges, external


EDGES, EXTERNAL = _graph()


def strongly_connected(edges: dict[str, dict[str, int]]) -> list[set[str]]:
    """Tarjan's components of more than one module."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: list[set[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges.get(v, {}):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(comp)

    for v in sorted(edges):
        if v not in index:
            visit(v)
    return out


def test_the_graph_sees_imports_inside_functions() -> None:
    src = "import numpy\n\ndef f():\n    from hisrig.cli._common import print_json\n    from . import valves\n"
    known = {"hisrig.cli._common", "hisrig.identification.valves", "hisrig.identification.frf"}
    got = dict(imported(src, "hisrig.identification.frf", False, known))
    assert got == {"hisrig.cli._common": 4, "hisrig.identification.valves": 5}
    assert layer_of("hisrig.cli._common") == "cli" and layer_of("hisrig.units") == "core"
    # and the real graph holds function-level edges (campaign.records reads recordings lazily)
    assert "hisrig.io" in EDGES["hisrig.campaign.records"]
    assert strongly_connected({"a": {"b": 1}, "b": {"a": 1}, "c": {"a": 1}}) == [{"a", "b"}]


def test_imports_follow_the_layer_order() -> None:
    bad = [f"{a} ({layer_of(a)}) imports {b} ({layer_of(b)}) at line {line}"
           for a, targets in sorted(EDGES.items()) for b, line in sorted(targets.items())
           if LAYERS.index(layer_of(b)) > LAYERS.index(layer_of(a))]
    assert not bad, "\n".join(bad)


def test_no_import_cycles() -> None:
    cycles = [sorted(c) for c in strongly_connected(EDGES) if frozenset(c) not in ALLOWED_CYCLES]
    assert not cycles, cycles


@pytest.mark.parametrize("layer", ["core", "model", "identification"])
def test_pure_layers_import_only_numpy_and_scipy(layer: str) -> None:
    stdlib = set(sys.stdlib_module_names) | {"__future__"}
    # python-control only inside the optional ``to_control()`` conversions (the [control] extra)
    allowed = stdlib | {"numpy", "scipy"} | ({"control"} if layer == "model" else set())
    bad = {m: sorted(EXTERNAL[m] - allowed) for m in EDGES if layer_of(m) == layer}
    assert not {m: v for m, v in bad.items() if v}


def closure(root: str) -> set[str]:
    """The hisrig modules ``root`` imports, directly or not (all imports, lazy ones too), short of
    :mod:`hisrig.io`."""
    seen: set[str] = set()
    todo = [root]
    while todo:
        m = todo.pop()
        if m in seen or m == "hisrig.io" or m.startswith("hisrig.io."):
            continue
        seen.add(m)
        todo += list(EDGES[m])
    return seen


def test_the_closure_follows_every_edge() -> None:
    # the analysis rebuilds programs, whose pad step is shaped by the actuator's rate limiter
    seen = closure("hisrig.campaign.analysis")
    assert {"hisrig.drivers.trajectories", "hisrig.drivers.limits", "hisrig.sim.truth.decay"} <= seen
    # ActuatorLimits.from_rig reads the stroke of the servo's config (a lazy import)
    assert {"hisrig.drivers.servo", "hisrig.model.params"} <= closure("hisrig.drivers.limits")
    # the commander is on the python-can side
    assert EXTERNAL["hisrig.drivers.actuators"] & {"can"}


@pytest.mark.parametrize("root", CAN_FREE)
def test_offline_modules_need_no_python_can(root: str) -> None:
    """What ``root`` imports (all imports, lazy ones too) never needs python-can."""
    needs_can = sorted(m for m in closure(root) if EXTERNAL[m] & {"can", "cantools"})
    assert not needs_can


def test_pure_layers_do_not_import_io_libraries() -> None:
    code = (
        "import sys\n"
        "for name in ('can', 'mcap', 'matplotlib', 'pandas', 'cantools', 'tqdm'):\n"
        "    sys.modules[name] = None\n"
        "import hisrig, hisrig.model, hisrig.model.modes, hisrig.model.ride, hisrig.model.lumped\n"
        "import importlib, importlib.util\n"
        "for mod in ('hisrig.identification', 'hisrig.sim', 'hisrig.sim.truth', 'hisrig.drivers.trajectories',\n"
        "            'hisrig.drivers.limits'):\n"
        "    if importlib.util.find_spec(mod) is not None:\n"
        "        importlib.import_module(mod)\n"
        "from hisrig.drivers.limits import ActuatorLimits\n"
        "from hisrig.model import load_rig\n"
        "ActuatorLimits.from_rig(load_rig())\n"
        "from hisrig.drivers.trajectories import free_decay_program\n"
        "free_decay_program(1.0, method='step', amplitude_m=0.01)  # shaped by the rate limiter\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "ok"
