"""Every mistake is one line on stderr that names what the user typed, in the tool's own words."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store


def run(*args):
    return CliRunner().invoke(app, [str(a) for a in args], prog_name="labflow")


def one_line_error(result, code: int = 2) -> str:
    assert result.exit_code == code, result.output
    assert result.stderr.startswith("labflow: error: "), repr(result.stderr)  # no leading blank line
    assert result.stderr.count("\n") == 1 and "Traceback" not in result.output, repr(result.stderr)
    return result.stderr


@pytest.fixture()
def store(tmp_path):
    s = Store.create(tmp_path / "labstore")
    s.put("layout", "wedge",
          {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth", "level_height_m": 1e-9},
          {"gray": Array(np.full((8, 8), 100, np.uint16), "1", pitch=(1e-6, 1e-6))})
    return s


@pytest.mark.parametrize(("args", "says"), [
    (["log", "--bogus"], "no such option: --bogus; see `labflow log --help`"),
    (["--bogus"], "no such option: --bogus"),
    (["nosuch"], "no such command 'nosuch'"),
    (["show"], "missing argument"),
    (["litho", "train"], "missing option '--dataset'; see `labflow litho train --help`"),
    (["dataset", "build", "x", "--input-pitch", "1um", "--output-pitch", "1um", "--crop", "0"], "'--crop'"),
    (["dataset", "build", "x", "--input-pitch", "1um", "--output-pitch", "1um", "--crop", "abc"], "'--crop'"),
    (["layout", "step-wedge", "--levels", "1"], "'--levels'"),
])
def test_usage_errors_are_one_line(args, says):
    assert says in one_line_error(run(*args))


def test_a_bare_group_still_shows_its_help():
    result = run("afm")
    assert "ingest" in result.output and "labflow: error" not in result.output


def test_recipe_errors_have_no_blank_line_before_them(store, tmp_path):
    # the progress bar is drawn only on a terminal; on a pipe it left an empty line first
    error = one_line_error(run("afm", "ingest", tmp_path / "nothere.gsf", "--store", store.root))
    assert "nothere.gsf does not exist" in error


def test_messages_name_the_flag_typed(store, tmp_path):
    f = tmp_path / "scan.txt"
    f.write_text("1 2\n3 4\n")
    assert "--pitch '5'" in one_line_error(run("afm", "ingest", f, "--pitch", "5", "--store", store.root))
    assert "--pitch '100'" in one_line_error(
        run("layout", "step-wedge", "--pitch", "100", "--store", store.root))


def test_kind_mismatch_reads_as_english(store):
    error = one_line_error(run("afm", "level", "layout:wedge", "--store", store.root))
    assert "is a layout (layout:wedge@1), but this needs an afm_scan record" in error


def test_no_raw_errno_or_h5py_text(store, tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_text("not hdf5")
    error = one_line_error(run("import-bundle", bad, "--store", store.root))
    assert "bad.h5 is not an HDF5 file (file signature not found)" in error and "Unable to" not in error
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    error = one_line_error(run("init", "--store", blocker / "store"))
    assert error.endswith(": not a directory\n") and "Errno" not in error


def test_schema_patterns_are_said_in_words(store):
    from labflow.errors import SchemaError

    meta = {"pitch_m": [1e-6, 1e-6], "levels": 1024, "polarity": "depth", "level_height_m": 1e-9,
            "source": {"filename": "x.png", "sha256": "abc"}}
    with pytest.raises(SchemaError) as caught:
        store.put("layout", "w2", meta,
                  {"gray": Array(np.full((8, 8), 1, np.uint16), "1", pitch=(1e-6, 1e-6))})
    message = str(caught.value)
    assert "source.sha256" in message or "sha256" in message
    assert "'abc' must be 64 lower-case hex digits (a sha256)" in message and "^[" not in message
