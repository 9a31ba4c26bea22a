"""Who may import whom (docs/architecture.md), checked on the source with ``ast``: every import
statement counts, those inside functions too, since the service's image has no torch at all."""
from __future__ import annotations

import ast
from pathlib import Path

from tests.support.paths import REPO_ROOT

# Package -> the top-level modules it must never import.
FORBIDDEN = {
    # The shared geometry: numpy + OpenCV, imported by everything, importing none of it.
    "grasp": {"torch", "onnx", "onnxruntime", "fastapi", "training", "export", "service", "bench"},
    # The service runs from requirements/service.txt alone: no torch, no onnx, no training code.
    "service": {"torch", "onnx", "training", "export", "bench"},
    # Training knows the geometry, never the deployment around it.
    "training": {"service", "export", "bench"},
    "export": {"service", "bench"},
}


def imported_modules(source: str) -> list[tuple[int, str]]:
    """``(line, module)`` of every absolute import in ``source`` (relative ones stay in their package)."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def layering_violations(root: Path, forbidden: dict[str, set[str]] = FORBIDDEN) -> list[str]:
    """``path:line: package imports module`` for each import that breaks ``forbidden``."""
    violations = []
    for package, banned in sorted(forbidden.items()):
        for path in sorted((root / package).rglob("*.py")):
            for line, module in imported_modules(path.read_text()):
                if module.split(".")[0] in banned:
                    violations.append(f"{path.relative_to(root)}:{line}: {package} imports {module}")
    return violations


def test_packages_import_only_what_their_layer_allows():
    assert layering_violations(REPO_ROOT) == []


def test_a_forbidden_import_is_reported_with_its_place(tmp_path):
    (tmp_path / "grasp").mkdir()
    (tmp_path / "grasp" / "fine.py").write_text("import numpy as np\nfrom grasp.rectangle import Grasp\n")
    (tmp_path / "grasp" / "bad.py").write_text("import cv2\n\ndef f():\n    from torch import nn\n    return nn\n")
    (tmp_path / "service").mkdir()
    (tmp_path / "service" / "app.py").write_text("from training.model import build_model\nfrom . import schemas\n")
    assert layering_violations(tmp_path) == ["grasp/bad.py:4: grasp imports torch",
                                             "service/app.py:1: service imports training.model"]
