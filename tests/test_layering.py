"""Imports only go down the layer chain (STYLE.md section 1); torch lives only in nn."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "morphvq"
LAYERS = ["io", "geometry", "nn", "matching", "evaluation", "visualisation", "workflow", "cli"]
TORCH_FREE = {"io", "geometry", "matching", "evaluation", "visualisation"}


def _imports(path: Path) -> list[tuple[int, str]]:
    tree = ast.parse(path.read_text())
    found = []
    relative_base = path.relative_to(PACKAGE).parts[:-1]
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = list(relative_base)[: len(relative_base) - (node.level - 1)]
                module = ".".join(["morphvq", *base, *([node.module] if node.module else [])])
            else:
                module = node.module or ""
            found.append((node.lineno, module))
        elif isinstance(node, ast.Import):
            found.extend((node.lineno, alias.name) for alias in node.names)
    return found


def _layer(module: str) -> str | None:
    parts = module.split(".")
    if parts[0] != "morphvq" or len(parts) < 2:
        return None
    return parts[1] if parts[1] in LAYERS else None


@pytest.mark.parametrize("layer", LAYERS)
def test_no_upward_imports(layer):
    rank = LAYERS.index(layer)
    offenders = []
    for path in (PACKAGE / layer).rglob("*.py"):
        for line, module in _imports(path):
            target = _layer(module)
            if target is not None and LAYERS.index(target) > rank:
                offenders.append(f"{path.relative_to(PACKAGE)}:{line} imports {module}")
            if layer in TORCH_FREE and module.split(".")[0] == "torch":
                offenders.append(f"{path.relative_to(PACKAGE)}:{line} imports torch")
    assert not offenders, "\n".join(offenders)
