"""The layout rules of the packages, read from the sources: no import cycles (imports inside
functions included), no private name used across modules, and ``aeb`` free of SUMO and I/O
libraries (docs/design-decisions.md)."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.conftest import REPO_ROOT

PACKAGES = ("aeb", "cosim", "analysis", "sumo_nets")
#: What the controller package must not import: SUMO, the co-simulation, the analysis, file
#: formats and figures (a trace as a pandas frame is data, not I/O).
AEB_FORBIDDEN = ("libsumo", "traci", "sumolib", "cosim", "analysis", "pyarrow", "matplotlib")


def _modules() -> dict[str, Path]:
    """{dotted module name: its file} of every project module."""
    out = {}
    for pkg in PACKAGES:
        for path in sorted((REPO_ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(REPO_ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join(parts)] = path
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING"
    )


def _imports(name: str, path: Path, modules: dict[str, Path]) -> list[tuple[str, list[str], int]]:
    """(imported module, names taken from it, line) for every runtime import in the file."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    skip: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and _is_type_checking(node):
            skip.update(id(n) for b in node.body for n in ast.walk(b))
    found = []
    for node in ast.walk(tree):
        if id(node) in skip:
            continue
        if isinstance(node, ast.Import):
            found += [(a.name, [], node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(up + ([base] if base else []))
            for a in node.names:
                sub = f"{base}.{a.name}"
                if sub in modules:  # `from package import module`
                    found.append((sub, [], node.lineno))
                else:
                    found.append((base, [a.name], node.lineno))
    return found


def _graph() -> dict[str, set[str]]:
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for m, path in modules.items():
        for target, _, _ in _imports(m, path, modules):
            if target in modules and target != m:
                graph[m].add(target)
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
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

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_the_import_graph_finds_a_planted_cycle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_cycles_between_project_modules():
    graph = _graph()
    assert len(graph) > 60 and graph["cosim.batch.scheduler"]  # the sources were read
    assert _cycles(graph) == []


def test_no_private_name_is_imported_from_another_module():
    modules = _modules()
    bad = []
    for m, path in modules.items():
        for target, names, line in _imports(m, path, modules):
            if target.split(".")[0] not in PACKAGES or target == m:
                continue
            for n in names:
                # a compiled module of the package (its source beside it) is the package's own
                compiled = (REPO_ROOT / target.replace(".", "/") / f"{n}.cpp").is_file()
                if n.startswith("_") and not (compiled and m.rpartition(".")[0] == target):
                    bad.append(f"{path.relative_to(REPO_ROOT)}:{line}: {target}.{n}")
    assert bad == []


def test_aeb_imports_no_sumo_cosim_analysis_or_file_formats():
    modules = _modules()
    bad = []
    for m, path in modules.items():
        if m.split(".")[0] != "aeb":
            continue
        for target, _, line in _imports(m, path, modules):
            if target.split(".")[0] in AEB_FORBIDDEN:
                bad.append(f"{path.relative_to(REPO_ROOT)}:{line}: {target}")
    assert bad == []
