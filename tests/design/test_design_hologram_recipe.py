"""Recipe ``design.hologram`` and ``labflow design hologram``: records, lineage, checkpoints, refusals."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.recipes._runtime.runner import load_recipe_file, run_recipe
from labflow.store import Store

ROOT = Path(__file__).resolve().parents[2]
SMALL = {"design_px": 16, "levels": 8, "steps": 20, "checkpoint_every": 10, "lr": 0.03}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture()
def target_png(tmp_path: Path) -> Path:
    image = np.zeros((16, 16), np.uint8)
    image[3:13, 4:6] = image[3:5, 4:12] = image[7:9, 4:10] = 255
    path = tmp_path / "letter.png"
    cv2.imwrite(str(path), image)
    return path


@pytest.fixture()
def litho(store: Store):
    """A nearest-upsample litho model record, 1 µm → 500 nm (no weights to train)."""
    return store.put("litho_model", "nearest-r2", {
        "model": "nearest", "config": {"model": {"name": "nearest", "r": 2, "factor": 1}},
        "input_pitch_m": [1e-6, 1e-6], "output_pitch_m": [0.5e-6, 0.5e-6], "upsample_ratio": 2})


def test_adam_design_record_lineage_and_checkpoints(store, target_png, litho):
    result = run_recipe(store, "design.hologram", {"target": str(target_png), "litho": litho.id, **SMALL})
    # the checkpoints and the target they name are stored as they are made (they must outlive an
    # interrupted run): inputs of the run, not its all-or-nothing outputs
    (design,) = result.outputs
    target = store.get("target:letter@latest")
    ckpt1, ckpt2 = (store.get(f"design:hologram-letter.checkpoint@{v}") for v in (1, 2))
    assert target.id in result.run.metadata["inputs"]
    assert ckpt1.parents == ckpt2.parents == (litho.id, target.id)
    assert [ckpt1.metadata["checkpoint"]["step"], ckpt2.metadata["checkpoint"]["step"]] == [10, 20]
    assert design.kind == "design" and "checkpoint" not in design.metadata
    assert {litho.id, target.id} <= set(design.parents)
    height = design.read("height")
    levels = np.arange(8) * design.metadata["extra"]["max_height_m"] / 7
    assert np.abs(height[..., None] - levels.astype(np.float32)).min(-1).max() == 0  # writer levels only
    assert design.read("loss").shape == design.read("psnr_db").shape == (20,)
    assert design.metadata["metrics"]["psnr_db"] > design.read("psnr_db")[0]
    assert design.arrays["height"].pitch == (2e-6, 2e-6) and design.read("intensity").shape == (16, 16)


def test_resume_latest_equals_an_uninterrupted_design(store, target_png, litho):
    base = {"target": str(target_png), "litho": litho.id, **SMALL}
    whole = run_recipe(store, "design.hologram", base | {"steps": 30, "name": "whole"}).outputs[-1]
    run_recipe(store, "design.hologram", base | {"steps": 20, "name": "part"})
    resumed = run_recipe(store, "design.hologram", base | {"steps": 30, "name": "part",
                                                           "resume": "latest"}).outputs[-1]
    np.testing.assert_array_equal(resumed.read("height"), whole.read("height"))
    np.testing.assert_allclose(resumed.read("loss"), whole.read("loss"), rtol=1e-6)
    with pytest.raises(InputError, match="other settings .*lr"):
        run_recipe(store, "design.hologram", base | {"steps": 30, "name": "part", "resume": "latest",
                                                     "lr": 0.1})


def test_gs_baseline_record(store, target_png):
    design = run_recipe(store, "design.hologram", {"target": str(target_png), "method": "gs",
                                                   "gs_iterations": 30, **SMALL}).outputs[-1]
    assert design.metadata["method"] == "design.hologram/gs" and "loss" not in design.arrays
    assert design.metadata["extra"]["litho_model"] == "conventional"
    assert design.metadata["metrics"]["psnr_db"] > 10


def test_cli_designs_and_refuses_in_one_line(store, target_png, litho, tmp_path):
    out = invoke("design", "hologram", "--target", target_png, "--litho", litho.id, "--steps", 5,
                 "--set", "design_px=16", "--set", "levels=8", "--store", store.root)
    assert out.exit_code == 0, out.output
    assert "PSNR" in out.stdout and "design:hologram-letter@1" in out.stdout
    dark = tmp_path / "dark.png"
    cv2.imwrite(str(dark), np.zeros((16, 16), np.uint8))
    before = [r.id for r in store.log()]
    for args, message in [
        (("--target", dark, "--litho", litho.id), "no energy"),
        (("--target", target_png, "--litho", litho.id, "--design-pitch", "1.5um"),
         "not an integer multiple"),
        (("--target", target_png, "--litho", litho.id, "--set", "simulation_pitch_m=250e-9"),
         "trained for output pitch"),
        (("--target", target_png, "--set", "design_px=4"), "larger than"),
        (("--target", tmp_path / "missing.png"), "neither an image file nor a target record"),
        (("--target", target_png, "--resume", "latest"),
         "no record 'design:hologram-letter.checkpoint@latest'"),
    ]:
        out = invoke("design", "hologram", *args, "--steps", 2, "--store", store.root)
        assert out.exit_code == 2, (args, out.output)
        assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert "Traceback" not in out.output
    assert [r.id for r in store.log()] == before  # nothing half-stored


@pytest.mark.parametrize("path", sorted((ROOT / "recipes").glob("hologram_*.toml")))
def test_recipe_files_parse(path):
    from labflow.recipes._runtime.params import build_params
    from labflow.recipes._runtime.registry import load_recipe

    name, params = load_recipe_file(path)
    build_params(name, load_recipe(name).Params, params)
