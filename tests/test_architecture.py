"""The import graph follows the layers of docs/architecture.md: one direction, no cycles.

Every ``import`` in the package and in ``derive/`` is read with ``ast``
(function-level imports included, so a cycle cannot hide inside a function).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "src" / "amv_codegen"

#: lowest first; a module may import its own layer and the layers before it
LAYERS = ("spec", "contract", "laws", "runtime", "sim", "analysis", "replay", "pil", "sweep", "envs", "cli")


def _module_name(path: Path) -> str:
    if path.is_relative_to(PKG):
        rel = path.relative_to(PKG.parent).with_suffix("")
    else:
        rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _sources():
    files = sorted(PKG.rglob("*.py")) + sorted((ROOT / "derive").rglob("*.py"))
    return {_module_name(p): p for p in files}


def _imports(mod: str, path: Path, known: set) -> set:
    """Modules of the project that ``mod`` imports.

    ``from pkg import sub`` is an edge to ``pkg.sub`` and to ``pkg`` (its ``__init__`` runs first and ``sub`` is
    read from its namespace); ``import pkg.sub`` and ``from pkg.sub import x`` are edges to ``pkg.sub`` only.
    """
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = mod.split(".") if is_pkg else mod.split(".")[:-1]
                parts = parts[: len(parts) - (node.level - 1)]
                base = ".".join(parts + ([base] if base else []))
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
            # `from pkg import sub` runs pkg/__init__.py and reads sub from its namespace: an edge to pkg as well
            names.append(base)
        else:
            continue
        for name in names:
            # the longest known prefix: `import amv_codegen.sim.core` is an edge to amv_codegen.sim.core
            while name and name not in known:
                name = name.rpartition(".")[0]
            if name and name != mod:
                out.add(name)
    return out


def _graph():
    src = _sources()
    known = set(src)
    return {m: _imports(m, p, known) for m, p in src.items()}


def _layer(mod: str) -> int | None:
    parts = mod.split(".")
    if parts[0] != "amv_codegen" or len(parts) < 2:
        return None
    if parts[-1] == "__main__":  # `python -m` entry points belong to the command-line layer
        return LAYERS.index("cli")
    return LAYERS.index(parts[1]) if parts[1] in LAYERS else None


def test_every_package_module_belongs_to_a_layer():
    stray = [m for m in _sources() if m.startswith("amv_codegen.") and _layer(m) is None]
    assert stray == []


def test_layers_import_only_downwards():
    bad = []
    for mod, deps in _graph().items():
        lm = _layer(mod)
        if lm is None:
            continue
        for d in deps:
            ld = _layer(d)
            if d.startswith("derive"):
                bad.append(f"{mod} -> {d} (the package never imports derive)")
            elif ld is not None and ld > lm:
                bad.append(f"{mod} ({LAYERS[lm]}) -> {d} ({LAYERS[ld]})")
    assert bad == []


def test_derive_imports_only_the_specification_and_the_contract():
    bad = []
    for mod, deps in _graph().items():
        if not mod.startswith("derive"):
            continue
        for d in deps:
            if d.startswith("amv_codegen") and _layer(d) not in (LAYERS.index("spec"), LAYERS.index("contract")):
                bad.append(f"{mod} -> {d}")
    assert bad == []


def test_import_graph_has_no_cycles():
    graph = _graph()
    # package __init__ modules that re-export their submodules are nodes too (`from pkg import sub` is an edge to
    # pkg, see _imports), so a cycle through a re-export fails here; a cycle is a back edge in a DFS
    color: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        color[m] = 1
        stack.append(m)
        for d in sorted(graph.get(m, ())):
            if color.get(d) == 1:
                cycles.append(stack[stack.index(d):] + [d])
            elif d not in color:
                visit(d, stack)
        stack.pop()
        color[m] = 2

    for m in sorted(graph):
        if m not in color:
            visit(m, [])
    assert cycles == []


def test_from_package_import_is_an_edge_to_the_package_init(tmp_path):
    """``from pkg import sub`` depends on ``pkg/__init__.py``: a cycle through a package re-export is seen."""
    mod = tmp_path / "mod.py"
    mod.write_text("from amv_codegen.sim import compiled_loop\nimport amv_codegen.sim.result as result\n")
    known = {"amv_codegen.sim", "amv_codegen.sim.compiled_loop", "amv_codegen.sim.result"}
    assert _imports("amv_codegen.sim.mod", mod, known) == known


def test_lower_layers_never_run_derive():
    """No module below the command line starts ``python -m derive`` (the runtime uses what derive wrote)."""
    offenders = []
    for mod, path in _sources().items():
        lm = _layer(mod)
        if lm is None or lm >= LAYERS.index("cli"):
            continue
        text = path.read_text()
        if '"derive"' in text or "'derive'" in text:
            offenders.append(mod)
    assert offenders == []


@pytest.mark.parametrize("layer", LAYERS)
def test_each_layer_is_a_folder_with_a_docstring(layer):
    init = PKG / layer / "__init__.py"
    assert init.exists()
    assert ast.get_docstring(ast.parse(init.read_text()))
