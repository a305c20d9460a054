"""Every output path of the CLI is checked before any work, and never replaces what labflow did not write.

Each command that writes a file outside the store (``report psf``/``report write -o``, ``design
table-s2``/``table-s3 -o``, ``afm register --overlay``, ``export-bundle -o``) is given a path it
cannot or must not write: the command exits 2 with one line, its recipe never runs, and the store's
records and files are as they were. Paths under a regular file are used for "cannot be written"
because they fail for root too (tests may run as root, where permissions are not enforced).
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.recipes._runtime import runner
from labflow.store import Array, Store
from tests.conftest import design_meta

ROOT = Path(__file__).resolve().parents[2]

COMMANDS = {
    "report psf": lambda out: ["report", "psf", "--measured", "psf_capture:spot", "--simulated",
                               "simulation:lens", "-o", out],
    "report write": lambda out: ["report", "write", "report:spot", "-o", out],
    "design table-s2": lambda out: ["design", "table-s2", ROOT / "recipes" / "hologram_table_s2_small.toml",
                                    "-o", out],
    "design table-s3": lambda out: ["design", "table-s3", ROOT / "recipes" / "hologram_table_s3_small.toml",
                                    "-o", out],
    "afm register --overlay": lambda out: ["afm", "register", "afm_scan:scan", "--layout", "layout:wedge",
                                           "--overlay", out],
    "export-bundle": lambda out: ["export-bundle", "design:kept", "-o", out],
}


@pytest.fixture()
def lab(tmp_path, monkeypatch):
    """A store with one record, a regular file to put impossible paths under, and no recipe able to run."""
    store = Store.create(tmp_path / "labstore")
    store.put("design", "kept", design_meta(), {"height": Array(np.zeros((4, 4)), "m")})
    (tmp_path / "plain-file").write_bytes(b"not a folder")

    def must_not_run(*args, **kwargs):
        raise AssertionError("the recipe ran although its output path was refused")

    monkeypatch.setattr(runner, "run_recipe", must_not_run)
    return tmp_path, store


def _snapshot(store: Store) -> tuple[list[str], list[tuple[str, int, int]]]:
    files = sorted((str(p.relative_to(store.root)), p.stat().st_size, p.stat().st_mtime_ns)
                   for p in store.root.rglob("*") if p.is_file())
    return [r.id for r in store.log()], files


def _bad_paths(tmp: Path, store: Store, name: str) -> dict[str, tuple[Path, str]]:
    return {"under a regular file": (tmp / "plain-file" / name, "is not a folder"),
            "in a missing folder": (tmp / "no-such-dir" / name, "does not exist"),
            "a folder": (tmp, "is a folder"),
            "the store itself": (store.root, "is a folder"),
            "inside the store": (store.root / name, "inside the store")}


@pytest.mark.parametrize("command", list(COMMANDS))
@pytest.mark.parametrize("case", ["under a regular file", "in a missing folder", "a folder",
                                  "the store itself", "inside the store"])
def test_an_output_that_cannot_be_written_is_refused_before_any_work(lab, command, case):
    tmp, store = lab
    name = "b.h5" if command == "export-bundle" else "overlay.png" if "overlay" in command else "r.html"
    out, message = _bad_paths(tmp, store, name)[case]
    before = _snapshot(store)
    result = CliRunner().invoke(app, [*map(str, COMMANDS[command](out)), "--store", str(store.root)])
    assert result.exit_code == 2, result.output
    assert result.output.strip().count("\n") == 0 and "Traceback" not in result.output, result.output
    assert message in result.output, result.output
    assert _snapshot(store) == before
    assert not list(tmp.glob("**/.*.part"))


@pytest.mark.parametrize("command", ["report psf", "report write", "design table-s2",
                                     "afm register --overlay"])
def test_an_existing_file_labflow_did_not_write_is_never_replaced(lab, command):
    tmp, store = lab
    name = "overlay.png" if "overlay" in command else "r.html"
    out = tmp / name
    out.write_bytes(b"a user's notes")
    result = CliRunner().invoke(app, [*map(str, COMMANDS[command](out)), "--store", str(store.root)])
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0, result.output
    assert "exists and is not" in result.output
    assert out.read_bytes() == b"a user's notes"


def test_a_reports_metrics_json_beside_the_page_is_protected_too(lab):
    tmp, store = lab
    (tmp / "r.json").write_text('{"my": "data"}')
    result = CliRunner().invoke(app, [*map(str, COMMANDS["report psf"](tmp / "r.html")),
                                      "--store", str(store.root)])
    assert result.exit_code == 2, result.output
    assert "r.json exists and is not a labflow report's metrics JSON" in result.output
    assert (tmp / "r.json").read_text() == '{"my": "data"}'


def test_a_symbolic_link_as_output_is_refused(lab):
    tmp, store = lab
    (tmp / "link.html").symlink_to(store.root / "labflow-store.json")
    result = CliRunner().invoke(app, [*map(str, COMMANDS["report write"](tmp / "link.html")),
                                      "--store", str(store.root)])
    assert result.exit_code == 2 and "symbolic link" in result.output


def _export(store: Store, out: Path, *extra: str):
    return CliRunner().invoke(app, ["export-bundle", "design:kept", "-o", str(out), *extra,
                                    "--store", str(store.root)])


def test_export_bundle_force_replaces_only_a_labflow_bundle(lab):
    tmp, store = lab
    user = tmp / "data.h5"
    with h5py.File(user, "w") as f:  # an HDF5 file, but not a bundle
        f["x"] = np.arange(3)
    before = user.read_bytes()
    result = _export(store, user, "--force")
    assert result.exit_code == 2 and "is not a labflow bundle" in result.output, result.output
    assert user.read_bytes() == before
    bundle = tmp / "b.h5"
    assert _export(store, bundle).exit_code == 0
    refused = _export(store, bundle)
    assert refused.exit_code == 2 and "add --force" in refused.output
    assert _export(store, bundle, "--force").exit_code == 0
    with h5py.File(bundle, "r") as f:
        assert f.attrs["format"] == "labflow-bundle"


@pytest.mark.parametrize("target", ["store", "catalog file", "folder of user files"])
def test_export_bundle_force_never_touches_the_store_or_a_folder(lab, target):
    tmp, store = lab
    (tmp / "mine").mkdir()
    (tmp / "mine" / "thesis.txt").write_text("keep")
    out = {"store": store.root, "catalog file": store.root / "labflow-store.json",
           "folder of user files": tmp / "mine"}[target]
    before = _snapshot(store)
    result = _export(store, out, "--force")
    assert result.exit_code == 2 and result.output.strip().count("\n") == 0, result.output
    assert _snapshot(store) == before and (tmp / "mine" / "thesis.txt").read_text() == "keep"
