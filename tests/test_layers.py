"""The package structure cannot decay: layers import only downward, no cycles, no private names.

Walks every import of msmpc and uccd with the AST — module level and inside functions — and
fails on

* an upward import: each layer (``model`` < ``problem`` < ``qp`` < ``solvers`` <
  ``control`` < ``experiments``) imports only from itself, the layers below and the root
  utilities; a root utility imports no layer;
* an import cycle between modules (function-level imports included);
* a private name (``_x``) imported from another module, unless that module is private
  (``_x.py``: scipy's convention for shared helpers);
* an attribute ``obj._x`` read on another module's object (``_x`` assigned nowhere in the
  reading module);
* a function longer than 80 lines or a class longer than 400;
* a top-level namespace over 35 names, or without the names outside tests use.
"""

from __future__ import annotations

import ast
import pathlib

import networkx as nx
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LAYERS = ("model", "problem", "qp", "solvers", "control", "experiments")
MAX_FUNCTION_LINES, MAX_CLASS_LINES = 80, 400


def _modules(package: str) -> dict[str, pathlib.Path]:
    out = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = {**_modules("msmpc"), **_modules("uccd")}


def _imports(name: str, path: pathlib.Path) -> list[tuple[str, str, int]]:
    """``(target module, imported name or "", line)`` of every import in one module."""
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found += [(a.name, "", node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                found.append((sub, "", node.lineno) if sub in MODULES else
                             (target, alias.name, node.lineno))  # fmt: skip
    return [f for f in found if f[0] in MODULES]


IMPORTS = {name: _imports(name, path) for name, path in MODULES.items()}


def _layer(module: str) -> int | None:
    """Index of the layer of an msmpc module; None for a root utility (or uccd)."""
    parts = module.split(".")
    if parts[0] == "msmpc" and len(parts) > 1 and parts[1] in LAYERS:
        return LAYERS.index(parts[1])
    return None


def test_layers_import_only_downward():
    upward = []
    for name, found in IMPORTS.items():
        if not name.startswith("msmpc.") or name == "msmpc":
            continue
        mine = _layer(name)
        for target, _, line in found:
            if not target.startswith("msmpc.") or target == name:
                continue
            theirs = _layer(target)
            if theirs is None:
                continue  # a root utility: importable from anywhere
            if mine is None or theirs > mine:
                upward.append(f"{MODULES[name].relative_to(ROOT)}:{line} imports {target}")
    assert not upward, "upward imports:\n" + "\n".join(upward)


def test_no_import_cycles():
    graph = nx.DiGraph()
    for name, found in IMPORTS.items():
        graph.add_node(name)
        for target, _, _ in found:
            if target != name and not name.startswith(target + "."):
                graph.add_edge(name, target)  # a package's own __init__ is not a cycle
    cycles = [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]
    assert not cycles, f"import cycles: {cycles}"


def test_no_private_names_across_modules():
    leaks = []
    for name, found in IMPORTS.items():
        for target, imported, line in found:
            private_module = target.rsplit(".", 1)[-1].startswith("_")
            if imported.startswith("_") and not private_module and target != name:
                leaks.append(f"{MODULES[name].relative_to(ROOT)}:{line} {target}.{imported}")
    assert not leaks, "private names imported across modules:\n" + "\n".join(leaks)


def _assigned_private_names(tree: ast.AST) -> set[str]:
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store):
            names.add(node.attr)
        elif isinstance(node, (ast.FunctionDef, ast.ClassDef, ast.Name)):
            names.add(getattr(node, "name", None) or getattr(node, "id", ""))
        elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            names.add(node.target.id)
        elif isinstance(node, ast.Call) and getattr(node.func, "id", "") == "setattr":
            if len(node.args) > 1 and isinstance(node.args[1], ast.Constant):
                names.add(str(node.args[1].value))
    return {n for n in names if n.startswith("_")}


def test_no_private_attributes_of_other_modules():
    reaches = []
    for path in MODULES.values():
        tree = ast.parse(path.read_text())
        own = _assigned_private_names(tree)
        for node in ast.walk(tree):
            if not (isinstance(node, ast.Attribute) and node.attr.startswith("_")):
                continue
            if node.attr.startswith("__") or node.attr in own:
                continue
            if isinstance(node.value, ast.Name) and node.value.id in ("self", "cls"):
                continue
            reaches.append(f"{path.relative_to(ROOT)}:{node.lineno} {ast.unparse(node)}")
    assert not reaches, "private attributes of other modules' objects:\n" + "\n".join(reaches)


@pytest.mark.parametrize("name", sorted(MODULES))
def test_functions_and_classes_fit_one_screen(name):
    long = []
    for node in ast.walk(ast.parse(MODULES[name].read_text())):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            lines = node.end_lineno - node.lineno + 1
            limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES
            if lines > limit:
                long.append(f"{node.name}: {lines} lines (limit {limit})")
    assert not long, f"{name}: " + "; ".join(long)


CONTRACT = (
    "LinearSystem DiscreteSystem NonlinearSystem ContinuousPlant Box Polytope "
    "MultiStageProblem QuadraticCost LinearConstraint ScenarioTree solve Plan MPC "
    "closed_loop ClosedLoopResult SuccessiveLinearizationMPC OffsetFreeMPC KalmanFilter "
    "ExtendedKalmanFilter MSMPCError InfeasibleError load available_solvers"
).split()


def test_top_level_is_the_user_api():
    import msmpc

    assert len(msmpc.__all__) <= 35
    assert set(CONTRACT) <= set(msmpc.__all__)
    assert all(getattr(msmpc, n) is not None for n in msmpc.__all__)
    # the engine room is public under its layer
    import msmpc.qp
    import msmpc.solvers

    for layer, names in (
        (msmpc.qp, ("assemble", "TreeQP", "condense_qp", "reduce_qp", "step_qp")),
        (msmpc.solvers, ("PIQPWorkspace", "DAQPWorkspace", "solve_qp", "AffineKernel")),
    ):
        assert set(names) <= set(layer.__all__)


def test_no_module_is_shadowed_by_a_function_of_its_package():
    """``msmpc.x.y`` names one thing: a submodule is never hidden by a re-exported name."""
    import importlib

    clashes = []
    for name in MODULES:
        if "." not in name:
            continue
        parent, leaf = name.rsplit(".", 1)
        obj = getattr(importlib.import_module(parent), leaf, None)
        module = importlib.import_module(name)
        if obj is not None and obj is not module:
            clashes.append(f"{parent}.{leaf} is {type(obj).__name__}, not the module")
    assert not clashes, clashes


def test_the_tuning_table_is_the_code():
    """docs/layout.md's table of tuning defaults states the values the code uses."""
    import importlib
    import re

    text = (ROOT / "docs" / "layout.md").read_text()
    rows = re.findall(r"^\| `(msmpc\.[\w.]+)` \| `([^`]+)` \|", text, flags=re.M)
    assert len(rows) >= 20
    for full, value in rows:
        module, name = full.rsplit(".", 1)
        assert repr(getattr(importlib.import_module(module), name)) == value, full
