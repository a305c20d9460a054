"""``.ci/run`` checks what the repository configures: the real data is there, then ruff and mypy."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_ci_stops_in_one_line_when_the_real_data_is_missing(tmp_path):
    """A checkout without ../shared/data beside it: exit 1 and one line, before anything is installed.

    The script runs with only ``dirname`` on its PATH, so a check that let it go on would fail at
    its next external command (exit 127) instead of installing anything."""
    checkout = tmp_path / "checkout"
    (checkout / ".ci").mkdir(parents=True)
    shutil.copy(ROOT / ".ci" / "run", checkout / ".ci" / "run")
    shutil.copy(ROOT / "README.md", checkout / "README.md")
    tools = tmp_path / "bin"
    tools.mkdir()
    (tools / "dirname").symlink_to(shutil.which("dirname"))
    done = subprocess.run(["/bin/bash", str(checkout / ".ci" / "run")], capture_output=True, text=True,
                          env={"PATH": str(tools)}, timeout=30, check=False)
    assert done.returncode == 1, done.stderr
    assert done.stderr.count("\n") == 1 and "../shared/data is missing" in done.stderr
    assert done.stdout == "" and not (checkout / ".venv-ci").exists()


def test_ci_runs_ruff_and_mypy_from_the_readme_before_the_tests():
    script = (ROOT / ".ci" / "run").read_text()
    readme = (ROOT / "README.md").read_text()
    lint = readme.split("<!-- ci:lint -->", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    assert "ruff check" in lint and "mypy labflow" in lint and ".[lint]" in lint
    assert script.index('bash -c "$lint_command"') < script.index('bash -c "$test_command"')
