"""`handoff export --plan`: sizes and times predicted from a sample of tiles; a file that would not fit on
the disk refused in one line, nothing written."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from labflow.cli import app
from labflow.handoff import plan as plan_mod
from labflow.store import Array, Store

# 256 x 192 px of a periodic pattern: every 32 px tile alike, so a sample predicts the whole
GRAY = (np.add.outer(np.arange(256) // 2, np.arange(192)) % 8 + 1).astype(np.uint16)
FORMATS = ["gds", "oasis", "tiff", "png"]


def _store(tmp_path):
    store = Store.create(tmp_path / "labstore")
    store.put("layout", "p", {"pitch_m": [1e-6, 1e-6], "levels": 9, "polarity": "depth"},
              {"gray": Array(GRAY, "1", pitch=(1e-6, 1e-6))})
    return store


def _invoke(store, out, *extra):
    args = [a for f in FORMATS for a in ("--format", f)]
    return CliRunner().invoke(app, ["handoff", "export", "layout:p", *args, "--tile-mm", "0.032", "-o",
                                    str(out), "--store", str(store.root), *extra])


def test_the_plan_predicts_each_file_and_writes_nothing(tmp_path):
    store = _store(tmp_path)
    res = _invoke(store, tmp_path / "pkg", "--plan", "--json")
    assert res.exit_code == 0, res.output
    predicted = {p["format"]: p["bytes"] for p in json.loads(res.stdout)}
    assert not (tmp_path / "pkg").exists() and not list(tmp_path.glob(".pkg*"))
    res = _invoke(store, tmp_path / "pkg")
    assert res.exit_code == 0, res.output
    manifest = json.loads((tmp_path / "pkg" / "manifest.json").read_text())
    written = {f["format"]: f["bytes"] for f in manifest["files"] if f["format"] != "preview"}
    assert set(predicted) == set(FORMATS)
    for fmt in FORMATS:  # within the headers, cell names and placements a sample does not see
        assert abs(predicted[fmt] - written[fmt]) <= 0.1 * written[fmt] + 1500, (fmt, predicted, written)


def test_a_format_that_would_not_fit_is_refused_in_one_line(tmp_path, monkeypatch):
    store = _store(tmp_path)
    monkeypatch.setattr(plan_mod, "free_bytes", lambda out: 5000)
    res = _invoke(store, tmp_path / "pkg", "--plan")
    assert res.exit_code == 2
    (line,) = res.output.strip().splitlines()
    assert "GDS file" in line and "GB free" in line and "--format gds" in line
    assert not (tmp_path / "pkg").exists()


def test_an_export_whose_file_would_not_fit_is_refused_before_anything_is_written(tmp_path, monkeypatch):
    store = _store(tmp_path)
    before = [r.id for r in store.log()]
    monkeypatch.setattr(plan_mod, "free_bytes", lambda out: 5000)
    res = _invoke(store, tmp_path / "pkg")
    assert res.exit_code == 2, res.output
    (line,) = res.output.strip().splitlines()
    assert "GDS file" in line and "GB free" in line and "--format gds" in line
    assert not (tmp_path / "pkg").exists() and not list(tmp_path.glob(".pkg*"))
    assert [r.id for r in store.log()] == before


def test_the_sample_reads_only_its_tiles_and_picks_the_tiles_read_in_order_would(tmp_path):
    """A record's plan reads its 8 sampled tiles alone; the same tiles as reading them all in order."""
    import dataclasses

    from labflow.handoff.package import ExportOptions
    from labflow.recipes.handoff_export import layout_source

    store = Store.create(tmp_path / "labstore")
    gray = np.random.default_rng(4).integers(1, 9, (300, 200)).astype(np.uint16)  # every tile its own
    rec = store.put("layout", "r", {"pitch_m": [1e-6, 1e-6], "levels": 9, "polarity": "depth"},
                    {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    src = layout_source(store, rec)
    opt = ExportOptions(formats=("gds", "oasis", "png"), tile_mm=0.032)

    def not_read_whole(tile):
        raise AssertionError("the plan read the layout tile by tile instead of its sample")

    alone = plan_mod.predict(dataclasses.replace(src, tiles=not_read_whole), opt)
    in_order = plan_mod.predict(dataclasses.replace(src, region=None), opt)
    assert [(p.format, p.bytes) for p in alone] == [(p.format, p.bytes) for p in in_order]
