"""What show, lineage and verify say: a recipe-made record is not "raw input"; verify's stderr is empty."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store


def test_recipe_made_records_are_not_raw_input_and_verify_writes_no_blank_line(tmp_path):
    store = Store.create(tmp_path / "labstore")
    where = ["--store", str(store.root)]
    made = CliRunner().invoke(app, ["run", "recipes/fresnel_lens.toml", "--set", "diameter_m=1e-4", *where])
    assert made.exit_code == 0, made.output
    source = {"filename": "ring.png", "sha256": "0" * 64, "format": "png"}
    store.put("target", "ring", {"description": "a ring", "source": source},
              {"intensity": Array(np.ones((4, 4), np.float32), "1")})
    lineage = CliRunner().invoke(app, ["lineage", "design:fresnel-lens-f10", *where])
    assert "[made by a recipe from no inputs]" in lineage.stdout and "raw input" not in lineage.stdout
    show = CliRunner().invoke(app, ["show", "design:fresnel-lens-f10", *where])
    assert "parents: none (made by a recipe from no inputs)" in show.stdout
    assert "[raw input]" in CliRunner().invoke(app, ["lineage", "target:ring", *where]).stdout
    assert "none (raw input)" in CliRunner().invoke(app, ["show", "target:ring", *where]).stdout
    verify = CliRunner().invoke(app, ["verify", *where])
    assert verify.exit_code == 0 and verify.stderr == "" and "checked 3 record(s), 0 damaged" in verify.stdout


def _ring_versions(store: Store, count: int) -> None:
    source = {"filename": "ring.png", "sha256": "0" * 64, "format": "png"}
    for value in np.linspace(1.0, 0.5, count):
        store.put("target", "ring", {"description": "a ring", "source": source},
                  {"intensity": Array(np.full((4, 4), value, np.float32), "1")})


def test_show_of_a_version_past_the_latest_names_the_latest_in_one_line(tmp_path):
    store = Store.create(tmp_path / "labstore")
    _ring_versions(store, 2)
    out = CliRunner().invoke(app, ["show", "target:ring@99", "--store", str(store.root)])
    assert out.exit_code == 2 and out.stdout == "", out.output
    assert out.stderr.count("\n") == 1 and "the latest version is target:ring@2" in out.stderr, out.stderr


def test_verify_of_a_sound_store_writes_nothing_on_stderr(tmp_path):
    store = Store.create(tmp_path / "labstore")
    _ring_versions(store, 1)
    out = CliRunner().invoke(app, ["verify", "--store", str(store.root)])
    assert out.exit_code == 0 and out.stderr == "", repr(out.stderr)
    assert "checked 1 record(s), 0 damaged" in out.stdout
