"""Registration and the pair data set through the CLI, on the real raw scans and layouts."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Store


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


def _ncc(a, b):
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


@pytest.fixture()
def registered(tmp_path, shared_data):
    """FOV11 and FOV12: raw scans ingested and levelled, masks imported, scans registered."""
    store = Store.create(tmp_path / "labstore")
    raw = shared_data / "litho_pairs" / "raw_scans"
    out = []
    for fov in ("FOV11", "FOV12"):
        assert invoke("afm", "ingest", raw / "afm" / f"{fov}.txt.gz", "--pitch", "100nm",
                      "--z-unit", "m", "--store", store.root).exit_code == 0
        invoke("afm", "level", f"afm_scan:{fov}-Height", "--step", "plane", "--step",
               "zero_reference:method=minimum", "--store", store.root)
        invoke("layout", "import", raw / "mask" / f"{fov}.tif", "--pitch", "100nm", "--level-height",
               "100nm", "--polarity", "height", "--store", store.root)
        png = tmp_path / f"{fov}.png"
        result = invoke("afm", "register", f"afm_scan:{fov}-Height", "--layout", f"layout:{fov}",
                        "--overlay", png, "--store", store.root, "--json")
        assert result.exit_code == 0, result.output
        out.append((json.loads(result.stdout), png))
    return store, out


def test_register_stores_the_scan_on_the_layout_grid(registered):
    store, results = registered
    for result, png in results:
        rec = store.get(result["outputs"][0]["id"])
        reg = rec.metadata["registration"]
        layout = store.get(reg["layout"])
        assert np.array(reg["matrix_scan_px_to_layout_px"]).shape == (3, 3)
        # the authors' registered tiles reach an NCC of 0.94-0.97 on these scans (data README and
        # tests/afm/test_register.py); a plain resize only 0.42-0.60
        assert reg["ncc"] > 0.93
        z, valid = rec.read("height"), rec.read("valid")
        assert z.shape == layout.read("gray").shape and valid.mean() > 0.99
        assert _ncc(z[valid], layout.read("gray")[valid].astype(float)) > 0.93
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert set(rec.parents) == {layout.id, store.get(result["run"]["id"]).metadata["inputs"][0]}


def test_dataset_build_cuts_aligned_pairs(registered, tmp_path):
    store, results = registered
    recipe = tmp_path / "ds.toml"
    scans = [r["outputs"][0]["id"] for r, _ in results]
    recipe.write_text(f'recipe = "dataset.build"\n[params]\nscans = {json.dumps(scans)}\n'
                      f'input_pitch_m = 1e-7\noutput_pitch_m = 1e-7\ncrop_px = 128\n')
    out = invoke("run", recipe, "--store", store.root, "--json")
    assert out.exit_code == 0, out.output
    ds = store.get(json.loads(out.stdout)["outputs"][0]["id"])
    x, y = ds.read("inputs"), ds.read("targets")
    assert x.shape == y.shape and x.shape[1:] == (128, 128) and len(x) == len(ds.metadata["pairs"]) >= 24
    assert {p["scan"] for p in ds.metadata["pairs"]} == set(scans)
    for xi, yi in zip(x, y, strict=True):
        assert _ncc(xi, yi) > 0.85  # every crop aligned: fabricated heights follow the layout
    bad = tmp_path / "bad.toml"
    bad.write_text(recipe.read_text().replace("output_pitch_m = 1e-7", "output_pitch_m = 3e-8"))
    result = invoke("run", bad, "--store", store.root)
    assert result.exit_code == 2 and "not an integer" in result.stderr


def test_an_upsample_too_large_for_memory_is_refused_before_registering(registered):
    store, _ = registered
    before = [r.id for r in store.log()]
    result = invoke("afm", "register", "afm_scan:FOV11-Height", "--layout", "layout:FOV11", "--upsample",
                    "100000", "--store", store.root)
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0, result.output
    assert "at upsample 100000 would need" in result.output and "lower upsample" in result.output
    assert [r.id for r in store.log()] == before
