"""No import circle among the sitl modules, so none can come back unseen.

The graph is read from the source (every ``import``/``from ... import`` in each module, at top level *and*
inside functions: a lazy import that closes a circle still ties the modules together and breaks as soon as
someone moves it to the top).  ``sitl.hil -> sitl.scenarios.run -> sitl.launch -> sitl.hil`` was one: the
plant setup the sitl process needs now lives in ``sitl.scenarios.setup``.  Then every sitl module is
imported first, on its own, in a fresh interpreter (import order is where a circle shows up as an
ImportError): a fork per module of one interpreter that holds only the third-party libraries; the four modules
of the former circle in the default set (~5 s), all 46 in the slow one (~20 s).
"""

from __future__ import annotations

import ast
import functools
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parent.parent


def _modules(pkg: str) -> dict[str, Path]:
    out = {}
    for path in sorted((REPO / pkg).rglob("*.py")):
        rel = path.relative_to(REPO).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


def _imports(name: str, path: Path, known: set[str]) -> set[str]:
    """The modules of ``known`` that module ``name`` imports anywhere in its source (a package's own
    ``__init__`` counts as imported when a submodule is, unless the importer is inside that package)."""
    is_pkg = path.name == "__init__.py"
    base = name.split(".") if is_pkg else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                anchor = base[:len(base) - node.level + 1]
                mod = ".".join(anchor + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            targets = [mod] + [f"{mod}.{a.name}" for a in node.names]    # "from pkg import submodule"
        for t in targets:
            parts = t.split(".")
            for i in range(1, len(parts) + 1):
                cand = ".".join(parts[:i])
                if cand in known and cand != name and not name.startswith(cand + "."):
                    found.add(cand)
    return found


@functools.cache
def _graph(pkg: str) -> dict[str, set[str]]:
    mods = _modules(pkg)
    known = set(mods)
    return {m: _imports(m, p, known) for m, p in mods.items()}


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component with more than one module (Tarjan), as a sorted list."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_graph_walk_finds_a_circle():
    """The walk sees relative, absolute, lazy and ``from pkg import module`` imports (or the test could not fail)."""
    g = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert _cycles(g) == [["a", "b", "c"]]
    launch = _graph("sitl")["sitl.launch"]
    assert "sitl.hil" in launch                      # top level: from .hil import ...
    run = _graph("sitl")["sitl.scenarios.run"]
    assert "sitl.launch" in run                      # lazy, inside run_scenario: from ..launch import ...
    assert "sitl.scenarios.setup" in run and "sitl.scenarios" not in run   # own package's __init__ not counted
    assert "sitl.scenarios.setup" in _graph("sitl")["sitl.plantconfig"]   # lazy, in build_plant_side


def test_no_import_circle_among_the_sitl_modules():
    cycles = _cycles(_graph("sitl"))
    assert cycles == [], f"import circles among the sitl modules: {cycles}"


CIRCLE = ("sitl.hil", "sitl.scenarios.run", "sitl.launch", "sitl.scenarios.setup")   # the one there was


def _import_each_first(mods) -> None:
    """Import each module first in a process of its own: a fork of one interpreter that has loaded only the
    third-party libraries, so no sitl or autopilot module is loaded before it."""
    code = f"""
import os, sys, importlib, traceback
sys.path.insert(0, {str(REPO)!r})
import numpy, scipy, numba  # noqa: F401  (third-party only: shared by the forks)
failed = []
for m in {list(mods)!r}:
    pid = os.fork()
    if pid == 0:
        try:
            importlib.import_module(m)
        except BaseException:
            traceback.print_exc()
            os._exit(1)
        os._exit(0)
    _, status = os.waitpid(pid, 0)
    if status:
        failed.append(m)
print("FAILED", failed)
sys.exit(1 if failed else 0)
"""
    r = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-4000:]
    assert "FAILED []" in r.stdout


def test_the_former_circle_imports_first_in_a_fresh_interpreter():
    _import_each_first(CIRCLE)


@pytest.mark.slow
def test_every_sitl_module_imports_first_in_a_fresh_interpreter():
    _import_each_first(m for m in _modules("sitl") if not m.endswith("__main__"))


# ---- the autopilot's flight code: controllers by name beside the implementations (control/registry.py), so the
# interface (control/base.py) imports none of them; control.base <-> baseline/nonlinear/reference was a circle
FLIGHT_PREFIXES = ("autopilot.control", "autopilot.estimation", "autopilot.guidance", "autopilot.core",
                   "autopilot.mathk")


def test_no_import_circle_through_the_flight_code():
    graph = _graph("autopilot")
    assert "autopilot.control.base" in graph["autopilot.control.registry"]     # the walk sees this package
    assert "autopilot.control.nonlinear" in graph["autopilot.control.registry"]
    flight = [c for c in _cycles(graph) if any(m.startswith(FLIGHT_PREFIXES) for m in c)]
    assert flight == [], f"import circles through the flight code: {flight}"
    impl = {"autopilot.control.baseline", "autopilot.control.nonlinear", "autopilot.control.reference",
            "autopilot.control.registry"}
    assert not graph["autopilot.control.base"] & impl, "the controller interface imports an implementation"
