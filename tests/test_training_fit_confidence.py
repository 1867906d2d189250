"""training/fit_confidence.py stays a thin command line over pano3d.recipes.confidence_fit."""

import ast
from pathlib import Path

SCRIPT = Path(__file__).parents[1] / "training" / "fit_confidence.py"


def test_the_script_only_parses_and_calls_the_package():
    tree = ast.parse(SCRIPT.read_text())
    functions = [node.name for node in tree.body if isinstance(node, ast.FunctionDef)]
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert functions == ["main"] and "pano3d.recipes.confidence_fit" in imported
