"""The import graph of the `pano3d` package, built from the source with `ast` (nothing is imported).

`module_imports()` maps every module (dotted name) to the pano3d modules it imports, split into
module-level imports and function-level (lazy) imports. `package_of` folds a module into its package
(`pano3d.inference.predictor` -> `inference`), the unit of the layer order.
"""

from __future__ import annotations

import ast
from dataclasses import dataclass, field
from pathlib import Path

SRC = Path(__file__).resolve().parents[2] / "src"
ROOT_PACKAGE = "pano3d"


@dataclass
class ModuleImports:
    """Imports of one module: `top` at module level (incl. inside if/try), `lazy` inside functions.

    Each entry is (imported module, line number)."""

    path: Path
    top: list[tuple[str, int]] = field(default_factory=list)
    lazy: list[tuple[str, int]] = field(default_factory=list)


def module_name(path: Path, src: Path = SRC) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _resolve(module: str, node: ast.ImportFrom, is_package: bool) -> str:
    if node.level == 0:
        return node.module or ""
    base = module.split(".")
    if not is_package:
        base = base[:-1]
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def _known(name: str, modules: set[str]) -> str | None:
    """The longest prefix of `name` that is a pano3d module (a `from pkg import submodule` counts as pkg)."""
    while name:
        if name in modules:
            return name
        name = name.rpartition(".")[0]
    return None


def _imports_of(tree: ast.AST, module: str, is_package: bool, modules: set[str]) -> ModuleImports:
    result = ModuleImports(path=Path())

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            lazy = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            targets: list[str] = []
            if isinstance(child, ast.Import):
                targets = [alias.name for alias in child.names]
            elif isinstance(child, ast.ImportFrom):
                base = _resolve(module, child, is_package)
                targets = [f"{base}.{alias.name}" for alias in child.names]
            for target in targets:
                found = _known(target, modules)
                if found is not None and found != module:
                    (result.lazy if in_function else result.top).append((found, child.lineno))
            if not (isinstance(child, ast.If) and _is_type_checking(child)):
                visit(child, lazy)

    visit(tree, False)
    return result


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def module_imports(src: Path = SRC) -> dict[str, ModuleImports]:
    """Every module under src/pano3d -> its pano3d imports (TYPE_CHECKING blocks are skipped)."""
    paths = sorted((src / ROOT_PACKAGE).rglob("*.py"))
    modules = {module_name(p, src) for p in paths}
    graph = {}
    for path in paths:
        name = module_name(path, src)
        tree = ast.parse(path.read_text(), filename=str(path))
        imports = _imports_of(tree, name, path.name == "__init__.py", modules)
        imports.path = path
        graph[name] = imports
    return graph


def package_of(module: str) -> str:
    """`pano3d.inference.predictor` -> `inference`; `pano3d.config` -> `config`; `pano3d` -> `pano3d`."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else parts[0]


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One cycle (a list of nodes, first == last) of a directed graph, or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state:
            found = visit(node)
            if found:
                return found
    return None


def package_edges(graph: dict[str, ModuleImports], lazy: bool = False) -> dict[str, set[str]]:
    """Package -> packages it imports (module level; with `lazy`, function-level imports too)."""
    edges: dict[str, set[str]] = {}
    for module, imports in graph.items():
        src = package_of(module)
        targets = imports.top + (imports.lazy if lazy else [])
        edges.setdefault(src, set()).update(
            package_of(t) for t, _ in targets if package_of(t) != src
        )
    return edges


def mermaid(edges: dict[str, set[str]], lazy: dict[str, set[str]] | None = None) -> str:
    """A mermaid flowchart of the package graph: one arrow per importing -> imported package,
    dotted where the import is only inside functions (`lazy`: package_edges(graph, lazy=True))."""
    lines = ["flowchart TD"]
    for src in sorted(set(edges) | set(lazy or {})):
        for dst in sorted(edges.get(src, set())):
            lines.append(f"    {src} --> {dst}")
        for dst in sorted((lazy or {}).get(src, set()) - edges.get(src, set())):
            lines.append(f"    {src} -.-> {dst}")
    return "\n".join(lines)


if __name__ == "__main__":  # python tests/support/import_graph.py [SRC]: the graph of docs/architecture.md
    import sys

    found = module_imports(Path(sys.argv[1]) if len(sys.argv) > 1 else SRC)
    print(mermaid(package_edges(found), package_edges(found, lazy=True)))
