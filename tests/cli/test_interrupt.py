"""Ctrl-C at any moment: one line saying what was stored, exit code 130, never a traceback."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from labflow.store import Store

ROOT = Path(__file__).resolve().parents[2]
LABFLOW = [sys.executable, "-c", "from labflow.console import main; main()"]  # the console script


def _interrupt(args, delay_s, **kwargs):
    proc = subprocess.Popen([*LABFLOW, *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)}, **kwargs)
    time.sleep(delay_s)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    return proc.returncode, out, err


@pytest.fixture(scope="module")
def start_up_s(tmp_path_factory):
    """How long `labflow log` takes here, start-up included (the interrupts land inside it)."""
    root = tmp_path_factory.mktemp("startup") / "s"
    Store.create(root)
    t0 = time.monotonic()
    subprocess.run([*LABFLOW, "log", "--store", str(root)], check=True, capture_output=True, cwd=ROOT,
                   env={**os.environ, "PYTHONPATH": str(ROOT)})
    return time.monotonic() - t0


@pytest.mark.parametrize("fraction", [0.4, 0.6, 0.8])
def test_ctrl_c_during_start_up(tmp_path, start_up_s, fraction):
    Store.create(tmp_path / "s")
    rc, out, err = _interrupt(["log", "--store", tmp_path / "s"], fraction * start_up_s)
    if rc == 0:
        pytest.skip("the command finished before the interrupt")
    assert rc == 130, err
    assert "Traceback" not in err and err.strip().count("\n") == 0, err
    assert "interrupted" in err and "nothing was stored" in err


@pytest.mark.slow
@pytest.mark.parametrize("delay_s", [1.0, 3.0, 5.0, 6.5])
def test_ctrl_c_during_a_recipe_leaves_no_half_record(tmp_path, delay_s):
    root = tmp_path / "s"
    Store.create(root)
    rc, out, err = _interrupt(["run", ROOT / "recipes" / "fresnel_lens.toml", "--set", "pitch_m=5e-7",
                               "--store", root], delay_s)
    store = Store.open(root)
    assert store.verify()
    assert not list((root / "tmp").glob("*.part"))
    if rc == 0:
        return  # finished before the interrupt: a complete run
    assert rc == 130, err
    assert "Traceback" not in err, err
    line = err.strip().splitlines()[-1]
    assert line.startswith("labflow: interrupted"), err
    if "nothing was stored" in line:
        assert store.log() == []
    else:
        assert all(r.ref in line for r in store.log())


def test_interrupt_after_a_record_was_stored_names_it(tmp_path, monkeypatch):
    """A run is atomic: Ctrl-C inside it drops its staged outputs; a record committed before stays."""
    import numpy as np
    from typer.testing import CliRunner

    from labflow.cli import app
    from labflow.recipes import design_lens
    from labflow.store import Array
    from tests.conftest import design_meta

    def run(ctx, p):
        ctx.store.put("design", "stored-before", design_meta(), {"height": Array(np.ones((2, 2)), "m")})
        ctx.put("design", "staged", design_meta(), {"height": Array(np.zeros((2, 2)), "m")})
        with ctx.store.writer("design", "never", design_meta()) as w:
            w.add_array("height", np.zeros((2, 2)), "m")
            raise KeyboardInterrupt  # Ctrl-C in the middle of writing the third record

    monkeypatch.setattr(design_lens, "run", run)
    root = tmp_path / "s"
    Store.create(root)
    result = CliRunner().invoke(app, ["run", str(ROOT / "recipes" / "fresnel_lens.toml"),
                                      "--store", str(root)])
    assert result.exit_code == 130
    assert "design:stored-before@1" in result.output and "Traceback" not in result.output
    store = Store.open(root)
    assert [r.ref for r in store.log()] == ["design:stored-before@1"] and store.verify()
    assert not list((root / "tmp").glob("*.part"))


SLOW_IMPORT = """
import sys
from labflow.store import bundle
bundle.READER = [sys.executable, "-c", (
    "import json, os, time; r = json.load(__import__('sys').stdin); "
    "open(os.path.join(r['root'], 'tmp', r['prefix'] + '0.part'), 'w').write('half'); "
    "print('staging', flush=True, file=__import__('sys').stderr); time.sleep(60)")]
from labflow.console import main
main()
"""


def test_ctrl_c_while_a_bundle_is_read_leaves_nothing(tmp_path):
    import numpy as np

    from labflow.store import Array
    from labflow.store.bundle import export_bundle
    from tests.conftest import design_meta

    source = Store.create(tmp_path / "a")
    rec = source.put("design", "lens", design_meta(), {"height": Array(np.ones((2, 2)), "m")})
    export_bundle(source, [rec.ref], tmp_path / "b.h5")
    root = tmp_path / "s"
    Store.create(root)
    proc = subprocess.Popen([sys.executable, "-c", SLOW_IMPORT, "import-bundle", str(tmp_path / "b.h5"),
                             "--store", str(root)], stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})
    deadline = time.monotonic() + 60
    while not list((root / "tmp").glob("*.part")) and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    err = proc.communicate(timeout=60)[1]
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    assert err.strip().splitlines()[-1] == "labflow: interrupted; nothing was stored"
    assert Store.open(root).log() == [] and not list((root / "tmp").glob("*.part"))


def test_a_file_left_open_is_not_shown_as_a_warning(tmp_path):
    """Ctrl-C inside an import can leave its .pyc open; that ResourceWarning is not the user's news,
    while a warning about their data still reaches them as one line."""
    script = (
        "import warnings\n"
        "from labflow.cli import app\n"
        "@app.command('leak')\n"
        "def leak():\n"
        f"    open({str(tmp_path / 'f')!r}, 'w')\n"
        "    import gc; gc.collect()\n"
        "    warnings.warn('the data says so', UserWarning)\n"
        "app(['leak'])\n")
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT,
                          env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr == "labflow: warning: the data says so\n"
