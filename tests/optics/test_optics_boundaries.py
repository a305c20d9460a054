"""The optics core stays pure: no store, no CLI, no file formats beyond array-likes."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import labflow.optics

OPTICS = Path(labflow.optics.__file__).parent
FORBIDDEN = ("labflow.store", "labflow.cli", "labflow.recipes", "h5py")


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.add(node.module)
    return names


def test_no_optics_module_imports_the_store_cli_or_file_formats() -> None:
    for path in sorted(OPTICS.glob("*.py")):
        bad = [m for m in imported_modules(path) if m.startswith(FORBIDDEN)]
        assert not bad, f"{path.name} imports {bad}"


@pytest.mark.slow  # a fresh interpreter importing torch: ~5 s on the 2-core machine
def test_importing_optics_does_not_pull_scipy_or_h5py() -> None:
    code = ("import sys, labflow.optics; "
            "print(sorted(m for m in ('scipy', 'h5py', 'labflow.store') if m in sys.modules))")
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert result.stdout.strip() == "[]"
