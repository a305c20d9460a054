"""Litho recipes end to end on synthetic data with known truth, made with the core's physical model.

Step wedge → a fabricated master (known contrast curve, proximity blur, AFM noise) stored as a scan
already on the wedge's grid → ``calibrate.contrast-curve``; and (layout, AFM) pairs from a known
physical model → ``litho.train`` → a ``litho_model`` record that rebuilds the trained network.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.litho.contrast_curve import ContrastCurve, fit_contrast_curve
from labflow.litho.registry import build_model
from labflow.litho.step_wedge import step_wedge, wedge_from_table
from labflow.litho.train import TrainConfig, train
from labflow.recipes._runtime.inputs import load_litho_model, written_depth
from labflow.recipes._runtime.params import build_params
from labflow.recipes._runtime.registry import load_recipe
from labflow.recipes._runtime.runner import RunContext, load_recipe_file, run_recipe
from labflow.store import Array, Store

ROOT = Path(__file__).resolve().parents[2]
PITCH = 1e-6  # writer / litho-input pitch, metres
NOISE = 3e-9  # AFM pixel noise σ of the synthetic master, metres
DEAD, FULL, DEPTH = 150.0, 850.0, 1.6e-6  # known curve: dead zone, saturation (gray), full depth (m)


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def smoothstep(gray: np.ndarray) -> np.ndarray:
    """The known contrast curve, depth in metres: 0 up to DEAD, C¹ rise, DEPTH from FULL on."""
    t = np.clip((np.asarray(gray, float) - DEAD) / (FULL - DEAD), 0, 1)
    return DEPTH * t * t * (3 - 2 * t)


def refused(store: Store, recipe, text: str) -> str:
    """Run a recipe file through the CLI; assert exit 2, one stderr line, no traceback, store unchanged."""
    recipe.write_text(text)
    before = [r.id for r in store.log()]
    out = invoke("run", recipe, "--store", store.root)
    assert out.exit_code == 2, out.output
    assert len(out.stderr.strip().splitlines()) == 1 and "Traceback" not in out.output, out.stderr
    assert [r.id for r in store.log()] == before
    return out.stderr


def put_master_scan(store: Store, wedge, *, scale: float = 1.0, polarity: int = -1,
                    layout_id: str | None = None, hole: tuple[slice, slice] | None = None, seed: int = 1):
    """Fabricate the wedge (blur σ = 1 px, then the resist curve) and store the master's scan on its grid.

    ``scale`` multiplies the written depth (0: nothing developed); ``polarity`` and ``layout_id`` go
    into the scan's registration; ``hole`` is a region the scan does not cover.

    Returns the scan record and the true depth of every gray level 0..L-1 (metres).
    """
    levels = wedge.metadata["levels"]
    truth = build_model("physical", sigma=PITCH, pitch=PITCH, r=1, n_knots=levels, x_max=levels - 1.0,
                        y_max=DEPTH)
    truth.curve.set_values(smoothstep(np.arange(levels)))
    gray = torch.from_numpy(wedge.read("gray").astype(np.float64))[None, None]
    with torch.no_grad():
        depth = truth(gray)[0, 0].numpy()
        true_curve = truth.curve.knot_values().double().numpy()
    rng = np.random.default_rng(seed)
    height = 40e-9 - scale * depth + rng.normal(0, NOISE, depth.shape)  # the master: pits are lower
    valid = np.ones(depth.shape, bool)
    valid[:12] = False  # the scan does not reach the top rows ...
    if hole is not None:
        valid[hole] = False  # ... nor one patch
    height[~valid] = 0.0
    registration = {"layout": layout_id or wedge.id, "matrix_scan_px_to_layout_px": np.eye(3).tolist(),
                    "convention": "x = column, y = row, pixel centres at integers", "ncc": 0.99,
                    "method": "synthetic", "polarity": polarity}
    scan = store.put("afm_scan", f"{wedge.name}-master-on-{wedge.name}", {
        "pitch_m": [PITCH, PITCH], "channel": "Height", "z_unit": "m", "direction": "trace",
        "source": {"filename": "wedge.gwy", "sha256": hashlib.sha256(height.tobytes()).hexdigest()},
        "registration": registration},
        {"height": Array(height, "m", pitch=(PITCH, PITCH)),
         "valid": Array(valid, "1", pitch=(PITCH, PITCH))},
        parents=[wedge.id])
    return scan, true_curve


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    """A store with a 7×7 wedge (40 px patches), its synthetic master scan and its calibration."""
    store = Store.create(tmp_path_factory.mktemp("chain") / "labstore")
    wedge = run_recipe(store, "layout.step-wedge", {"name": "wedge", "patch_px": 40, "gap_px": 16}).outputs[0]
    box = next(p for p in wedge.metadata["extra"]["patches"] if (p[0], p[1]) == (3, 3))
    scan, true_curve = put_master_scan(store, wedge, hole=(slice(box[3], box[5]), slice(box[4], box[6])))
    result = run_recipe(store, "calibrate.contrast-curve", {"scan": scan.ref, "wedge": wedge.ref})
    return store, wedge, scan, true_curve, result


def test_step_wedge_recipe_file_stores_a_wedge_that_rebuilds_from_the_record(tmp_path):
    store = Store.create(tmp_path / "labstore")
    out = invoke("run", ROOT / "recipes" / "step_wedge.toml", "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    (rec,) = [store.get(r["id"]) for r in json.loads(out.stdout)["outputs"]]
    core = step_wedge((7, 7), 64, 32, n_levels=1024)
    assert rec.kind == "layout" and rec.metadata["polarity"] == "depth" and rec.metadata["levels"] == 1024
    assert rec.metadata["pitch_m"] == [1e-6, 1e-6] and rec.arrays["gray"].pitch == (1e-6, 1e-6)
    assert rec.arrays["gray"].units == "1" and rec.arrays["gray"].dtype == "<u2"
    rebuilt = wedge_from_table(rec.read("gray"), rec.metadata["extra"], rec.metadata["levels"], rec.ref)
    np.testing.assert_array_equal(rebuilt.image, core.image)
    assert rebuilt.patches == core.patches and rebuilt.fiducials == core.fiducials
    assert rebuilt.grays.min() == 1 and rebuilt.grays.max() == 1023


def test_a_patch_table_that_disagrees_with_the_image_is_refused(chain):
    _, wedge, *_ = chain
    extra = json.loads(json.dumps(wedge.metadata["extra"]))
    extra["patches"][5][2] += 1
    with pytest.raises(InputError, match=r"patch \(0, 5\) box .* does not hold gray"):
        wedge_from_table(wedge.read("gray"), extra, 1024, wedge.ref)


def test_the_calibration_is_written_as_a_typed_contrast_curve_and_reads_back_the_same(chain):
    from labflow.records import ContrastCurve as CurveRecord

    *_, result = chain
    (cal,) = result.outputs
    schema = json.loads((ROOT / "data_schema" / "calibration.v1.json").read_text())
    jsonschema.Draft202012Validator(schema).validate(cal.metadata)
    typed = CurveRecord.from_record(cal)
    assert typed.to_metadata() == cal.metadata and typed.calibration_type == "contrast_curve"
    assert typed.curve().to_dict() == cal.metadata["params"]
    assert typed.extra == {"erode_px": 0, "min_points": 5, "depth_sign": "depth = -height"}
    # the same SI values as the stored arrays: knots and depth per level in metres, exactly
    curve = typed.curve()
    assert cal.arrays["knots_depth_m"].units == cal.arrays["depth_per_level"].units == "m"
    np.testing.assert_array_equal(curve.knots_depth, cal.read("knots_depth_m"))
    np.testing.assert_array_equal(curve.forward(np.arange(1024)), cal.read("depth_per_level"))
    # metres, not µm or nm: the saturated top of the known 1.6 µm curve, a patch median of standard
    # error ≈ 0.13 nm here; 10 nm is loose for that and still refuses any unit slip (a factor 1e3)
    assert curve.max_depth == pytest.approx(DEPTH, abs=10e-9)


def test_contrast_curve_recovers_the_known_curve_within_the_noise(chain):
    store, wedge, scan, true_curve, result = chain
    (cal,) = result.outputs
    assert cal.kind == "calibration" and cal.metadata["calibration_type"] == "contrast_curve"
    assert cal.parents == (scan.id, wedge.id) and result.run.metadata["inputs"] == [scan.id, wedge.id]
    curve = ContrastCurve.from_dict(cal.metadata["params"])
    quality = cal.metadata["quality"]
    gray, depth, count = cal.read("patch_gray"), cal.read("patch_depth_m"), cal.read("patch_count")
    # The patch the scan misses is left out, not read as the zeros stored outside `valid`.
    assert np.isnan(depth[24]) and count[24] == 0
    # 48 measured patches plus the unexposed reference, the measured point of gray 0
    assert quality["n_points"] == curve.n_points == 49 and quality["patches_measured"] == 48
    assert curve.gray[0] == 0 and curve.depth[0] == 0 and curve.gray_range == (0.0, 1023.0)
    # Each patch median of n iid N(0, σ²) pixels has standard error 1.2533 σ / √n (≈ 0.13 nm for
    # the 30 × 30 px interior left after the default 5 px erosion, which also clears the 4 px blur
    # kernel). PCHIP passes through the live points, so at the patch levels the curve must be
    # within 4 standard errors of the truth (all 48 inside: p ≈ 0.3 % otherwise, fixed seed).
    se = 1.2533 * NOISE / np.sqrt(count[count > 0])
    live = gray[count > 0].astype(int)
    error = curve.forward(live) - true_curve[live]
    assert np.all(np.abs(error) <= 4 * se), np.abs(error / se).max()
    # Between patches h ≈ 21 levels apart, interpolating adds at most h² max|f''| / 8 with
    # max|f''| = 6 D / (full - dead)² for the smoothstep: ≈ 1.1 nm.
    levels = np.arange(1024)
    h = np.diff(live).max()
    bound = 4 * se.max() + h**2 * 6 * DEPTH / (FULL - DEAD) ** 2 / 8
    np.testing.assert_allclose(cal.read("depth_per_level"), curve.forward(levels), rtol=0, atol=0)
    dense = np.abs(cal.read("depth_per_level") - true_curve)
    assert dense.max() <= bound, (dense.max(), bound)
    assert quality["dead_zone"] == max(g for g in live if g <= DEAD)
    assert np.all(curve.forward([0, 100, DEAD]) == 0)
    assert quality["noise_m"] == pytest.approx(np.median(se), rel=0.1)
    assert quality["rms_residual_m"] < 2 * quality["noise_m"]
    assert quality["reference_m"] == pytest.approx(-40e-9, abs=0.1e-9)


def test_contrast_calibration_arrays_and_units(chain):
    *_, result = chain
    (cal,) = result.outputs
    units = {name: info.units for name, info in cal.arrays.items()}
    assert units == {"knots_gray": "1", "knots_depth_m": "m", "depth_per_level": "m", "level_calibrated": "1",
                     "quantisation_error_m": "m", "patch_gray": "1", "patch_depth_m": "m",
                     "patch_sigma_m": "m", "patch_count": "1", "plot": "1"}
    assert cal.arrays["depth_per_level"].shape == cal.arrays["quantisation_error_m"].shape == (1024,)
    assert cal.read("level_calibrated").all()  # gray 0 (the reference) to 1023 (the top patch)
    curve = ContrastCurve.from_dict(cal.metadata["params"])
    np.testing.assert_array_equal(cal.read("knots_gray"), curve.knots_gray)
    # quantisation_error_m[g]: the error left by writing the depth midway between levels g, g + 1.
    q = cal.read("quantisation_error_m")
    inv = curve.invertible_levels
    live = inv[np.isin(inv + 1, inv)]
    assert len(live) > 600
    mid = (curve.forward(live) + curve.forward(live + 1)) / 2
    np.testing.assert_allclose(np.abs(curve.inverse(mid)[1]), q[live], rtol=1e-9, atol=1e-18)
    assert np.all(q >= 0) and cal.metadata["quality"]["invertible_levels"] == len(curve.invertible_levels)
    plot = cal.read("plot")
    assert plot.dtype == np.uint8 and plot.ndim == 3 and plot.shape[2] == 3
    curve_ink = np.all(plot == (30, 90, 220), axis=-1).sum()
    point_ink = np.all(plot == (210, 40, 40), axis=-1).sum()
    assert curve_ink > 500 and point_ink > 200, (curve_ink, point_ink)


def _bad_scan(store: Store, wedge, case: str) -> tuple[str, str]:
    if case == "too few patches":
        small = run_recipe(store, "layout.step-wedge", {"name": "small", "rows": 2, "cols": 2, "patch_px": 24,
                                                        "gap_px": 12}).outputs[0]
        return put_master_scan(store, small)[0].id, small.id
    if case == "flat":
        return put_master_scan(store, wedge, scale=0.0)[0].id, wedge.id
    if case == "replica":
        return put_master_scan(store, wedge, polarity=1)[0].id, wedge.id
    return put_master_scan(store, wedge, layout_id="f" * 64)[0].id, wedge.id


@pytest.mark.parametrize("case, message", [
    ("too few patches", "at least 5 distinct gray levels with a finite depth; got 4"),
    ("flat", "failed: depth does not rise by more than"),
    ("replica", "registration polarity +1"),
    ("other layout", "was registered to layout ffffffffffff, not to layout:wedge@1"),
])
def test_failed_calibrations_exit_2_with_one_line_and_store_nothing(chain, tmp_path, case, message):
    store, wedge, *_ = chain
    scan, layout = _bad_scan(store, wedge, case)
    text = f'recipe = "calibrate.contrast-curve"\n[params]\nscan = "{scan}"\nwedge = "{layout}"\n'
    assert message in refused(store, tmp_path / "cal.toml", text)


# --- simulate.psf through the measured curve: gray levels inside its calibrated range only ------

@pytest.fixture(scope="module")
def lens_layout(chain):
    """A Fresnel lens (64 µm, f = 1 mm) made into gray levels through the chain's contrast curve."""
    store, *_, result = chain
    (cal,) = result.outputs
    design = run_recipe(store, "design.fresnel-lens", {"name": "lens", "focal_length_m": 1e-3,
                                                       "diameter_m": 64e-6, "pitch_m": PITCH}).outputs[0]
    params = {"design": design.ref, "calibration": cal.ref}
    (layout,) = run_recipe(store, "layout.from-design", params).outputs
    assert layout.parents == (design.id, cal.id)
    return store, cal, layout


def _put_layout_like(store: Store, layout, name: str, gray: np.ndarray, parents=None):
    """A layout with ``layout``'s metadata and parents (so its contrast-curve parent) but other levels."""
    meta = {k: v for k, v in layout.metadata.items() if k in ("pitch_m", "levels", "polarity")}
    return store.put("layout", name, {**meta, "description": f"{name}: edited from {layout.ref}"},
                     {"gray": Array(gray.astype(np.uint16), "1", pitch=(PITCH, PITCH))},
                     parents=list(parents or layout.parents))


def test_simulate_psf_refuses_gray_levels_outside_the_calibrated_range(lens_layout, tmp_path):
    store, cal, layout = lens_layout
    curve = ContrastCurve.from_dict(cal.metadata["params"])
    assert curve.gray_range == (0.0, 1023.0)  # the Fig. S1 wedge (gray 1..1023) and its reference
    # The same measurement with the patches below gray 300 left out: calibrated on gray 300..1023.
    keep = curve.gray >= 300
    narrow = fit_contrast_curve(curve.gray[keep], curve.depth[keep], curve.sigma[keep], n_levels=1024)
    narrow_cal = store.put("calibration", "contrast-narrow", {**cal.metadata, "params": narrow.to_dict()},
                           {k: Array(cal.read(k), info.units) for k, info in cal.arrays.items()},
                           parents=list(cal.parents))
    lo = narrow.gray_range[0]
    gray = np.pad(layout.read("gray"), 8)  # with an unexposed frame of gray 0
    edited = _put_layout_like(store, layout, "lens-narrow", gray, parents=[layout.parents[0], narrow_cal.id])
    text = f'recipe = "simulate.psf"\n[params]\nlayout = "{edited.ref}"\ndistance_m = 1e-3\n'
    stderr = refused(store, tmp_path / "psf.toml", text)
    outside = int(np.count_nonzero(gray < lo))
    assert (f"{edited.ref} through {narrow_cal.ref}: {outside} of {gray.size} pixels have gray levels "
            f"outside the calibrated range {lo:g}..1023 (found 0..{gray.max()})") in stderr, stderr
    assert "re-make the layout through this curve, or calibrate over a wider gray range" in stderr


def test_simulate_psf_maps_an_unexposed_frame_to_zero_depth(lens_layout):
    store, cal, layout = lens_layout
    gray = layout.read("gray")
    framed = _put_layout_like(store, layout, "lens-framed", np.pad(gray, 8))
    depth = written_depth(RunContext(store), framed)
    assert np.all(depth[:8] == 0) and np.all(depth[:, -8:] == 0)  # gray 0: the measured reference
    np.testing.assert_array_equal(depth[8:-8, 8:-8], written_depth(RunContext(store), layout))


def test_dataset_build_takes_a_layout_made_through_the_curve_and_a_master_scan(lens_layout):
    """Inputs: the depth each gray level writes through the curve; targets: the master scan, negated."""
    store, cal, layout = lens_layout
    scan, _ = put_master_scan(store, layout)  # registered with polarity -1: pits are lower
    params = {"scans": [scan.id], "input_pitch_m": PITCH, "output_pitch_m": PITCH, "crop_px": 16}
    result = run_recipe(store, "dataset.build", {**params, "name": "lens-pairs"})
    (ds,) = result.outputs
    assert cal.id in result.run.metadata["inputs"]  # the curve is an input of the run: lineage
    written, height = written_depth(RunContext(store), layout), scan.read("height")
    x, y = ds.read("inputs"), ds.read("targets")
    assert len(ds.metadata["pairs"]) == len(x) >= 4
    for pair, xi, yi in zip(ds.metadata["pairs"], x, y, strict=True):
        y0, x0 = pair["crop_px"]
        crop = np.s_[y0:y0 + 16, x0:x0 + 16]
        assert pair["target_sign"] == -1 and y0 >= 12  # the scan misses the top 12 rows
        np.testing.assert_array_equal(xi, written[crop].astype(np.float32))
        np.testing.assert_array_equal(yi, (-height[crop]).astype(np.float32))
    fabricated = np.corrcoef(x.ravel(), y.ravel())[0, 1]
    assert fabricated > 0.95, fabricated  # depth written and depth measured agree in sense


def test_dataset_build_refuses_targets_finer_than_the_registered_scan(lens_layout):
    """A scan registered at the layout pitch holds no detail at half that pitch: no repeated pixels."""
    store, cal, layout = lens_layout
    scan, _ = put_master_scan(store, layout)
    before = len(store.log())
    with pytest.raises(InputError, match=r"registered at 1000 nm per pixel; targets at 500 nm would repeat"):
        run_recipe(store, "dataset.build", {"scans": [scan.id], "input_pitch_m": PITCH,
                                            "output_pitch_m": PITCH / 2, "crop_px": 16})
    assert len(store.log()) == before


def test_simulate_psf_maps_levels_at_both_calibrated_ends(lens_layout):
    store, cal, layout = lens_layout
    curve = ContrastCurve.from_dict(cal.metadata["params"])
    ends = np.ones((32, 32), np.uint16)
    ends[:, 16:] = 1023  # exactly the lowest and the highest calibrated level
    both = _put_layout_like(store, layout, "lens-ends", ends)
    ctx = RunContext(store)
    depth = written_depth(ctx, both)
    assert ctx.inputs == [cal.id]  # the curve is read, and noted as an input of the run
    # Gray 1 is in the dead zone (depth 0); 1023 on the plateau, at the fitted full depth.
    np.testing.assert_array_equal(depth[:, :16], 0.0)
    np.testing.assert_allclose(depth[:, 16:], curve.max_depth, rtol=1e-12)
    assert curve.max_depth == pytest.approx(DEPTH, abs=1e-9)
    result = run_recipe(store, "simulate.psf", {"layout": both.ref, "distance_m": 50e-6})
    (sim,) = result.outputs
    assert sim.parents == (both.id,) and result.run.metadata["inputs"] == [both.id, cal.id]
    assert sim.read("intensity").sum() == pytest.approx(1.0, rel=1e-5)
    lens = run_recipe(store, "simulate.psf", {"layout": layout.ref, "distance_m": 100e-6}).outputs[0]
    assert lens.parents == (layout.id,)


# --- litho.train ------------------------------------------------------------------------------

R = 2  # litho-input 1 µm → output 0.5 µm
TINY = {"model": "neural", "f0": 8, "fi": 8, "n_blocks": 2, "crop": 16, "batch": 4, "steps_per_epoch": 20,
        "max_epochs": 4, "patience": 2, "lr": 3e-3, "val_fraction": 1 / 3, "seed": 0}


def _pairs(n_scans: int = 6, tiles: int = 2, side: int = 32):
    """Blocky layouts (0..1 µm in 0.25 µm steps) and their heights from a known physical model."""
    truth = build_model("physical", sigma=0.4e-6, pitch=PITCH, r=R, n_knots=3, x_max=1e-6)
    truth.curve.set_values([0.0, 0.25e-6, 0.9e-6])
    rng = np.random.default_rng(0)
    inputs, targets, meta = [], [], []
    for scan in range(n_scans):
        for tile in range(tiles):
            blocks = rng.integers(0, 5, (side // 4, side // 4))
            x = (np.kron(blocks, np.ones((4, 4))) * 0.25e-6).astype(np.float32)
            with torch.no_grad():
                y = truth(torch.from_numpy(x)[None, None])[0, 0].numpy()
            inputs.append(x)
            targets.append(y + rng.normal(0, 2e-9, y.shape).astype(np.float32))
            meta.append({"scan": f"scan-{scan}", "layout": f"layout-{scan}", "tile": tile})
    return np.stack(inputs), np.stack(targets), meta


def put_dataset(store: Store, name: str = "pairs", output_pitch: float = PITCH / R, inputs=None, targets=None,
                meta=None):
    x, y, m = _pairs()
    return store.put("dataset", name, {"input_pitch_m": [PITCH, PITCH], "output_pitch_m": [output_pitch] * 2,
                                       "pairs": m if meta is None else meta},
                     {"inputs": Array(x if inputs is None else inputs, "m"),
                      "targets": Array(y if targets is None else targets, "m")})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A dataset of 6 scans × 2 tiles and the tiny neural model trained on it with run_recipe."""
    store = Store.create(tmp_path_factory.mktemp("train") / "labstore")
    ds = put_dataset(store)
    seen = []
    result = run_recipe(store, "litho.train", {"dataset": ds.ref, **TINY},
                        progress=lambda message, fraction: seen.append((message, fraction)))
    return store, ds, result, seen


def test_trained_model_beats_nearest_on_held_out_scans(trained):
    store, ds, result, seen = trained
    (rec,) = result.outputs
    meta = rec.metadata
    assert rec.kind == "litho_model" and rec.parents == (ds.id,) and meta["upsample_ratio"] == R
    assert meta["input_pitch_m"] == [PITCH, PITCH] and meta["output_pitch_m"] == [PITCH / R] * 2
    split = {part: set(meta["training"][f"{part}_scans"]) for part in ("train", "val", "test")}
    # 6 scans: 20 % (one) for the test, a third (two) for early stopping, three to train on
    assert [len(split[part]) for part in ("train", "val", "test")] == [3, 2, 1]
    assert set.union(*split.values()) == {m["scan"] for m in ds.metadata["pairs"]}
    assert sum(len(v) for v in split.values()) == 6  # disjoint
    assert meta["training"]["test_pairs"] == 2 and meta["training"]["train_pairs"] == 6
    metrics = meta["metrics"]
    for part in ("val", "test"):
        # The baseline is nearest upsampling of exactly the held-out pairs.
        held = [i for i, m in enumerate(ds.metadata["pairs"]) if m["scan"] in split[part]]
        x, y = ds.read("inputs")[held], ds.read("targets")[held]
        residual = np.kron(x.astype(float), np.ones((1, R, R))) - y
        nearest_rmse_nm = np.sqrt(np.mean(residual**2)) * 1e9
        assert metrics[f"nearest_{part}_rmse_nm"] == pytest.approx(nearest_rmse_nm, rel=1e-6)
        piston_free = np.sqrt(np.mean((residual - residual.mean(axis=(1, 2), keepdims=True)) ** 2)) * 1e9
        assert metrics[f"nearest_{part}_rmse_piston_free_nm"] == pytest.approx(piston_free, rel=1e-6)
        assert metrics[f"{part}_rmse_piston_free_nm"] <= metrics[f"{part}_rmse_nm"]  # a mean never adds
        assert metrics[f"{part}_rmse_nm"] < 0.6 * metrics[f"nearest_{part}_rmse_nm"], metrics
        assert metrics[f"{part}_psnr_db"] > metrics[f"nearest_{part}_psnr_db"] + 3
    val_loss = rec.read("val_loss")
    assert rec.arrays["val_loss"].units == rec.arrays["train_loss"].units == "m^2"
    assert len(val_loss) == len(seen) == meta["training"]["epochs"]
    assert metrics["best_epoch"] == np.argmin(val_loss)
    assert [f for _, f in seen] == [(i + 1) / TINY["max_epochs"] for i in range(len(seen))]
    # Pairs are equal in size, so the best epoch's mean pair loss (m²) is the square of the RMSE.
    assert val_loss.min() == pytest.approx((metrics["val_rmse_nm"] * 1e-9) ** 2, rel=1e-5)
    weights = {k: v for k, v in rec.arrays.items() if k.startswith("w.")}
    assert {"w.head.weight", "w.project.bias"} <= set(weights)
    assert all(v.units == "1" and v.dtype == "<f4" for v in weights.values())
    assert meta["config"]["model"]["f0"] == 8 and meta["config"]["training"]["crop"] == 16


def test_load_litho_model_reproduces_the_trained_predictions(trained):
    store, ds, result, _ = trained
    (rec,) = result.outputs
    x, y, meta = ds.read("inputs"), ds.read("targets"), ds.metadata["pairs"]
    pairs = [(m["scan"], a, b) for m, a, b in zip(meta, x, y)]
    keys = ("crop", "batch", "steps_per_epoch", "max_epochs", "patience", "lr", "val_fraction", "seed")
    core = train(pairs, {"name": "neural", "f0": 8, "fi": 8, "n_blocks": 2, "r": R},
                 TrainConfig(**{k: TINY[k] for k in keys}, test_fraction=0.2))  # the recipe's default
    loaded = load_litho_model(rec)
    layouts = torch.from_numpy(x[:, None])
    with torch.no_grad():
        torch.testing.assert_close(loaded(layouts), core.model()(layouts), rtol=0, atol=0)
    assert rec.metadata["metrics"]["val_rmse_nm"] == pytest.approx(core.val_rmse_nm, rel=1e-9)
    assert rec.metadata["metrics"]["test_rmse_nm"] == pytest.approx(core.test_rmse * 1e9, rel=1e-9)
    assert rec.metadata["training"]["test_scans"] == core.test_scans


def test_cli_run_of_a_recipe_file_trains_the_same_model(trained, tmp_path):
    store, ds, result, _ = trained
    recipe = tmp_path / "train.toml"
    lines = [f'dataset = "{ds.ref}"', 'name = "cli"'] + [f"{k} = {json.dumps(v)}" for k, v in TINY.items()]
    recipe.write_text('recipe = "litho.train"\n[params]\n' + "\n".join(lines) + "\n")
    out = invoke("run", recipe, "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    (cli,) = [store.get(r["id"]) for r in json.loads(out.stdout)["outputs"]]
    (api,) = result.outputs
    assert cli.ref == "litho_model:cli@1" and set(cli.arrays) == set(api.arrays)
    for name in api.arrays:
        np.testing.assert_array_equal(cli.read(name), api.read(name))


def test_physical_model_recovers_the_blur_and_fixed_models_are_only_evaluated(trained):
    store, ds, *_ = trained
    params = {"dataset": ds.ref, "model": "physical", "sigma_m": 1e-6, "crop": 16, "batch": 4,
              "steps_per_epoch": 20, "max_epochs": 4, "lr": 3e-2, "val_fraction": 1 / 3}
    physical = run_recipe(store, "litho.train", params).outputs[0]
    sigma = physical.metadata["config"]["model"]["sigma"]
    assert np.allclose(sigma, 0.4e-6, rtol=0.1), sigma
    metrics = physical.metadata["metrics"]
    assert metrics["val_rmse_nm"] < 0.2 * metrics["nearest_val_rmse_nm"], metrics
    val_scans = physical.metadata["training"]["val_scans"]
    held = [i for i, m in enumerate(ds.metadata["pairs"]) if m["scan"] in val_scans]
    with torch.no_grad():
        again = load_litho_model(physical)(torch.from_numpy(ds.read("inputs")[held, None]))[:, 0].double()
    rmse = torch.sqrt(torch.mean((again - torch.from_numpy(ds.read("targets")[held]).double()) ** 2))
    assert float(rmse) * 1e9 == pytest.approx(metrics["val_rmse_nm"], rel=1e-5)
    nearest = run_recipe(store, "litho.train", {"dataset": ds.ref, "model": "nearest",
                                                "val_fraction": 1 / 3}).outputs[0]
    assert not [k for k in nearest.arrays if k.startswith("w.")] and "val_loss" not in nearest.arrays
    assert nearest.metadata["metrics"]["val_rmse_nm"] == nearest.metadata["metrics"]["nearest_val_rmse_nm"]
    assert nearest.metadata["training"]["val_scans"] == physical.metadata["training"]["val_scans"]
    assert nearest.metadata["training"]["test_scans"] == physical.metadata["training"]["test_scans"]
    assert nearest.metadata["metrics"]["test_rmse_nm"] == nearest.metadata["metrics"]["nearest_test_rmse_nm"]
    with pytest.raises(InputError, match=r"'conventional' predicts on the input grid .* use 'nearest'"):
        run_recipe(store, "litho.train", {"dataset": ds.ref, "model": "conventional"})


def _bad_dataset(store: Store, case: str):
    x, y, meta = _pairs()
    if case == "pitch":
        return put_dataset(store, "pitch", output_pitch=0.3e-6)
    if case == "shapes":
        return put_dataset(store, "shapes", targets=y[:, :-2])
    if case == "no scan":
        return put_dataset(store, "no-scan", meta=[{"layout": m["layout"]} for m in meta])
    return put_dataset(store, "one-scan", meta=[{**m, "scan": "same"} for m in meta])


@pytest.mark.parametrize("case, message", [
    ("pitch", "input pitch [1e-06, 1e-06] m / output pitch [3e-07, 3e-07] m = ['3.333', '3.333'] is not one "
              "integer ratio"),
    ("shapes", "inputs (12, 32, 32), targets (12, 62, 64) and 12 pairs must be (N, H, W), (N, 2·H, 2·W)"),
    ("no scan", "every entry of 'pairs' needs a 'scan' id"),
    ("one scan", "training, validation and test needs at least 3 distinct scans; got 1"),
])
def test_bad_datasets_exit_2_with_one_line_and_store_nothing(tmp_path, case, message):
    store = Store.create(tmp_path / "labstore")
    ds = _bad_dataset(store, case)
    text = f'recipe = "litho.train"\n[params]\ndataset = "{ds.id}"\nf0 = 4\nfi = 4\ncrop = 16\n'
    assert message in refused(store, tmp_path / "train.toml", text)


@pytest.mark.parametrize("name, recipe", [("step_wedge", "layout.step-wedge"),
                                          ("litho_train_neural", "litho.train"),
                                          ("litho_train_physical", "litho.train")])
def test_recipe_files_name_their_recipe_and_only_known_parameters(name, recipe):
    found, params = load_recipe_file(ROOT / "recipes" / f"{name}.toml")
    assert found == recipe
    build_params(recipe, load_recipe(recipe).Params, params)  # raises on an unknown key or a bad value
