"""Writers that store records build a typed record object and store its ``to_metadata()``, and what
they store reads back through ``from_record`` with the same SI values, valid under ``data_schema/``.

Checked on the syntax of the modules listed in :data:`TYPED_WRITERS`: the metadata handed to
``ctx.put(kind, name, metadata, ...)``, ``store.put(kind, name, metadata, ...)`` or
``store.writer(kind, name, metadata, ...)`` is a ``<record>.to_metadata()`` call, a name bound to one
in the same function, or a parameter handed on from a caller, never a dict built by hand.
"""

from __future__ import annotations

import ast
import json
import time
from pathlib import Path

import jsonschema
import numpy as np
import pytest
import torch

from labflow import __version__
from labflow.capture.synthetic import SensorModel, psf_scene, render_mosaic, write_dng
from labflow.design.crosseval import CrossTable
from labflow.design.tables import Setup, TableResult, Trained
from labflow.errors import IntegrityError
from labflow.litho.registry import build_model
from labflow.optics.materials import get_material
from labflow.recipes._runtime.cross_tables import put_model, put_table, target_of
from labflow.recipes._runtime.runner import RunContext, run_recipe
from labflow.records import CrossEvaluation, LithoModel, Report, Run, Simulation, Target
from labflow.store import Array, Store
from tests.recipes.test_report_psf import PIXEL, SIGMA, SIM_PITCH, N, simulated, truth_on_sensor

ROOT = Path(__file__).resolve().parents[2]

TYPED_WRITERS = ("labflow/recipes/report_psf.py", "labflow/recipes/litho_train.py",
                 "labflow/recipes/_runtime/runner.py", "labflow/recipes/_runtime/cross_tables.py")
"""Modules whose every record writer goes through a :mod:`labflow.records` class."""

WRITERS = {"put", "writer"}


def _to_metadata(node: ast.AST) -> bool:
    return isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
        and node.func.attr == "to_metadata"


def _own_nodes(scope: ast.AST):
    """The nodes of a function's body, not those of functions defined inside it."""
    stack = list(ast.iter_child_nodes(scope))
    while stack:
        node = stack.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            stack.extend(ast.iter_child_nodes(node))


def _made_by_to_metadata(scope: ast.FunctionDef | ast.AsyncFunctionDef, name: str) -> bool:
    """Whether ``name`` is a parameter of ``scope`` (its caller made it) or every assignment of it in
    ``scope`` is a ``to_metadata()`` call (and one exists)."""
    if name in {a.arg for a in (*scope.args.posonlyargs, *scope.args.args, *scope.args.kwonlyargs)}:
        return True
    values = [n.value for n in _own_nodes(scope) if isinstance(n, ast.Assign)
              for t in n.targets if isinstance(t, ast.Name) and t.id == name]
    return bool(values) and all(_to_metadata(v) for v in values)


def writer_findings(source: str, where: str) -> list[str]:
    """``where:line`` of each record writer given metadata not made by ``to_metadata()``."""
    found = []
    for scope in ast.walk(ast.parse(source)):
        if not isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in _own_nodes(scope):
            if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in WRITERS):
                continue
            metadata = next((k.value for k in node.keywords if k.arg == "metadata"),
                            node.args[2] if len(node.args) > 2 else None)
            if metadata is None or _to_metadata(metadata) or (
                    isinstance(metadata, ast.Name) and _made_by_to_metadata(scope, metadata.id)):
                continue
            found.append(f"{where}:{node.lineno}")
    return sorted(found, key=lambda f: int(f.rsplit(":", 1)[1]))


def test_the_listed_writers_store_typed_records():
    offenders = []
    for rel in TYPED_WRITERS:
        offenders += writer_findings((ROOT / rel).read_text(), rel)
    assert not offenders, f"build a labflow.records object and store its to_metadata(): {offenders}"


def test_the_rule_finds_hand_built_metadata_and_nothing_else():
    planted = ("def f(ctx, store, rec, w):\n"
               "    ctx.put('report', 'n', {'title': 't'})\n"              # 2: a dict display
               "    ctx.put('report', 'n', metadata=dict(title='t'))\n"    # 3: a dict call
               "    meta = {'recipe': 'x'}\n"
               "    store.writer('run', 'x', meta, parents=[])\n"          # 5: a name bound to a dict
               "    ctx.put('report', 'n', rec.to_metadata(), {})\n"
               "    md = rec.to_metadata()\n"
               "    store.put('run', 'x', md)\n"
               "    w.put('a')\n"                                          # no metadata argument
               "    def inner(md):\n"
               "        store.writer('run', 'x', md)\n"                   # handed on from its caller
               "    def other():\n"
               "        store.writer('run', 'x', md)\n")                  # 13: bound in another function
    assert writer_findings(planted, "m.py") == ["m.py:2", "m.py:3", "m.py:5", "m.py:13"]


# ------------------------------------------------------------------ what the writers store, read back

def _schema_file(kind: str) -> dict:
    """The newest ``data_schema/<kind>.v<N>.json``, read as a file (not through labflow)."""
    newest = max((ROOT / "data_schema").glob(f"{kind}.v*.json"), key=lambda p: int(p.stem.rsplit("v", 1)[1]))
    return json.loads(newest.read_text())


def _read_back(rec, cls):
    """``rec`` as its typed class: valid under the newest schema file, and stating what was stored."""
    assert rec.schema_version == _schema_file(rec.kind)["x-labflow"]["version"]
    jsonschema.Draft202012Validator(_schema_file(rec.kind)).validate(rec.metadata)
    obj = cls.from_record(rec)
    assert obj.to_metadata() == rec.metadata
    return obj


@pytest.fixture(scope="module")
def psf_run(tmp_path_factory):
    """``report.psf`` run on a simulated PSF and a synthetic capture of it: (store, run, inputs)."""
    root = tmp_path_factory.mktemp("psf")
    store = Store.create(root / "labstore")
    sim = Simulation(method="analytic Gaussians", wavelengths_m=tuple(SIGMA), distance_m=10e-3,
                     pitch_m=(SIM_PITCH, SIM_PITCH))
    sim_rec = store.put("simulation", "gauss", sim.to_metadata(),
                        {"intensity": sim.grid_array("intensity", simulated(), "1")})
    sensor = SensorModel(vignetting=0.0)
    spot = render_mosaic(psf_scene(truth_on_sensor(simulated()), (128, 128), (64, 64)), sensor, seed=1)
    dng = write_dng(root / "spot.dng", spot, sensor)
    (capture,) = run_recipe(store, "capture.ingest", {"files": [str(dng)], "pitch_m": PIXEL,
                                                      "name": "spot"}).outputs
    t0 = time.perf_counter()
    result = run_recipe(store, "report.psf", {"measured": capture.id, "simulated": sim_rec.id, "crop_px": N})
    return store, result, (capture, sim_rec), time.perf_counter() - t0


def test_the_psf_report_reads_back_with_its_inputs_metrics_and_pixel_pitch(psf_run):
    _, result, (capture, sim), _ = psf_run
    (rec,) = result.outputs
    report = _read_back(rec, Report)
    assert report.report_type == "psf_comparison"
    assert report.title == f"PSF: {capture.ref} measured against {sim.ref} simulated"
    assert report.inputs == {"measured": capture.id, "simulated": sim.id}
    assert report.warnings == tuple(report.metrics["warnings"]) == ()
    assert report.metrics["extraction"]["crop_px"] == N
    assert report.html_text().lstrip().lower().startswith("<!doctype html")
    for name in ("psf_measured", "psf_simulated"):
        assert report.array(name).info.pitch == (PIXEL, PIXEL)  # the sensor's pixels, metres
        assert report.array(name).shape == (3, N, N)


def test_the_run_record_reads_back_with_its_inputs_outputs_and_costs(psf_run):
    _, result, (capture, sim), wall = psf_run
    run = _read_back(result.run, Run)
    assert run.recipe == "report.psf" and run.labflow_version == __version__
    assert run.inputs == (capture.id, sim.id) and run.outputs == (result.outputs[0].id,)
    assert run.config["crop_px"] == N and run.config["measured"] == capture.id
    assert 0 < run.wall_time_s <= wall  # seconds, within the call that made it
    assert run.started <= run.ended
    start = run.extra["memory_at_start_bytes"]  # None where /proc is absent
    assert run.peak_memory_bytes >= (start if start is not None else 1) > 0
    assert result.run.parents == (capture.id, sim.id)


def _table_inputs():
    """A small trained model, a 2 × 2 table and its designs, as the Table S2/S3 recipes hand them on."""
    torch.manual_seed(0)
    net = build_model("neural", f0=2, fi=2, n_blocks=1, r=2)
    trained = Trained(net, input_pitch=2e-6, output_pitch=1e-6, metrics={"val_rmse_nm": 12.5},
                      training={"epochs": 3, "loss": "mse"})
    setup = Setup(design_pitch=2e-6, simulation_pitch=250e-9, r=8, material=get_material("OrmoComp"),
                  wavelength=633e-9, distance=0.1)
    table = CrossTable(rows=["true", "neural"], columns=["conventional", "neural"],
                       psnr_db=[[21.5, 24.25], [20.0, 26.5]])
    designs = {c: torch.full((4, 4), 1e-7 * (i + 1)) for i, c in enumerate(table.columns)}
    seen = {c: torch.full((16, 16), 0.5) for c in table.columns}  # the far field on the target grid
    return trained, setup, TableResult(table, designs, seen, {"neural": trained})


def test_the_cross_table_records_read_back_with_their_pitches_and_psnr(store):
    trained, setup, result = _table_inputs()
    ctx = RunContext(store)
    truth = {"model": "physical", "sigma_m": 0.8e-6}
    model = _read_back(store.get(put_model(ctx, "neural", "neural", trained, truth)), LithoModel)
    assert model.input_pitch_m == (2e-6, 2e-6) and model.output_pitch_m == (1e-6, 1e-6)
    assert model.upsample_ratio == 2 and model.metrics == {"val_rmse_nm": 12.5}
    assert model.config == {"model": trained.model.config, "training": {"epochs": 3, "loss": "mse"}}
    assert model.extra == {"trained_on": "synthetic true process", "truth": truth}
    for k, w in model.weights().items():
        np.testing.assert_array_equal(w, trained.model.state_dict()[k].numpy())

    image, target_id = target_of(ctx, "", 16)
    target = _read_back(store.get(target_id), Target)
    assert target.description == "built-in frame target, 16×16 px"
    np.testing.assert_array_equal(target.intensity.read(), image)

    put_table(ctx, "s2", "table_s2", result, setup, image, [target_id], {"neural": model.id}, truth,
              {"steps": 80}, ["a note"])
    table = _read_back(store.get("cross_evaluation:s2"), CrossEvaluation)
    assert table.rows == ("true", "neural") and table.columns == ("conventional", "neural")
    assert table.psnr_db == ((21.5, 24.25), (20.0, 26.5))
    np.testing.assert_array_equal(table.array("psnr_db").read(), table.psnr_db)
    assert table.pitch_m == (2e-6, 2e-6) == table.height.info.pitch  # the design grid, metres
    assert table.simulation_pitch_m == 250e-9 and table.wavelengths_m == (633e-9,)
    assert table.material == setup.material.name and table.models == {"neural": model.id}
    assert table.truth == truth and table.settings == {"steps": 80}
    np.testing.assert_allclose(table.height.read()[1], 2e-7, rtol=1e-6)
    assert table.description == "Table S2: PSNR (dB) of each design (column) under each model (row)"
    arrays = {n: Array(table.array(n).read(), table.array(n).units) for n in ("psnr_db", "target", "html")}
    store.put("cross_evaluation", "other-grid", table.to_metadata(),
              {**arrays, "height": Array(table.height.read(), "m", pitch=(1e-6, 1e-6))})
    with pytest.raises(IntegrityError, match=r"metadata pitch_m is \[2e-06, 2e-06\] m but array 'height' "
                                             r"has pitch \[1e-06, 1e-06\] m"):
        CrossEvaluation.from_record(store.get("cross_evaluation:other-grid"))
