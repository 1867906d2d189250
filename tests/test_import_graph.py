"""The package's import structure (docs/architecture.md, "Layers"): no cycle, imports only downwards.

The graph is built from the source with `ast` (tests/support/import_graph.py); nothing is imported.
"""

from __future__ import annotations

import ast

import pytest

from support.import_graph import find_cycle, module_imports, package_edges, package_of

# lowest first; a module may import its own package and packages of strictly lower layers only
LAYERS: list[tuple[str, ...]] = [
    ("errors", "pano3d"),  # "pano3d": the root package (__version__; lazy pano3d.predict / .save)
    ("utils",),
    ("config", "classes", "text"),
    ("geometry", "layers"),
    ("runtime",),  # precision by measurement: times the model's own layers
    ("prediction", "data"),
    ("backbones", "heads"),
    ("model", "losses", "panst3r"),
    ("export", "convert", "train", "refine"),
    ("inference",),
    ("eval",),
    ("recipes", "app"),  # recipe steps that predict and score with eval's code; the web app
    ("cli",),
    ("__main__",),
]
LAYER_OF = {package: rank for rank, packages in enumerate(LAYERS) for package in packages}

# function-level imports outside the CLI: (module, imported module) -> why it cannot be at the top
LAZY_ALLOWED = {
    ("pano3d", "pano3d.inference.predictor"): "pano3d.predict, loaded on first use (start-up time)",
    ("pano3d", "pano3d.export.writer"): "pano3d.save, loaded on first use (start-up time)",
}
START_UP_COMMENT = "start-up"


@pytest.fixture(scope="module")
def graph():
    return module_imports()


def test_every_package_has_a_declared_layer(graph):
    undeclared = sorted({package_of(m) for m in graph} - set(LAYER_OF))
    assert not undeclared, f"add these packages to LAYERS (and docs/architecture.md): {undeclared}"


def test_no_import_cycle_among_modules(graph):
    edges = {module: {target for target, _ in imports.top} for module, imports in graph.items()}
    assert find_cycle(edges) is None, f"import cycle: {' -> '.join(find_cycle(edges))}"


def test_no_cycle_among_packages(graph):
    cycle = find_cycle(package_edges(graph))
    assert cycle is None, f"package cycle: {' -> '.join(cycle)}"


def test_imports_only_go_to_lower_layers(graph):
    wrong = []
    for module, imports in graph.items():
        for target, line in imports.top + imports.lazy:
            if (module, target) in LAZY_ALLOWED:
                continue
            source, dest = package_of(module), package_of(target)
            if source != dest and LAYER_OF.get(dest, -1) >= LAYER_OF.get(source, -1):
                wrong.append(f"{module}:{line} imports {target} ({source} -> {dest})")
    assert not wrong, "imports from a lower layer to a higher (or the same) one:\n" + "\n".join(wrong)


def test_function_level_imports_only_in_the_cli_and_commented(graph):
    wrong = []
    for module, imports in graph.items():
        in_cli = package_of(module) == "cli"
        for target, line in imports.lazy:
            if in_cli or (module, target) in LAZY_ALLOWED:
                continue
            wrong.append(f"{module}:{line} imports {target} inside a function")
        if in_cli and imports.lazy and START_UP_COMMENT not in imports.path.read_text():
            wrong.append(
                f"{module}: function-level imports without a comment saying why ({START_UP_COMMENT})"
            )
    assert not wrong, "\n".join(wrong)


def test_allow_list_entries_are_still_needed_and_commented(graph):
    for (module, target), reason in LAZY_ALLOWED.items():
        lines = {line for t, line in graph[module].lazy if t == target}
        assert lines, f"{module} no longer imports {target} lazily: remove it from LAZY_ALLOWED ({reason})"
        source = graph[module].path.read_text().splitlines()
        for line in lines:
            before = source[max(0, line - 4) : line]
            assert any("#" in text for text in before), f"{module}:{line}: say why this import is lazy"


def test_graph_builder_sees_relative_lazy_and_type_checking_imports(tmp_path):
    package = tmp_path / "pano3d"
    (package / "sub").mkdir(parents=True)
    (package / "__init__.py").write_text("")
    (package / "a.py").write_text("from pano3d import b\n")
    (package / "b.py").write_text(
        "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pano3d import a\n"
        "def f():\n    from .sub import c\n"
    )
    (package / "sub" / "__init__.py").write_text("")
    (package / "sub" / "c.py").write_text("from .. import a\n")
    found = module_imports(tmp_path)
    assert [t for t, _ in found["pano3d.a"].top] == ["pano3d.b"]
    assert found["pano3d.b"].top == [] and [t for t, _ in found["pano3d.b"].lazy] == ["pano3d.sub.c"]
    assert [t for t, _ in found["pano3d.sub.c"].top] == ["pano3d.a"]
    edges = {m: {t for t, _ in i.top + i.lazy} for m, i in found.items()}
    assert find_cycle(edges) is not None  # a -> b -(lazy)-> sub.c -> a
    ast.parse((package / "b.py").read_text())
