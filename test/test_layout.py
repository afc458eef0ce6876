"""The package's layout: no import circles anywhere in mppi_guidance_ros (imports inside functions count),
no module of nodes/ assigns to a private attribute of a core object (a solver's ``_U``, ``_iter``,
``_kernel``, ...): the nodes use the solvers' public methods; no module is over ``MAX_LINES``; and a setting or cost
term is named in at most four package files."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "mppi_guidance_ros"


def _modules() -> dict[str, Path]:
    """Dotted module name -> file, for every module of the package (a package is its ``__init__``)."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def import_graph(modules: dict[str, Path]) -> dict[str, set[str]]:
    """Module -> the package's modules it imports: every ``import`` and ``from ... import`` in the file, at any
    depth (functions, methods, conditionals), relative ones resolved; ``from a import b`` is an import of the
    module ``a.b`` where that is one, else of ``a``."""
    graph = {}
    for name, path in modules.items():
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[:len(package.split(".")) - (node.level - 1)]
                    target = ".".join(base + ([node.module] if node.module else []))
                else:
                    target = node.module
                for a in node.names:
                    sub = f"{target}.{a.name}"
                    deps.add(sub if sub in modules else target)
        graph[name] = {d for d in deps if d in modules and d != name}
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index, low, stack, on_stack, out = {}, {}, [], set(), []

    def visit(v):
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
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_package_has_no_import_circles():
    modules = _modules()
    graph = import_graph(modules)
    # the graph sees imports inside functions (the controller builds its fleet in __init__) and relative ones
    assert "mppi_guidance_ros.nodes.fleet" in graph["mppi_guidance_ros.nodes.mppi_controller"]
    assert "mppi_guidance_ros.core.mppi" in graph["mppi_guidance_ros.nodes.realtime"]
    found = circles(graph)
    assert not found, "import circles:\n" + "\n".join(
        " <-> ".join(c) + ": " + "; ".join(f"{a} -> {b}" for a in c for b in sorted(graph[a]) if b in c)
        for c in found)


def test_the_circle_finder_finds_a_circle_through_a_function_level_import(tmp_path):
    a, b, c = tmp_path / "a.py", tmp_path / "b.py", tmp_path / "c.py"
    a.write_text("from .b import x\n")
    b.write_text("def f():\n    from . import c\n")
    c.write_text("import os\nfrom .a import y\n")
    mods = {"p.a": a, "p.b": b, "p.c": c}
    graph = import_graph(mods)
    assert graph == {"p.a": {"p.b"}, "p.b": {"p.c"}, "p.c": {"p.a"}}
    assert circles(graph) == [["p.a", "p.b", "p.c"]]
    c.write_text("import os\n")
    assert circles(import_graph(mods)) == []


# --------------------------------------------------------------------------- private state
def core_private_names() -> set[str]:
    """The private attributes (``self._x = ...``) of every class in core/: the solvers' own state."""
    names = set()
    for path in (PACKAGE / "core").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and isinstance(node.ctx, ast.Store) and _is_self(node.value) \
                    and _private(node.attr):
                names.add(node.attr)
    return names


def _private(attr: str) -> bool:
    return attr.startswith("_") and not attr.startswith("__")


def _is_self(node) -> bool:
    return isinstance(node, ast.Name) and node.id == "self"


def _targets(node):
    if isinstance(node, ast.Assign):
        todo = list(node.targets)
    elif isinstance(node, (ast.AugAssign, ast.AnnAssign)):
        todo = [node.target]
    elif isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "setattr" \
            and len(node.args) >= 2 and isinstance(node.args[1], ast.Constant):
        return [("setattr", node.args[0], node.args[1].value)]
    else:
        return []
    out = []
    while todo:
        t = todo.pop()
        if isinstance(t, (ast.Tuple, ast.List)):
            todo.extend(t.elts)
        elif isinstance(t, ast.Starred):
            todo.append(t.value)
        else:
            while isinstance(t, (ast.Attribute, ast.Subscript)):  # x._U[...] = and x._kernel._U = write both
                if isinstance(t, ast.Attribute):
                    out.append(("assign", t.value, t.attr))
                t = t.value
    return out


def foreign_private_writes(source: str, private: set[str]) -> list[str]:
    """Assignments (``=``, ``+=``, an element through ``[...]``, ``setattr``) to an attribute in ``private`` of
    anything but ``self``."""
    out = []
    for node in ast.walk(ast.parse(source)):
        for _, owner, attr in _targets(node):
            if attr in private and not _is_self(owner):
                out.append((node.lineno, f"line {node.lineno}: {ast.unparse(owner)}.{attr}"))
    return [text for _, text in sorted(out, key=lambda x: x[0])]


def test_no_node_module_writes_a_solvers_private_state():
    private = core_private_names()
    assert {"_U", "_iter", "_kernel", "_stream"} <= private   # the solvers' sequences, noise counters, kernel
    found = {}
    for path in sorted((PACKAGE / "nodes").rglob("*.py")):
        bad = foreign_private_writes(path.read_text(), private)
        if bad:
            found[str(path.relative_to(PACKAGE))] = bad
    assert not found, found


def test_the_private_state_check_sees_writes_through_attributes_elements_and_setattr():
    private = {"_U", "_iter", "_kernel"}
    src = ("s._iter = 3\nm._kernel._U[...] = u\nk._U[0] += 1\na, b._U = 1, 2\nsetattr(s, '_iter', 4)\n"
           "self._U = 0\nself._kernel = None\nx = s._U\nv.iters = 1\n")
    assert foreign_private_writes(src, private) == [
        "line 1: s._iter", "line 2: m._kernel._U", "line 2: m._kernel", "line 3: k._U", "line 4: b._U",
        "line 5: s._iter"]


MAX_LINES = 600  # a module holds one room; the CUDA sources (one kernel file each) are exempt


def test_no_module_of_the_package_is_over_the_line_limit():
    over = {str(p.relative_to(PACKAGE)): n for p in PACKAGE.rglob("*.py")
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > MAX_LINES}
    assert not over, f"split these along their seams: {over}"


def files_naming(word: str) -> list[str]:
    """The package's Python files whose text names ``word``."""
    return sorted(str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if word in p.read_text())


# A setting or cost term has one home: its row in core/settings.py (and core/terms.py for a term), plus the bodies
# that compute it (the array path's costs.py, the jit's rollout) and the array engine's use of a sampling setting.
@pytest.mark.parametrize("word", ["plan_margin", "corridor"])
def test_a_setting_and_a_cost_term_are_named_in_at_most_four_package_files(word):
    named = files_naming(word)
    assert len(named) <= 4, named
