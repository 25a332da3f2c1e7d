"""Code shape: the package's imports run one way, and no module is over 400 lines."""
from __future__ import annotations

import ast
from pathlib import Path

import heritage3d

PKG = Path(heritage3d.__file__).parent
MAX_LINES = 400


def module_name(path: Path) -> str:
    parts = list(path.relative_to(PKG.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def package_modules() -> dict[str, Path]:
    return {module_name(p): p for p in sorted(PKG.rglob("*.py"))}


def imported(tree: ast.AST, name: str, is_package: bool, known: set[str]) -> set[str]:
    """The package modules a module's source imports, at any depth (module level,
    inside functions, under ``if TYPE_CHECKING``): ``import a.b``, ``from a import b``
    (b a module or a name in a) and relative forms. Importing ``a.b.c`` runs ``a`` and
    ``a.b`` first, so those parents count too, except the importer's own parents (they
    are already running when it runs); ``from . import x`` names the parent itself."""
    here = name if is_package else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = here.split(".")
                anchor = anchor[:len(anchor) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in known else base for a in node.names]
        else:
            continue
        for t in targets:
            if t in known and t != name:
                out.add(t)
            parts = t.split(".")
            for i in range(1, len(parts)):  # parents run first, unless they are ours (already running)
                m = ".".join(parts[:i])
                if m in known and not (name == m or name.startswith(m + ".")):
                    out.add(m)
    return out


def import_graph() -> dict[str, set[str]]:
    mods = package_modules()
    known = set(mods)
    graph = {}
    for name, path in mods.items():
        tree = ast.parse(path.read_text(), str(path))
        # every module imports the root package (its logger, __version__): not an edge of interest
        graph[name] = imported(tree, name, path.name == "__init__.py", known) - {"heritage3d"}
    return graph


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle [a, b, ..., a] of a directed graph, or None (iterative depth-first search)."""
    colour = {n: 0 for n in graph}  # 0 new, 1 on the stack, 2 done
    for start in sorted(graph):
        if colour[start]:
            continue
        stack = [(start, iter(sorted(graph[start])))]
        path = [start]
        colour[start] = 1
        while stack:
            node, it = stack[-1]
            nxt = next(it, None)
            if nxt is None:
                colour[node] = 2
                stack.pop()
                path.pop()
            elif colour[nxt] == 1:
                return path[path.index(nxt):] + [nxt]
            elif colour[nxt] == 0:
                colour[nxt] = 1
                stack.append((nxt, iter(sorted(graph[nxt]))))
                path.append(nxt)
    return None


def test_find_cycle_sees_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_graph_sees_function_level_and_relative_imports():
    tree = ast.parse("from .b import f\ndef g():\n    from ..c import d\n    import p.q\n")
    known = {"p", "p.a", "p.b", "p.c", "p.c.d", "p.q"}
    assert imported(tree, "p.a", False, known) == {"p.b", "p.q"}  # `..c` from p.a is outside p
    assert imported(tree, "p.c.e", False, known | {"p.c.e"}) == {"p.c.d", "p.q"}
    assert imported(ast.parse("from . import x"), "p.c.e", False, known) == {"p.c"}
    assert imported(ast.parse("import p.c.d"), "x", False, known | {"x"}) == {"p", "p.c", "p.c.d"}
    assert "heritage3d.index" in import_graph()["heritage3d.export"]


def test_imports_are_acyclic():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)


def test_no_module_over_400_lines():
    long = {str(p.relative_to(PKG.parent)): n for p in PKG.rglob("*.py")
            if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


LAYERS = {"__main__": 4, "cli": 3, "pipeline": 2, "demo": 2, "batch": 2, "testing": 2}  # every other package is a stage (1) or core (0)


def unit(module: str) -> str:
    """The top-level unit of a module: ``heritage3d.fuse.vote`` -> ``fuse``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def layer(u: str) -> int:
    return 0 if u == "core" else LAYERS.get(u, 1)


def package_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Edges between top-level units (core, the stages, pipeline, cli) of the module graph."""
    out: dict[str, set[str]] = {}
    for a, targets in graph.items():
        out.setdefault(unit(a), set()).update(unit(b) for b in targets if unit(b) != unit(a))
    return out


def test_package_graph_sees_cycles_between_packages():
    graph = {"heritage3d.a.x": {"heritage3d.b.y"}, "heritage3d.b.y": set(), "heritage3d.b.z": {"heritage3d.a"}}
    assert find_cycle(package_graph(graph)) == ["a", "b", "a"]


def test_packages_are_acyclic():
    cycle = find_cycle(package_graph(import_graph()))
    assert cycle is None, "package cycle: " + " -> ".join(cycle)


def test_no_package_imports_one_above_it():
    """cli -> pipeline (run, demo, batch) -> stages -> core: imports run one way."""
    up = sorted(f"{a} -> {b}" for a, targets in import_graph().items() for b in targets
                if layer(unit(b)) > layer(unit(a)))
    assert not up, "imports from a layer above: " + "; ".join(up)
