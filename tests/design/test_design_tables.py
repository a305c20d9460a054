"""Recipes ``design.table-s2`` / ``design.table-s3`` and their CLI: the paper's patterns, records, refusals.

The truth is :func:`labflow.synthetic.true_litho`, a fabrication process with development loading
and gradient erosion that a Gaussian blur and a monotone curve cannot express; the models are
trained on design-like layouts it "fabricates", and the designs are also evaluated under it.
"""

from __future__ import annotations

import html
import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from labflow.cli import app
from labflow.design.forward import linear_levels
from labflow.design.tables import Setup, design_like_layouts, frame_target
from labflow.errors import InputError
from labflow.optics.materials import ORMOCOMP
from labflow.store import Array, Store
from labflow.synthetic import true_litho

ROOT = Path(__file__).resolve().parents[2]
S2, S3 = ROOT / "recipes" / "hologram_table_s2_small.toml", ROOT / "recipes" / "hologram_table_s3_small.toml"
MODELS = ["conventional", "nearest", "physical", "neural"]


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def table_json(out, key: str) -> dict:
    assert out.exit_code == 0, out.output
    data = json.loads(out.stdout)
    assert list(data) == [key] and list(data[key]) == ["rows", "columns", "psnr_db"]
    return data[key]


@pytest.mark.slow
def test_table_s2_recipe_reproduces_the_papers_pattern(store: Store, tmp_path: Path):
    page = tmp_path / "s2.html"
    t = table_json(invoke("design", "table-s2", S2, "--json", "-o", page, "--store", store.root), "table_s2")
    assert t["rows"] == [*MODELS, "true"] and t["columns"] == MODELS
    psnr = np.array(t["psnr_db"])
    # each column's best over the four models is its diagonal (the paper's Table S2); measured
    # diagonal 16.7 / 17.2 / 14.5 / 14.1 dB, the next best in each column 12.3 / 12.9 / 12.8 / 12.8
    assert (psnr[:4].argmax(axis=0) == np.arange(4)).all(), psnr
    # under the true process the design made through the neural model beats the other three
    # (measured: conventional 3.8, nearest 4.0, physical 12.2, neural 13.2 dB on one CPU; 3.8, 3.9,
    # 12.4, 12.9 dB on another, whose torch kernels are AVX2: the neural design's margin over the
    # physical one moves by half a dB with the CPU's vector kernels, so only the order is asserted)
    assert psnr[4].argmax() == 3, psnr
    # the conventional designs know nothing of 250 nm fabrication: under the truth they are far worse
    assert psnr[4, :2].max() < psnr[4, 2:].min() - 5, psnr

    rec = store.get("cross_evaluation:table-s2-small@latest")
    np.testing.assert_array_equal(rec.read("psnr_db"), psnr)
    assert rec.arrays["psnr_db"].units == "dB" and rec.arrays["height"].units == "m"
    assert rec.arrays["height"].pitch == (2e-6, 2e-6) and rec.read("height").shape == (4, 16, 16)
    levels = linear_levels(16, rec.metadata["truth"]["max_depth_m"] / 15).numpy().astype(np.float32)
    assert np.abs(rec.read("height")[..., None] - levels).min(-1).max() < 1e-12  # writer levels only
    assert rec.read("intensity_true").shape == (4, 16, 16)
    neural, physical = (store.get(rec.metadata["models"][k]) for k in ("neural", "physical"))
    assert neural.metadata["upsample_ratio"] == 4 and neural.metadata["output_pitch_m"] == [250e-9] * 2
    assert {neural.id, physical.id, store.get("target:frame-16@latest").id} == set(rec.parents)
    html = rec.read("html").tobytes().decode()
    assert page.read_text() == html and "<table>" in html and html.count("*</td>") == 4


@pytest.mark.slow
def test_the_table_s2_page_shows_each_image_with_its_scale_beside_the_target_and_lengths_with_units(
        store: Store, tmp_path: Path):
    """What a reader of ``-o table_s2.html`` sees: every image a figure with a scale bar and a colour
    bar, the target beside the reconstructions, the light in the window said in words where a
    reconstruction is dim, pitches as a person writes them (they were bare 16² images, ``2e-06 m``)."""
    out = invoke("design", "table-s2", S2, "-o", tmp_path / "s2.html", "--store", store.root)
    assert out.exit_code == 0, out.output
    page = (tmp_path / "s2.html").read_text()
    figures = re.findall(r"<img [^>]*>", page)
    for tag in figures:
        panels = re.search(r"data-panels='([^']*)'", tag)
        assert panels, f"an image without its scale: {tag[:120]}"
        assert all(p["scale_bar"] and p["colour_key"] for p in json.loads(html.unescape(panels.group(1))))
    assert len(figures) == 2, f"{len(figures)} figures, not the heights and the far fields on one scale each"
    alts = [html.unescape(a) for a in re.findall(r'alt="([^"]*)"', page)]
    assert any("the target, then each design" in alt for alt in alts), alts
    text = html.unescape(re.sub(r"<img [^>]*>", "", page))
    assert "light in the target's window" in text
    assert "Design pitch 2 µm, simulation pitch 250 nm" in text and "e-06" not in text and "e-07" not in text


@pytest.mark.slow
def test_table_s2_tells_its_progress_epoch_by_epoch_and_never_back(store: Store):
    """The training, two thirds of a Table S2 run, tells each epoch (it told one line at its start,
    so the small table sat some 14 s on "training litho models" and looked hung)."""
    from labflow.recipes._runtime.runner import load_recipe_file, run_recipe

    recipe, params = load_recipe_file(S2)
    told: list[tuple[str, float]] = []
    run_recipe(store, recipe, params, progress=lambda message, fraction: told.append((message, fraction)))
    epochs = [m for m, _ in told if re.fullmatch(r"training the neural model: epoch \d+ of at most \d+", m)]
    assert len(epochs) >= 5, told
    designing = next(i for i, (m, _) in enumerate(told) if m.startswith("designing through"))
    assert designing > len(epochs) and "fitting the physical model" in dict(told)
    fractions = [f for _, f in told]
    assert fractions == sorted(fractions) and 0.0 <= fractions[0] and fractions[-1] <= 1.0, told


@pytest.mark.slow
def test_table_s3_recipe_reproduces_the_papers_pattern(store: Store):
    t = table_json(invoke("design", "table-s3", S3, "--json", "--store", store.root), "table_s3")
    assert t["rows"] == ["same", "10x", "true"] and t["columns"] == ["2x", "4x", "8x", "10x"]
    same, at10, true = (np.array(row) for row in t["psnr_db"])
    drop = same - at10
    # the paper: similar at their own r, diverging at the fixed 10× standard, most for 2×
    # (21.8 → 17.4 dB), less with every higher r, none for 10× itself. Measured here: drops
    # 5.1 / 1.7 / 1.1 / 0 dB (paper 4.4 / 1.7 / 1.1 / 0).
    assert drop[0] > 2, t
    assert drop[0] > drop[1] > drop[2] > -0.1, t
    assert drop[3] == 0, t  # the 10× model is the standard
    # under the truth too, the design made through the 2× model is the worst (measured 7.4 dB
    # against 11.6 / 10.2 / 8.6)
    assert true.argmin() == 0 and true[0] < true[1:].min() - 0.5, t
    rec = store.get("cross_evaluation:table-s3-small@latest")
    assert rec.metadata["table"] == "table_s3" and len(rec.metadata["models"]) == 4
    ratios = sorted(store.get(m).metadata["upsample_ratio"] for m in rec.metadata["models"].values())
    assert ratios == [2, 4, 8, 10]


@pytest.fixture()
def wrong_model(store: Store):
    """A neural litho model record for 1 µm → 500 nm (r = 2): not the tables' r = 4 to 250 nm."""
    return store.put("litho_model", "neural-r2", {
        "model": "neural", "config": {"model": {"name": "neural", "f0": 4, "fi": 4, "n_blocks": 1, "r": 2}},
        "input_pitch_m": [1e-6, 1e-6], "output_pitch_m": [0.5e-6, 0.5e-6], "upsample_ratio": 2})


def test_bad_input_is_one_line_exit_2_and_nothing_stored(store: Store, wrong_model, tmp_path: Path):
    dark = store.put("target", "dark", {"description": "all zero"},
                     {"intensity": Array(np.zeros((16, 16), np.float32), "1")})
    before = [r.id for r in store.log()]
    for command, args, message in [
        ("table-s2", ("--set", "simulation_pitch_m=300e-9"), "not an integer multiple"),
        ("table-s3", ("--set", "design_pitch_m=3e-6"), "not an integer multiple"),
        ("table-s2", ("--set", f"neural_model={wrong_model.id}"), "this table needs a neural model"),
        ("table-s2", ("--set", f"target={dark.id}"), "no energy"),
        ("table-s3", ("--set", f"target={dark.id}"), "no energy"),
        ("table-s3", ("--set", "ratios=[2, 4]"), "include the standard 10"),
        ("table-s2", ("--set", "design_px=4"), "larger than"),
    ]:
        recipe = S2 if command == "table-s2" else S3
        out = invoke("design", command, recipe, *args, "--store", store.root)
        assert out.exit_code == 2, (args, out.output)
        assert message in out.stderr and len(out.stderr.strip().splitlines()) == 1, out.stderr
        assert "Traceback" not in out.output
    out = invoke("design", "table-s2", ROOT / "recipes" / "hologram_small.toml", "--store", store.root)
    assert out.exit_code == 2 and "is a 'design.hologram' recipe" in out.stderr, out.output
    assert [r.id for r in store.log()] == before  # nothing stored, not even the built-in target


def test_setup_refuses_a_non_integer_pitch_ratio():
    with pytest.raises(InputError, match=r"ratio 0\.833"):
        Setup(2e-6, 300e-9, 8, ORMOCOMP, 633e-9, 0.1)
    assert Setup(2e-6, 250e-9, 4, ORMOCOMP, 633e-9, 0.1).factor == 2


def test_design_like_layouts_are_writer_levels_in_design_pixels():
    levels = linear_levels(16, 1e-6 / 15)
    layouts = design_like_layouts(4, 12, 2, levels, seed=1)
    table = levels.numpy().astype(np.float32)
    for a in layouts:
        assert a.shape == (24, 24) and np.isin(a, table).all()
        np.testing.assert_array_equal(a, np.kron(a[::2, ::2], np.ones((2, 2))))  # constant per design pixel
        assert len(np.unique(a)) > 8  # spread over the levels, not a step wedge


def test_frame_target_and_truth_is_one_process_on_every_grid():
    t = torch.zeros(16, 16)
    t[1:15, 1:3] = t[1:15, 13:15] = t[1:3, 1:15] = t[13:15, 1:15] = t[7:9, :] = 1
    assert torch.equal(frame_target(16), t)  # a 2 px frame with a bar across, as the S2 tests' target
    # a uniform layout fabricates the same depth on every grid (the process is defined in metres);
    # far from the edge a wide step gives the same depth profile at r = 2 and (block-averaged) r = 10
    x = torch.full((1, 1, 12, 12), 0.6e-6)
    x[..., :, 6:] = 0.2e-6
    coarse = true_litho(r=2, max_depth_m=1.2e-6)(x)[0, 0, 12, 4:20]
    fine = true_litho(r=10, max_depth_m=1.2e-6)(x)[0, 0, 60, 20:100]
    flat = [true_litho(r=q, max_depth_m=1.2e-6)(torch.full((1, 1, 8, 8), 0.6e-6)) for q in (2, 10)]
    assert torch.allclose(flat[0], flat[1][..., :16, :16])
    # measured: at most 75 nm apart (6 % of the depth range) where the edge is sharpest, the 0.5 µm
    # blur being only one 500 nm pixel wide at r = 2
    assert (coarse - fine.reshape(16, 5).mean(-1)).abs().max() < 0.1 * 1.2e-6


def test_report_page_marks_each_columns_best():
    from labflow.report.cross_table import cross_table_page

    page = cross_table_page("T", ["a", "b"], ["x", "y"], [[1.0, 5.0], [2.0, 3.0]], ["note <1>"])
    assert "<td>1.0</td><td>5.0 *</td>" in page and "<td>2.0 *</td><td>3.0</td>" in page
    assert "note &lt;1&gt;" in page and "<img" not in page


def test_a_stored_model_fits_the_setup_only_at_its_pitches_and_ratio():
    """At 2 µm design, 250 nm simulation and r = 8 the litho input is 2 µm and a model at r maps it to
    2 µm / r; a model for other pitches, another ratio or another pitch along one axis does not fit."""
    setup = Setup(2e-6, 250e-9, 8, ORMOCOMP, 633e-9, 0.1)
    assert setup.output_pitch() == pytest.approx(250e-9, rel=1e-15)
    assert setup.output_pitch(4) == pytest.approx(500e-9, rel=1e-15)
    assert setup.fits((2e-6, 2e-6), (250e-9, 250e-9))
    assert setup.fits((2e-6 * (1 + 1e-12), 2e-6), (250e-9, 250e-9))  # a rounding off in the 12th digit
    assert setup.fits((2e-6, 2e-6), (500e-9, 500e-9), r=4)
    assert not setup.fits((2e-6, 2e-6), (500e-9, 500e-9))
    assert not setup.fits((1e-6, 1e-6), (250e-9, 250e-9))
    assert not setup.fits((2e-6, 1e-6), (250e-9, 250e-9))
    assert not setup.fits((2e-6, 2e-6), (250e-9, 125e-9))
    assert not setup.fits((2e-6,), (250e-9,))


def test_the_physical_fit_memory_is_its_blur_on_the_simulation_grid():
    """24 design pixels of 2 µm are 192 samples of 250 nm; σ = 0.8 µm is 3.2 samples, a kernel of
    half-width ceil(12.8) = 13: 3 float32 images of 218² with gradients (×4)."""
    from labflow.design.footprint import physical_fit_bytes

    assert physical_fit_bytes(24, 2e-6, 250e-9, 0.8e-6, 3) == 3 * 16 * 218**2
    assert physical_fit_bytes(24, 2e-6, 250e-9, 0.8e-6, 0) == 16 * 218**2  # at least one image
