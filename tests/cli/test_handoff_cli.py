"""`labflow handoff export|verify`: JSON shapes, exit codes, lineage, and a tampered package."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture()
def store(tmp_path):
    s = Store.create(tmp_path / "labstore")
    gray = (np.add.outer(np.arange(21), np.arange(33)) % 17).astype(np.uint16)
    s.put("layout", "ramp", {"pitch_m": [1e-6, 1e-6], "levels": 17, "polarity": "depth",
                             "level_height_m": 50e-9},
          {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    return s


def test_export_then_verify(store, tmp_path):
    out = tmp_path / "pkg"
    res = invoke("handoff", "export", "layout:ramp", "--format", "gds", "--format", "tiff", "-o", out,
                 "--zip", "--store", store.root, "--json")
    assert res.exit_code == 0, res.output
    doc = json.loads(res.stdout)
    assert set(doc) == {"run", "package", "manifest"} and doc["package"] == str(out.resolve())
    m = doc["manifest"]
    assert m["layout"]["ref"] == "layout:ramp@1" and m["size_px"] == [21, 33] and m["levels"] == 17
    row = next(r for r in m["level_table"] if r["gray"] == 4)
    assert row["layer"] == 4 and row["target_depth_m"] == pytest.approx(200e-9)
    lineage = invoke("lineage", "handoff:ramp", "--store", store.root)
    assert "layout:ramp@1" in lineage.stdout and lineage.stdout.startswith("handoff:ramp@1")
    for target in (out, tmp_path / "pkg.zip"):
        ver = invoke("handoff", "verify", target, "--store", store.root, "--json")
        assert ver.exit_code == 0, ver.output
        doc = json.loads(ver.stdout)
        assert doc["ok"] is True and [f["format"] for f in doc["files"]] == ["gds", "tiff"]
        assert set(doc["files"][0]) == {"path", "format", "identical", "polygons", "vertices"}
        assert doc["files"][0]["vertices"] == 4 * doc["files"][0]["polygons"]
    plain = invoke("handoff", "verify", out, "--store", store.root)
    assert plain.exit_code == 0 and len(plain.stdout.strip().splitlines()) == 1
    assert "against the layout record" in plain.stdout


def test_refusals_exit_2_and_a_tampered_package_exits_1(store, tmp_path):
    out = tmp_path / "pkg"
    assert invoke("handoff", "export", "layout:ramp", "-o", out, "--store", store.root).exit_code == 0
    again = invoke("handoff", "export", "layout:ramp", "-o", out, "--store", store.root)
    assert again.exit_code == 2 and "already exists" in again.stderr and "Traceback" not in again.output
    bad = invoke("handoff", "export", "layout:ramp", "--format", "pdf", "-o", tmp_path / "x",
                 "--store", store.root)
    assert bad.exit_code == 2 and "pdf" in bad.stderr
    gds = next(out.glob("*.gds"))
    data = bytearray(gds.read_bytes())
    data[-40] ^= 0xFF
    gds.write_bytes(bytes(data))
    ver = invoke("handoff", "verify", out, "--store", tmp_path / "nowhere")
    assert ver.exit_code == 1 and gds.name in ver.stderr
    assert invoke("handoff", "verify", tmp_path, "--store", store.root).exit_code == 2  # no manifest


def test_the_recipe_file_names_the_recipe_and_known_parameters():
    from pathlib import Path

    from labflow.recipes._runtime.params import build_params
    from labflow.recipes._runtime.registry import load_recipe
    from labflow.recipes._runtime.runner import load_recipe_file

    name, params = load_recipe_file(Path(__file__).parents[2] / "recipes" / "handoff.toml")
    p = build_params(name, load_recipe(name).Params, params)
    assert name == "handoff.export" and p.formats == ("gds", "tiff") and p.zip


def test_a_damaged_manifest_is_refused_in_one_line(store, tmp_path):
    out = tmp_path / "pkg"
    assert invoke("handoff", "export", "layout:ramp", "-o", out, "--store", store.root).exit_code == 0
    doc = json.loads((out / "manifest.json").read_text())
    doc["size_px"] = [10**9, 10**9]
    (out / "manifest.json").write_text(json.dumps(doc))
    res = invoke("handoff", "verify", out, "--store", store.root)
    assert res.exit_code == 2 and "implausible size_px" in res.stderr and "Traceback" not in res.output
