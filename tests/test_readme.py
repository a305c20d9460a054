"""The README's command blocks run as written, in order, in a new folder that stands for the project root.

Every ```bash block of README.md is run by a real ``bash -e`` of its own, one after another in one
folder, each starting with the variables the blocks before it exported; a block runs within the time
the README states beside it, ``(~N s on 2 loaded cores, ...)``, times :data:`SAFETY` (a guard against
a hang, not a measure of speed). A block that cannot run here (it installs into the environment,
needs a GPU, another machine or hours) says why in a ``<!-- not run: REASON -->`` line above it; a
block that takes minutes says so in a ``<!-- long: REASON -->`` line, and runs only in the slow test
that runs them all (``LABFLOW_README_LONG=1``). The tests check that the blocks left out are exactly
those, so the default run stays short: the others take about 75 s of CPU.
"""

from __future__ import annotations

import os
import re
import shlex
import signal
import socket
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app

ROOT = Path(__file__).resolve().parents[1]
BUDGET = re.compile(r"\(~(\d+) (s|min)\s+on\s+2\s+loaded\s+cores[^)]*\)")
NOT_RUN = re.compile(r"^<!-- not run: (.+) -->$", re.M)
LONG = re.compile(r"^<!-- long: (.+) -->$", re.M)
SAFETY = 6  # a block may take six times its stated time (a loaded machine) before it counts as hung
# the blocks the README marks as not run here, by their first command: a change to this list is deliberate
NOT_RUN_HERE = (
    "pip install torch==2.13.0 -e . && labflow demo",
    "pip install torch==2.13.0 -e '.[test]' && pytest",
    "pip install torch==2.13.0 -e '.[lint]' && ruff check && mypy labflow",
    "labflow design hologram --target lab-files/target.png --litho litho_model:litho-neural --steps 2000",
    "labflow design table-s2 recipes/hologram_table_s2.toml",
    "labflow design imaging --focal-length 80mm --aperture 2mm --litho litho_model:litho-neural --steps 500",
    "labflow design hologram --target target:target --litho litho_model:pairs-neural --steps 4000 --ranks 4",
    "bash benchmarks/bench_sharded_gpu.sh",
)
# the blocks it marks as long, run by the slow test alone: a change to this list is deliberate too
LONG_HERE = (
    "labflow design hologram --target lab-files/target.png --litho litho_model:pairs-neural --steps 100",
    "labflow design table-s2 recipes/hologram_table_s2_small.toml -o table_s2.html",
    "labflow demo --store demo-lab",
)
RUN_LONG = os.environ.get("LABFLOW_README_LONG") == "1"


@dataclass(frozen=True)
class Block:
    """One ```bash block of README.md.

    Attributes
    ----------
    line : int
        The line of its opening fence (1-based).
    text : str
        Its lines as written.
    budget_s : float or None
        The time the README states beside it, in seconds (``None`` where it states none).
    not_run : str or None
        Why it is not run here, from the ``<!-- not run: REASON -->`` line above it.
    long : str or None
        Why it runs in the slow test only, from the ``<!-- long: REASON -->`` line above it.
    """

    line: int
    text: str
    budget_s: float | None
    not_run: str | None
    long: str | None = None

    @property
    def commands(self) -> list[str]:
        """Its command lines: the lines that are neither blank nor a comment, a line ending in ``\\``
        joined to the next as bash joins them."""
        return [line for line in self.text.replace("\\\n", "").splitlines()
                if line.strip() and not line.lstrip().startswith("#")]

    @property
    def first_command(self) -> str:
        """Its first command line without the comment after it."""
        return re.sub(r"\s+#.*$", "", self.commands[0])


def readme_bash_blocks(readme: str | None = None) -> list[Block]:
    """Every ```bash block of the README, in order, with the budget and the mark written beside it."""
    lines = (readme if readme is not None else (ROOT / "README.md").read_text()).splitlines()
    blocks, before, start = [], [], None
    for number, line in enumerate(lines, 1):
        if start is None and line.startswith("```"):
            start, body = number, []
        elif start is not None and line.startswith("```"):
            if lines[start - 1].strip() == "```bash":
                prose = "\n".join(before)
                budgets = BUDGET.findall(prose)
                marks, long = NOT_RUN.findall(prose), LONG.findall(prose)
                budget = None
                if budgets:
                    value, unit = budgets[-1]
                    budget = float(value) * (60 if unit == "min" else 1)
                blocks.append(Block(start, "\n".join(body), budget, marks[-1] if marks else None,
                                    long[-1] if long else None))
            start, before = None, []
        elif start is not None:
            body.append(line)
        else:
            before.append(line)
    return blocks


def free_port() -> str:
    """A TCP port nothing on this machine listens on now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return str(s.getsockname()[1])


def run_block(block: Block, folder: Path, env: dict[str, str], port: str) -> tuple[dict[str, str], str]:
    """Run one block in ``folder`` as ``bash -e`` runs it; return the environment it exported and
    what it printed (stdout and stderr together).

    A background job it leaves (``labflow serve &``) is ended when the block ends; the README's
    server port 8765 becomes ``port``, a free one, so a server elsewhere on the machine cannot answer.
    """
    assert block.budget_s is not None, f"README line {block.line}: no (~N s on 2 cores) beside the block"
    state = folder.parent / "exported.env"
    script = ("trap 'kill $(jobs -p) 2>/dev/null || true' EXIT\n" + block.text.replace("8765", port)
              + f"\nenv -0 > {shlex.quote(str(state))}\n")
    process = subprocess.Popen(["bash", "-e", "-c", script], cwd=folder, env=env, stdout=subprocess.PIPE,
                               stderr=subprocess.STDOUT, text=True, start_new_session=True)
    try:
        output, _ = process.communicate(timeout=block.budget_s * SAFETY)
    except subprocess.TimeoutExpired:
        os.killpg(process.pid, signal.SIGKILL)
        output, _ = process.communicate()
        pytest.fail(f"README line {block.line}: still running after {SAFETY} x its {block.budget_s:g} s\n"
                    f"{output[-4000:]}")
    if process.returncode != 0:
        pytest.fail(f"README line {block.line}: exit {process.returncode}\n{output[-4000:]}")
    exported = dict(item.split("=", 1) for item in state.read_text().split("\0") if "=" in item)
    state.unlink()
    return exported, output


def project_root_stand_in(folder: Path) -> Path:
    """A new folder with the project's ``recipes/``, ``examples/`` and ``benchmarks/``, and
    ``../shared`` beside it, as a checkout has them; its stores and files are all new."""
    root = folder / "labflow"
    root.mkdir()
    for name in ("recipes", "examples", "benchmarks"):
        (root / name).symlink_to(ROOT / name)
    if (ROOT.parent / "shared").is_dir():
        (folder / "shared").symlink_to(ROOT.parent / "shared")
    return root


def shell_environment() -> dict[str, str]:
    """This environment with ``labflow`` of this interpreter first on PATH and no store chosen."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    env.pop("LABFLOW_STORE", None)
    return env


def readme_block(name: str) -> list[str]:
    """The command lines of the bash block after ``<!-- ci:NAME -->`` in README.md (``.ci/run``'s way)."""
    lines = (ROOT / "README.md").read_text().splitlines()
    start = lines.index(f"<!-- ci:{name} -->")
    fence = next(i for i in range(start, len(lines)) if lines[i].startswith("```bash"))
    end = next(i for i in range(fence + 1, len(lines)) if lines[i].startswith("```"))
    return [line for line in lines[fence + 1:end] if line.strip() and not line.lstrip().startswith("#")]


def run_as_written(lines: list[str], folder: Path, monkeypatch) -> None:
    """Run command lines in ``folder``, the ``labflow`` ones in this process (for the tests that
    check a block's effect on a store they made themselves)."""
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


def bash_blocks() -> list[list[str]]:
    """The command lines of every ```bash block of README.md, a block at a time."""
    return [block.commands for block in readme_bash_blocks()]


@pytest.mark.parametrize("block", ["using", "loop", "capture"])
def test_readme_blocks_parse(block):
    lines = readme_block(block)
    assert lines and all(shlex.split(line, comments=True) for line in lines)


def test_every_bash_block_states_its_time_or_why_it_is_not_run():
    blocks = readme_bash_blocks()
    assert len(blocks) == len(re.findall(r"^```bash$", (ROOT / "README.md").read_text(), re.M))
    for block in blocks:
        assert block.commands, f"README line {block.line}: an empty block"
        assert block.not_run or block.budget_s, f"README line {block.line}: no time (~N s ...) beside it"
        assert not (block.not_run and block.long), f"README line {block.line}: marked both not run and long"
        done = subprocess.run(["bash", "-n", "-c", block.text], capture_output=True, text=True, check=False)
        assert done.returncode == 0, f"README line {block.line}: not valid bash: {done.stderr}"
    assert tuple(b.first_command for b in blocks if b.not_run) == NOT_RUN_HERE
    assert tuple(b.first_command for b in blocks if b.long) == LONG_HERE


def test_the_ci_blocks_are_not_run_here():
    """``.ci/run`` runs the install, test, lint and demo blocks itself: this test runs none of them."""
    readme = (ROOT / "README.md").read_text()
    ci_run = {line for name in ("demo", "test", "lint") for line in readme_block(name)}
    assert len(ci_run) == 3
    assert all(b.not_run for b in readme_bash_blocks() if set(b.commands) & ci_run)
    assert all(f"<!-- ci:{name} -->" in readme for name in ("demo", "test", "lint"))


def test_blocks_are_read_with_the_time_and_the_mark_beside_them():
    readme = ("Intro (~9 s on 2 loaded cores, 3 s of CPU) of the first.\n\n```bash\nlabflow init\n"
              "# a comment\n```\n\n```python\nimport labflow\n```\n"
              "Next (~2 min on 2 loaded cores):\n\n<!-- long: minutes of training -->\n"
              "```bash\nlabflow log\n```\n"
              "<!-- not run: it needs a GPU -->\n```bash\nbash gpu.sh\n```\n")
    first, second, third = readme_bash_blocks(readme)
    assert (first.line, first.commands, first.budget_s, first.not_run, first.long) == (
        3, ["labflow init"], 9, None, None)
    assert (second.line, second.budget_s, second.not_run) == (14, 120, None)
    assert second.long == "minutes of training"
    assert (third.budget_s, third.not_run, third.long) == (None, "it needs a GPU", None)


def test_a_block_sees_what_the_blocks_before_it_exported_and_a_hung_block_is_stopped(tmp_path):
    env = shell_environment()
    env, _ = run_block(Block(1, "export GREETING=hello\ncd /\nNOT_EXPORTED=1", 5, None), tmp_path, env, "1")
    check = ('test "$GREETING" = hello && test -z "${NOT_EXPORTED:-}" && test "$PWD" = '
             + shlex.quote(str(tmp_path)))
    _, output = run_block(Block(2, check + " && echo seen", 5, None), tmp_path, env, "1")
    assert output == "seen\n"
    with pytest.raises(pytest.fail.Exception, match="README line 3: exit 1"):
        run_block(Block(3, "false\ntrue", 5, None), tmp_path, env, "1")
    with pytest.raises(pytest.fail.Exception, match="still running after 6 x its 0.2 s"):
        run_block(Block(4, "sleep 60 &\nsleep 60", 0.2, None), tmp_path, env, "1")


def run_the_tutorial(folder: Path, with_long: bool) -> dict[str, str]:
    """Run the README's blocks in order in a new project-root stand-in under ``folder``, leaving out
    those marked not run (and, unless ``with_long``, those marked long); check the serve walk-through's
    stores. Returns what each block printed, by its first command."""
    root = project_root_stand_in(folder)
    env, port = shell_environment(), free_port()
    printed, not_run, long = {}, [], []
    for block in readme_bash_blocks():
        if block.not_run or (block.long and not with_long):
            (not_run if block.not_run else long).append(block.first_command)
            continue
        env, printed[block.first_command] = run_block(block, root, env, port)
    assert tuple(not_run) == NOT_RUN_HERE and tuple(long) == (() if with_long else LONG_HERE)
    # the serve walk-through: the server and the writer's PC hold what the workstation pushed
    from labflow.store import Store

    serve = printed["labflow init --store lab-server"]
    assert f"remote lab at http://127.0.0.1:{port}: this token may read" in serve, serve
    server, ws, pc = (Store.open(root / n) for n in ("lab-server", "design-ws", "writer-pc"))
    ids = {r.id for r in ws.log()}
    assert {r.id for r in server.log()} == ids == {r.id for r in pc.log()}  # layout, its run
    assert {r.kind for r in pc.log()} == {"layout", "run"}
    assert server.verify() and pc.verify()
    assert (root / "lens.html").stat().st_size > 10_000 and (root / "check.png").exists()
    return printed


@pytest.mark.slow  # the blocks not marked long: ~75 s of CPU; 186-208 s on 2 cores at load 5-8.5
def test_the_readme_runs_as_written_in_order(tmp_path):
    run_the_tutorial(tmp_path, with_long=False)


@pytest.mark.slow  # every block: ~170 s of CPU; 267 s on 2 cores at load 4-6, 12 min at load 10-13
@pytest.mark.skipif(not RUN_LONG, reason="with the README's long blocks it takes 4.5-12 min on 2 loaded "
                                         "cores; LABFLOW_README_LONG=1 runs them")
def test_every_bash_block_of_the_readme_runs_as_written_in_order(tmp_path):
    printed = run_the_tutorial(tmp_path, with_long=True)
    root = tmp_path / "labflow"
    assert (root / "psf-report.html").stat().st_size > 10_000 and (root / "table_s2.html").exists()
    assert "psnr" in printed[LONG_HERE[1]].lower()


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


def test_the_loop_says_to_run_from_the_folder_its_first_line_starts_in():
    """The loop's first line runs a script by its path from the project root, and the README says to
    run the loop there (it said "in a new folder next to recipes/", where that path is not)."""
    readme = (ROOT / "README.md").read_text()
    intro = readme.split("<!-- ci:loop -->")[0].rsplit("\n\n", 2)[-2]
    words = shlex.split(readme_block("loop")[0], comments=True)
    assert words[0] == "python" and (ROOT / words[1]).is_file()
    assert "from the project root" in intro and "new folder" not in intro, intro


def test_every_store_a_tutorial_block_uses_is_made_by_the_blocks_before_it():
    """The tutorial's blocks run in order in one folder (the README says so), and each ``labflow``
    command finds the store it uses (``--store``, else ``$LABFLOW_STORE``, else ``./labstore``) made
    by a command before it: the Table S2 block runs in the loop's store."""
    readme = (ROOT / "README.md").read_text()
    assert "a tutorial that runs as written, in order, from the\nproject root" in readme
    made, env, checked = set(), {}, []
    for block in readme_bash_blocks():
        if block.not_run:
            continue
        for line in block.commands:
            words = shlex.split(line.rstrip(" &"), comments=True)
            if words[0] == "export":
                env.update(word.split("=", 1) for word in words[1:])
            if words[0] != "labflow" or words[1] in ("recipes", "-h", "--help", "--version"):
                continue
            store = words[words.index("--store") + 1] if "--store" in words else env.get(
                "LABFLOW_STORE", "labstore")
            if words[1] in ("init", "demo", "import-bundle"):
                made.add(store)
            else:
                assert store in made, f"README line {block.line}: {line!r} uses {store}, never made"
                checked.append(words[1])
    assert "design" in checked and len(checked) > 20


def test_the_readme_says_what_labflow_is_and_for_whom_before_how_to_install_it():
    readme = (ROOT / "README.md").read_text()
    opening = readme.split("\n## ", 1)[0]
    assert "```" not in opening, "a command block before the README says what labflow is"
    assert "labflow is software for" in opening and "It is for" in opening, opening


def test_every_benchmark_has_one_row_in_the_readme_and_its_detail_in_benchmarks_readme():
    """The README gives each benchmark script one summary row; the detail is in benchmarks/README.md."""
    readme = (ROOT / "README.md").read_text()
    scripts = sorted(p.name for p in (ROOT / "benchmarks").iterdir()
                     if re.fullmatch(r"(bench|train)_\w+\.(py|sh)", p.name))
    rows = re.findall(r"^\| `((?:bench|train)_\w+\.(?:py|sh))` \|", readme, re.M)
    assert sorted(rows) == scripts
    assert "`benchmarks/README.md`" in readme.split("## Benchmarks", 1)[1].split("\n|", 1)[0]
    assert (ROOT / "benchmarks" / "README.md").stat().st_size > 5_000
