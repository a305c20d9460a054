"""Bad parameters from the command line: one line naming the key and the rule, exit 2, nothing stored."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store


def _refused(store: Store, *args) -> str:
    """Run ``labflow ARGS --store S``; assert exit 2, one line, no traceback; return the line."""
    before = [r.id for r in store.log()]
    result = CliRunner().invoke(app, [*map(str, args), "--store", str(store.root)])
    assert result.exit_code == 2, result.output
    assert result.output.strip().count("\n") == 0 and "Traceback" not in result.output, result.output
    assert [r.id for r in store.log()] == before
    assert not list((store.root / "tmp").glob("*.part"))
    return result.output.strip()


@pytest.fixture()
def store(tmp_path):
    return Store.create(tmp_path / "labstore")


TRAIN = ("litho", "train", "--dataset", "dataset:pairs")
HOLOGRAM = ("design", "hologram", "--target", "x.png")


@pytest.mark.parametrize("args, words", [
    # unknown key: named, with the close match and every allowed key
    ((*TRAIN, "--set", "batch_size=4"),
     ["no parameter 'batch_size'", "did you mean 'batch'?", "allowed: crop, batch,", "lr,", "sigma_m"]),
    # wrong type
    ((*TRAIN, "--set", "lr=fast"), ["parameter 'lr' must be float; got 'fast'"]),
    ((*TRAIN, "--set", "crop=16.5"), ["parameter 'crop' must be int; got 16.5"]),
    ((*TRAIN, "--set", "piston_free=1"), ["parameter 'piston_free' must be bool; got 1"]),
    # out of range, and across fields
    ((*TRAIN, "--set", "val_fraction=1.5"), ["parameter 'val_fraction' is 1.5; it must be in (0, 1)"]),
    ((*TRAIN, "--set", "lr=-1e-3"), ["parameter 'lr' is -0.001; it must be positive"]),
    ((*TRAIN, "--set", "huber_delta=inf"), ["parameter 'huber_delta' is inf; it must be finite"]),
    ((*TRAIN, "--set", "test_fraction=0.8"), ["val_fraction 0.2 + test_fraction 0.8 must be < 1"]),
    # choices, listed from the one definition
    ((*TRAIN, "--set", "augment=rotate"), ["'augment' is 'rotate'; allowed: 'none', 'flips', 'dihedral'"]),
    ((*TRAIN, "--set", "loss=l1"), ["'loss' is 'l1'; allowed: 'mse', 'huber'"]),
    (("litho", "train", "--dataset", "x", "--model", "nueral"),
     ["'model' is 'nueral'; allowed: 'neural', 'physical', 'nearest', 'conventional'"]),
    (("afm", "register", "afm_scan:x", "--layout", "layout:y", "--motion", "rigid"),
     ["'motion' is 'rigid'; allowed: 'affine', 'homography'"]),
    ((*HOLOGRAM, "--steps", "-1"), ["parameter 'steps' is -1; it must be >= 0"]),
    ((*HOLOGRAM, "--set", "lr=0"), ["parameter 'lr' is 0.0; it must be positive"]),
    ((*HOLOGRAM, "--set", "eps=-1e-9"), ["'eps' is -1e-09; it must be >= 0"]),
    ((*HOLOGRAM, "--wavelength", "0nm"), ["'wavelength_m' is 0.0 m; a length must be positive"]),
    # levelling steps are checked with the parameters, before the scan is looked up
    (("afm", "level", "afm_scan:x", "--step", "polynomial:degree=2"),
     ["levelling step 'polynomial' has no parameter 'degree'; allowed: order"]),
    (("afm", "level", "afm_scan:x", "--step", "polynomial:order=11"),
     ["'order' is 11; it must be in [0, 10]"]),
    (("afm", "level", "afm_scan:x", "--step", "scar_removal:k_sigma=high"),
     ["'k_sigma' must be float; got 'high'"]),
    (("afm", "level", "afm_scan:x", "--step", "plain"),
     ["unknown levelling step 'plain'", "did you mean 'plane'"]),
])
def test_bad_parameters_are_refused_before_any_work(store, args, words):
    line = _refused(store, *args)
    assert line.startswith("labflow: error: ")
    for w in words:
        assert w in line, line


PITCHES = ["0um", "-1um", "inf", "nan", "1e400m", "2m"]


@pytest.mark.parametrize("pitch", PITCHES)
def test_bad_pitches_from_the_command_line(store, pitch):
    line = _refused(store, "layout", "step-wedge", "--pitch", pitch)
    assert "pitch" in line and any(w in line for w in ("a pitch must be positive, from 1 pm to 1 m",
                                                       "needs a number with a unit", "out of range"))


@pytest.mark.parametrize("pitch", PITCHES)
def test_bad_pitches_of_an_afm_file_without_one(store, shared_data, pitch):
    line = _refused(store, "afm", "ingest", shared_data / "afm" / "matrix-5.txt", "--pitch", pitch)
    assert "--pitch" in line


def test_a_bad_level_step_leaves_the_stored_scan_alone(store, shared_data):
    ok = CliRunner().invoke(app, ["afm", "ingest", str(shared_data / "afm" / "example_ps.tiff"),
                                  "--store", str(store.root)])
    assert ok.exit_code == 0, ok.output
    (scan,) = store.log(kind="afm_scan")
    line = _refused(store, "afm", "level", scan.ref, "--step", "row_align", "--step", "row_align:method=mean")
    assert "'method' is 'mean'; allowed: 'median', 'median_of_differences'" in line
    assert store.get(scan.ref).id == scan.id


@pytest.mark.parametrize("pitch", ["0um", "-1um", "2m", "1e400m"])
@pytest.mark.parametrize("command", [
    ("layout", "import", "x.tif", "--pitch", "{}"),
    ("dataset", "build", "afm_scan:x", "--input-pitch", "{}", "--output-pitch", "250nm"),
    ("design", "hologram", "--target", "x.png", "--design-pitch", "{}"),
    ("capture", "ingest", "x.dng", "--pitch", "{}"),
])
def test_every_pitch_option_is_refused_the_same_way(store, command, pitch):
    line = _refused(store, *(a.format(pitch) for a in command))
    assert any(w in line for w in ("positive, from 1 pm to 1 m", "must be a finite length",
                                   "needs the sensor pixel pitch")), line


@pytest.mark.parametrize("value", ["0", "-1e-6", "nan", "inf", "1e400", "true"])
def test_a_recipe_file_pitch_is_refused_the_same_way(store, value):
    root = Path(__file__).resolve().parents[2]
    line = _refused(store, "run", root / "recipes" / "step_wedge.toml", "--set", f"pitch_m={value}")
    assert "parameter 'pitch_m'" in line
