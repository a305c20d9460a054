"""A refusal is quick because it comes before the heavy imports: no refusal path imports torch, cv2,
scipy or matplotlib, and none of the ten common mistakes imports numpy, h5py, jsonschema or pydantic.

The ten mistakes of ``benchmarks/bench_refusals.py``, and a missing input record for each recipe
that computes with those libraries (and a broken image for ``layout import``), run one after
another in one new interpreter (as the CLI runs them); after each, the modules it brought in are
compared with the heavy ones. The check is by import sets, not by time, so it holds on a loaded
machine. Each of the ten mistakes is also run alone, in a new interpreter of its own, as the console
script runs it: the store opens, finds no record and refuses with ``sqlite3`` and ``json`` alone,
every input check runs before numpy is imported, and the command line is parsed without pydantic.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
HEAVY = ("torch", "cv2", "scipy", "matplotlib")
NOT_FOR_A_COMMON_MISTAKE = (*HEAVY, "numpy", "h5py", "hdf5plugin", "jsonschema", "pydantic")
RECIPES = ROOT / "recipes"
# a missing input record, refused by each recipe that imports the heavy libraries to compute, and a
# file that is no image, refused by layout import before OpenCV reads it
REFUSED_INPUTS: dict[str, tuple[list[str], str]] = {
    "litho train, no such dataset": (["litho", "train", "--dataset", "dataset:absent", "--model", "neural"],
                                     "no record 'dataset:absent'"),
    "dataset build, no such scan": (["dataset", "build", "afm_scan:absent", "--input-pitch", "1um",
                                     "--output-pitch", "500nm"], "no record 'afm_scan:absent'"),
    "afm register, no such scan": (["afm", "register", "afm_scan:absent", "--layout", "layout:absent"],
                                   "no record 'afm_scan:absent'"),
    "calibrate contrast-curve, no such scan": (["calibrate", "contrast-curve", "--scan", "afm_scan:absent",
                                                "--wedge", "layout:absent"], "no record 'afm_scan:absent'"),
    "design imaging, no such litho model": (["design", "imaging", "--litho", "litho_model:absent"],
                                            "no record 'litho_model:absent'"),
    "design imaging, no such contrast curve": (
        ["design", "imaging", "--set", "calibration=calibration:absent"], "no record 'calibration:absent'"),
    "simulate.psf, no such layout": (["run", str(RECIPES / "fresnel_lens_psf.toml")],
                                     "no record 'layout:fresnel-lens-f10@latest'"),
    "layout.from-design, no such design": (["run", str(RECIPES / "fresnel_lens_layout.toml")],
                                           "no record 'design:fresnel-lens-f10@latest'"),
    "design hologram, no such litho model": (["design", "hologram", "--target", "design.png", "--litho",
                                              "litho_model:absent"], "no record 'litho_model:absent'"),
    "layout import, a file that is no image": (["layout", "import", "design.png", "--pitch", "1um"],
                                               "design.png is not an image OpenCV can read"),
}

PROBE = """
import json, sys
from typer.testing import CliRunner
from labflow.cli import app
mistakes = json.loads(sys.argv[1])
result = {"start-up": [m for m in HEAVY if m in sys.modules]}
for mistake, words in mistakes.items():
    out = CliRunner().invoke(app, words)
    result[mistake] = {"exit": out.exit_code, "stderr": out.stderr,
                       "heavy": [m for m in HEAVY if m in sys.modules]}
print(json.dumps(result))
"""


def bench_refusals():
    spec = importlib.util.spec_from_file_location("bench_refusals", ROOT / "benchmarks" / "bench_refusals.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def refusals(mistakes: dict[str, list[str]], folder: Path, heavy: tuple[str, ...] = HEAVY) -> dict[str, dict]:
    """Each mistake's exit code, stderr and the ``heavy`` modules loaded after it, in one new
    interpreter run in ``folder`` (which ``bench_refusals.prepare`` made: an empty store, a broken PNG)."""
    done = subprocess.run([sys.executable, "-c", f"HEAVY = {heavy!r}\n{PROBE}", json.dumps(mistakes)],
                          cwd=folder, capture_output=True, text=True, check=True, timeout=600,
                          env={k: v for k, v in os.environ.items() if k != "LABFLOW_STORE"})
    result = json.loads(done.stdout)
    assert result.pop("start-up") == []
    assert list(result) == list(mistakes)
    return result


def test_no_common_mistake_imports_torch_cv2_scipy_or_matplotlib(tmp_path):
    bench = bench_refusals()
    bench.prepare(tmp_path)
    assert len(bench.MISTAKES) == 10
    for mistake, seen in refusals(bench.MISTAKES, tmp_path).items():
        assert seen["exit"] == 2 and seen["stderr"].count("\n") == 1, (mistake, seen)
        assert seen["heavy"] == [], f"{mistake}: {seen['stderr'].strip()} -- imported {seen['heavy']}"


def test_a_missing_input_record_or_a_broken_image_is_refused_before_torch_cv2_or_scipy(tmp_path):
    bench_refusals().prepare(tmp_path)
    found = refusals({mistake: words for mistake, (words, _) in REFUSED_INPUTS.items()}, tmp_path)
    for mistake, seen in found.items():
        assert seen["exit"] == 2 and seen["stderr"].count("\n") == 1, (mistake, seen)
        assert REFUSED_INPUTS[mistake][1] in seen["stderr"], (mistake, seen)
        assert seen["heavy"] == [], f"{mistake}: {seen['stderr'].strip()} -- imported {seen['heavy']}"


def test_each_common_mistake_alone_imports_no_numpy_h5py_jsonschema_or_pydantic(tmp_path):
    bench = bench_refusals()
    bench.prepare(tmp_path)
    for mistake, words in bench.MISTAKES.items():
        (seen,) = refusals({mistake: words}, tmp_path, NOT_FOR_A_COMMON_MISTAKE).values()
        assert seen["exit"] == 2 and seen["stderr"].count("\n") == 1, (mistake, seen)
        assert seen["heavy"] == [], f"{mistake}: {seen['stderr'].strip()} -- imported {seen['heavy']}"
