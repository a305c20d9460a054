"""Seeded byte-flip fuzz of `handoff verify` over every file of a real exported package and its zip.

Each flip (XOR with a random non-zero byte at a random offset, seed fixed) must give a refusal in
one line (exit 1: the package does not write the layout; exit 2: it is not a package), or, where
the flip changes nothing the package promises (a zip's timestamp), the very verdict of the
unchanged package; never a traceback, a signal, a hang, nor "OK" for changed content. GDS and
OASIS are read in a child process, so a gdstk crash is a refusal too. A sample of 20 cases, and 4
behind a forged manifest, keeps the tests near 30 s on a free core; ``../shared/tools/fuzz-cli``
runs larger samples by hand.
"""

from __future__ import annotations

import random
import shutil

import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.store import Array, Store

SEED = 22
FLIPS = {".gds": 2, ".oas": 2, ".tif": 2, ".png": 2, ".bmp": 2, "manifest.json": 3, "preview.png": 3,
         ".zip": 4}


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    base = tmp_path_factory.mktemp("fuzz")
    store = Store.create(base / "labstore")
    gray = (np.add.outer(np.arange(21), np.arange(33)) % 17).astype(np.uint16)
    gray[:3] = 0  # a border of gray 0, which GDS/OASIS do not write
    store.put("layout", "ramp", {"pitch_m": [1e-6, 1e-6], "levels": 17, "polarity": "depth"},
              {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    args = [a for f in ("gds", "oasis", "tiff", "png", "bmp") for a in ("--format", f)]
    res = invoke("handoff", "export", "layout:ramp", *args, "--tile-mm", "0.01", "-o", base / "pkg", "--zip",
                 "--store", store.root)
    assert res.exit_code == 0, res.output
    return base, store.root


def _cases(base):
    rng = random.Random(SEED)
    files = sorted(p for p in (base / "pkg").iterdir()) + [base / "pkg.zip"]
    for path in files:
        key = path.name if path.name in FLIPS else path.suffix
        data = path.read_bytes()
        for _ in range(FLIPS[key]):
            at = rng.randrange(len(data))
            yield path, at, rng.randrange(1, 256)


@pytest.mark.slow
def test_every_byte_flip_is_refused_in_one_line_or_changes_nothing(made, tmp_path):
    base, root = made
    work = tmp_path / "case"
    baseline = {}
    for target in ("pkg", "pkg.zip"):
        res = invoke("handoff", "verify", base / target, "--store", root)
        assert res.exit_code == 0, res.output
        baseline[target] = res.stdout.replace(str(base), "<dir>")
    outcomes = []
    for path, at, xor in _cases(base):
        shutil.rmtree(work, ignore_errors=True)
        work.mkdir()
        is_zip = path.suffix == ".zip"
        if is_zip:
            shutil.copy(path, work / "pkg.zip")
            damaged = work / "pkg.zip"
        else:
            shutil.copytree(base / "pkg", work / "pkg")
            damaged = work / "pkg" / path.name
        data = bytearray(damaged.read_bytes())
        data[at] ^= xor
        damaged.write_bytes(bytes(data))
        res = invoke("handoff", "verify", work / ("pkg.zip" if is_zip else "pkg"), "--store", root)
        case = f"{path.name}@{at}^{xor}: exit {res.exit_code}: {res.output.strip()[:300]}"
        clean = res.exception is None or isinstance(res.exception, SystemExit)
        assert "Traceback" not in res.output and clean, f"{case}: {res.exception!r}"
        if res.exit_code == 0:
            assert is_zip and res.stdout.replace(str(work), "<dir>") == baseline["pkg.zip"], case
            outcomes.append("same")
        else:
            assert res.exit_code in (1, 2) and len(res.stderr.strip().splitlines()) == 1, case
            assert "OK" not in res.stderr, case
            outcomes.append("refused")
    assert len(outcomes) == sum(FLIPS.values()) and outcomes.count("refused") >= len(outcomes) - FLIPS[".zip"]


@pytest.mark.slow
def test_a_flipped_vector_file_behind_a_forged_manifest_is_refused_or_reads_the_same(made, tmp_path):
    """The attacker also rewrites the manifest's size and sha256 of the flipped file (and there is no
    store to hold the manifest's digest), so gdstk, in its child, must meet the damaged bytes."""
    import hashlib
    import json

    base, _ = made
    nowhere = tmp_path / "nowhere"
    res = invoke("handoff", "verify", base / "pkg", "--store", nowhere)
    assert res.exit_code == 0, res.output
    baseline = res.stdout.replace(str(base / "pkg"), "<pkg>")
    rng = random.Random(SEED + 1)
    for name in ("ramp.gds", "ramp.gds", "ramp.oas", "ramp.oas"):
        work = tmp_path / "case" / "pkg"
        shutil.rmtree(work.parent, ignore_errors=True)
        shutil.copytree(base / "pkg", work)
        data = bytearray((work / name).read_bytes())
        at = rng.randrange(len(data))
        data[at] ^= rng.randrange(1, 256)
        (work / name).write_bytes(bytes(data))
        m = json.loads((work / "manifest.json").read_text())
        entry = next(f for f in m["files"] if f["path"] == name)
        entry.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())
        (work / "manifest.json").write_text(json.dumps(m))
        res = invoke("handoff", "verify", work, "--store", nowhere)
        case = f"{name}@{at}: exit {res.exit_code}: {res.output.strip()[:300]}"
        assert res.exception is None or isinstance(res.exception, SystemExit), f"{case}: {res.exception!r}"
        if res.exit_code == 0:
            assert res.stdout.replace(str(work), "<pkg>") == baseline, case
        else:
            assert res.exit_code == 1 and len(res.stderr.strip().splitlines()) == 1, case
