"""The README's command blocks run as written, step by step, in a new folder beside recipes/ and examples/.

The blocks are found as ``.ci/run`` finds its commands: the ```bash block after ``<!-- ci:NAME -->``.
Whatever lines a block holds are run, so steps appended to it are tested too.
"""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app

ROOT = Path(__file__).resolve().parents[1]


def readme_block(name: str) -> list[str]:
    """The command lines of the bash block after ``<!-- ci:NAME -->`` in README.md."""
    lines = (ROOT / "README.md").read_text().splitlines()
    start = lines.index(f"<!-- ci:{name} -->")
    fence = next(i for i in range(start, len(lines)) if lines[i].startswith("```bash"))
    end = next(i for i in range(fence + 1, len(lines)) if lines[i].startswith("```"))
    return [line for line in lines[fence + 1:end] if line.strip() and not line.lstrip().startswith("#")]


def run_as_written(lines: list[str], folder: Path, monkeypatch) -> None:
    for name in ("recipes", "examples"):
        (folder / name).symlink_to(ROOT / name)
    monkeypatch.chdir(folder)
    monkeypatch.delenv("LABFLOW_STORE", raising=False)
    for step, line in enumerate(lines, 1):
        words = shlex.split(line, comments=True)
        if words[0] == "export":  # as the shell does: for the lines after it
            for assignment in words[1:]:
                monkeypatch.setenv(*assignment.split("=", 1))
            continue
        if words[0] == "labflow":  # in this process: the same command, without a new interpreter
            result = CliRunner().invoke(app, words[1:], prog_name="labflow")
            output = result.output
            code = result.exit_code
        else:
            python = [sys.executable] if words[0] == "python" else [words[0]]
            done = subprocess.run(python + words[1:], capture_output=True, text=True, check=False)
            code, output = done.returncode, done.stdout + done.stderr
        assert code == 0, f"README step {step}: {line}\n{output}"


@pytest.mark.parametrize("block", ["using", "loop", "capture"])
def test_readme_blocks_parse(block):
    lines = readme_block(block)
    assert lines and all(shlex.split(line, comments=True) for line in lines)


@pytest.mark.slow  # ~25 s: a dozen recipes, two registrations and a short training
def test_the_labs_loop_runs_as_written(tmp_path, monkeypatch):
    run_as_written(readme_block("loop"), tmp_path, monkeypatch)


@pytest.mark.slow  # ~15 s: a lens designed, written and simulated, then bundled into a new store
def test_using_it_runs_as_written(tmp_path, monkeypatch):
    run_as_written(readme_block("using"), tmp_path, monkeypatch)


def bash_blocks() -> list[list[str]]:
    """The command lines of every ```bash block of README.md, a block at a time."""
    blocks, block = [], None
    for line in (ROOT / "README.md").read_text().splitlines():
        if block is None and line.startswith("```bash"):
            block = []
        elif block is not None and line.startswith("```"):
            blocks.append(block)
            block = None
        elif block is not None and line.strip() and not line.lstrip().startswith("#"):
            block.append(line)
    return blocks


def test_the_loop_runs_beside_the_store_of_the_block_before_it(tmp_path, monkeypatch):
    """After "Using it" (run from the project root) ./labstore exists: the loop starts all the same."""
    from labflow.store import Store

    Store.create(tmp_path / "labstore")
    loop = readme_block("loop")
    first = next(i for i, line in enumerate(loop) if line.startswith("labflow ") and " init" not in line)
    run_as_written([line for line in loop[:first] if not line.startswith("python ")] + ["labflow log"],
                   tmp_path, monkeypatch)


def test_every_file_the_readme_names_exists_or_is_made_first():
    """A file a README command reads is in the project, made by examples/make_examples.py, or written
    by a command before it (``-o``, ``--overlay``, the demo's ``demo/`` folder)."""
    examples = (ROOT / "examples/make_examples.py").read_text()
    made_by_examples = set(re.findall(r"``([\w.-]+)``", examples))
    for stem, first, ext, last in re.findall(r"``([\w-]+)-(\d)\.(\w+)`` \.\. ``\1-(\d)\.\3``", examples):
        made_by_examples |= {f"{stem}-{i}.{ext}" for i in range(int(first), int(last) + 1)}
    demo_code = "".join(p.read_text() for p in (ROOT / "labflow/demo").glob("*.py"))
    demo_files = set(re.findall(r'demo\.root / f?"([\w.{}-]+)"', demo_code))
    missing = []
    for block in bash_blocks():
        written: set[str] = set()
        for line in block:
            words = shlex.split(line, comments=True)
            for before, word in zip([""] + words, words):
                path = word.split("=", 1)[-1]
                if not re.fullmatch(r"[\w./-]+\.(png|csv|gsf|tif|tiff|dng|toml|py|npy)", path):
                    continue
                if before in ("-o", "--output", "--overlay"):
                    written.add(path)
                elif not ((ROOT / path).exists() or path.startswith("../shared/") or path in written
                          or (path.startswith("lab-files/") and path.split("/", 1)[1] in made_by_examples)
                          or ("/demo/" in path and path.rsplit("/", 1)[1] in demo_files)):
                    missing.append(f"{path} in: {line}")
    assert not missing, "\n".join(missing)


def test_a_report_written_after_a_recipe_is_the_one_it_made():
    """``report write report:NAME`` right after ``labflow run recipes/X.toml``: X names NAME."""
    from labflow.compat import tomllib

    checked = 0
    for block in bash_blocks():
        for before, line in zip(block, block[1:]):
            ref = re.search(r"report write report:([\w.-]+?)(@\w+)?\s", line)
            recipe = re.search(r"labflow run (recipes/\S+\.toml)", before)
            if ref and recipe:
                name = tomllib.loads((ROOT / recipe.group(1)).read_text())["params"]["name"]
                assert ref.group(1) == f"{name}.report", f"{line!r} after {before!r} (it makes {name}.report)"
                checked += 1
    assert checked
