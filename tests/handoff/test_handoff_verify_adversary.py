"""`handoff verify` tried as an attacker would: forged manifests, extra, missing or replaced files, bad zips.

Every case must be refused in one line (exit 1 for a package that does not write the layout, 2 for
one that is not a package at all), never a traceback, never "OK". Each forgery keeps the manifest's
own checksums consistent (the attacker rewrites them), so only the checks against the layout
record, the store's handoff record and the files themselves can catch it.
"""

from __future__ import annotations

import hashlib
import io
import json
import shutil
import struct
import warnings
import zipfile

import numpy as np
import pytest
import tifffile
from typer.testing import CliRunner

from labflow.cli import app
from labflow.handoff import verify as verify_mod
from labflow.handoff.verify import verify_package
from labflow.store import Array, Store
from labflow.store.hashing import array_digest


def invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args])


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """A store with layout:ramp and its exported package (gds, tiff, png) with a zip, made once."""
    base = tmp_path_factory.mktemp("adversary")
    store = Store.create(base / "labstore")
    gray = (np.add.outer(np.arange(21), np.arange(33)) % 17).astype(np.uint16)
    store.put("layout", "ramp", {"pitch_m": [1e-6, 1e-6], "levels": 17, "polarity": "depth"},
              {"gray": Array(gray, "1", pitch=(1e-6, 1e-6))})
    res = invoke("handoff", "export", "layout:ramp", "--format", "gds", "--format", "tiff", "--format", "png",
                 "-o", base / "pkg", "--zip", "--store", store.root)
    assert res.exit_code == 0, res.output
    return base, store.root, gray


@pytest.fixture()
def pkg(made, tmp_path):
    """A fresh copy of the package folder to tamper with (its zip stays behind); the store is shared."""
    base, root, gray = made
    shutil.copytree(base / "pkg", tmp_path / "pkg")
    return tmp_path / "pkg", root, gray


def _manifest(folder):
    return json.loads((folder / "manifest.json").read_text())


def _write_manifest(folder, m):
    (folder / "manifest.json").write_text(json.dumps(m, indent=2))


def _relist(folder, m, name):
    """The attacker's step: the manifest's size and sha256 of ``name`` made to match the file."""
    entry = next(f for f in m["files"] if f["path"] == name)
    data = (folder / name).read_bytes()
    entry.update(bytes=len(data), sha256=hashlib.sha256(data).hexdigest())


def _refused(res, code=1, *words):
    lines = res.stderr.strip().splitlines()
    assert res.exit_code in ((1, 2) if code is None else (code,)), res.output
    assert len(lines) == 1 and "Traceback" not in res.output and "OK" not in res.output, res.output
    for w in words:
        assert w in res.stderr, res.stderr
    return lines[0]


@pytest.mark.parametrize("field,value", [("pitch_m", [2e-6, 2e-6]), ("levels", 18), ("polarity", "height"),
                                         ("writer", "DWL 66+ #2"), ("size_px", [33, 21])])
def test_a_manifest_value_the_writer_uses_is_checked_against_the_layout_record(pkg, field, value):
    folder, root, _ = pkg
    m = _manifest(folder)
    m[field] = value
    _write_manifest(folder, m)
    _refused(invoke("handoff", "verify", folder, "--store", root), 1, f"manifest {field}", "layout record")


def test_an_origin_other_than_labflows_is_refused(pkg):
    folder, root, _ = pkg
    m = _manifest(folder)
    m["origin_m"] = [1e-3, 0.0]
    _write_manifest(folder, m)
    _refused(invoke("handoff", "verify", folder, "--store", root), 2, "origin_m")


def test_the_manifest_must_be_the_one_the_stores_handoff_record_keeps(pkg):
    folder, root, _ = pkg
    m = _manifest(folder)
    m["created"] = "2020-01-01T00:00:00+00:00"  # a free field: only the record's digest can tell
    _write_manifest(folder, m)
    line = _refused(invoke("handoff", "verify", folder, "--store", root), 1, "handoff record")
    assert "changed after export" in line
    ok = invoke("handoff", "verify", folder, "--store", folder.parent / "nowhere")  # no store: stated
    assert ok.exit_code == 0 and "manifest hash only: no store at" in ok.stdout


@pytest.mark.parametrize("files", [[], [1, "x"], "all"])
def test_an_empty_or_malformed_file_list_is_refused(pkg, files):
    folder, root, _ = pkg
    m = _manifest(folder)
    m["files"] = files
    _write_manifest(folder, m)
    _refused(invoke("handoff", "verify", folder, "--store", root), 2, "files")


def test_unlisted_dropped_and_missing_files_are_refused(pkg):
    folder, root, _ = pkg
    (folder / "notes.gds").write_bytes(b"not listed")
    _refused(invoke("handoff", "verify", folder, "--store", root), 1, "notes.gds", "does not list")
    (folder / "notes.gds").unlink()
    m = _manifest(folder)
    m["files"] = [f for f in m["files"] if f["format"] != "tiff"]  # dropped from the list, file kept
    _write_manifest(folder, m)
    _refused(invoke("handoff", "verify", folder, "--store", root), 1, ".tif", "does not list")
    (folder / "ramp.tif").unlink()
    (folder / next(f["path"] for f in m["files"] if f["format"] == "png")).unlink()  # listed, not there
    _refused(invoke("handoff", "verify", folder, "--store", root), 1, ".png", "missing")


@pytest.mark.parametrize("how", ["deleted", "replaced"])
def test_the_preview_is_a_listed_file_checked_pixel_by_pixel(pkg, how):
    folder, root, _ = pkg
    m = _manifest(folder)
    if how == "deleted":
        (folder / "preview.png").unlink()
        words = ("preview.png", "missing")
    else:
        from labflow.io.bitmap import write_png

        write_png(folder / "preview.png", (21, 33), [np.zeros((21, 33), np.uint8)], bits=8)
        _relist(folder, m, "preview.png")
        _write_manifest(folder, m)
        words = ("preview.png", "pixel (row")
    _refused(invoke("handoff", "verify", folder, "--store", folder.parent / "nowhere"), 1, *words)


def test_a_second_tiff_page_is_refused(pkg):
    folder, root, gray = pkg
    m = _manifest(folder)
    name = next(f["path"] for f in m["files"] if f["format"] == "tiff")
    tifffile.imwrite(folder / name, np.stack([gray, gray + 1]), photometric="minisblack")  # two pages
    _relist(folder, m, name)
    _write_manifest(folder, m)
    _refused(invoke("handoff", "verify", folder, "--store", folder.parent / "nowhere"), 1, "2 TIFF pages")


def _forge_pixels(folder, gray, m):
    """Every file rewritten with one changed pixel and the manifest's hashes made to match."""
    from labflow.handoff.package import preview_of
    from labflow.io.bitmap import write_png

    bad = gray.copy()
    bad[4, 7] = (bad[4, 7] + 1) % 17
    for f in list(m["files"]):
        if f["format"] == "tiff":
            tifffile.imwrite(folder / f["path"], bad)
        elif f["format"] == "png":
            write_png(folder / f["path"], bad.shape, [bad])
        elif f["format"] == "preview":
            write_png(folder / f["path"], (21, 33), [preview_of(bad, 17)], bits=8)
        else:
            (folder / f["path"]).unlink()
            m["files"].remove(f)
            continue
        _relist(folder, m, f["path"])
    m["layout"]["sha256"] = array_digest(bad)
    for row in m["level_table"]:
        row.pop("layer", None), row.pop("datatype", None), row.pop("polygons", None)
        row["pixels"] = int((bad == row["gray"]).sum())
    m.pop("gds")
    return bad


def test_an_unknown_layout_id_never_claims_the_stores_layout(pkg):
    folder, root, gray = pkg
    m = _manifest(folder)
    _forge_pixels(folder, gray, m)
    m["layout"]["id"] = "f" * 64  # unknown to the store; the ref still names layout:ramp@1
    _write_manifest(folder, m)
    line = _refused(invoke("handoff", "verify", folder, "--store", root), 1, "layout:ramp@1")
    assert "pixel-identical" not in line and "not of this layout" in line
    m["layout"]["ref"] = "layout:elsewhere@3"  # a layout neither id nor ref of which the store knows
    _write_manifest(folder, m)
    res = invoke("handoff", "verify", folder, "--store", root)
    assert res.exit_code == 0, res.output
    assert "checked against the manifest hash only: layout id ffffffffffff is not in store" in res.stdout
    assert "pixel-identical to layout:ramp" not in res.stdout
    assert "pitch_m, polarity and writer are unchecked" in res.stdout


def test_a_known_layout_id_with_other_pixels_is_refused_at_the_pixel(pkg):
    folder, root, gray = pkg
    m = _manifest(folder)
    _forge_pixels(folder, gray, m)
    m["layout"]["sha256"] = array_digest(gray)  # claims the record's hash
    _write_manifest(folder, m)
    line = _refused(invoke("handoff", "verify", folder, "--store", root), 1)
    assert "pixel-identical" not in line
    rep = verify_package(folder)  # without the store the manifest's hash alone still refuses it
    assert not rep.ok and "differs from the manifest's layout hash" in rep.verdict


@pytest.mark.parametrize("doc", [
    {"dtype": "O"}, {"files": [1, "x"]}, {"lineage": "deep"}, {"size_px": [100_000, 100_000]},
    {"level_table": [{"gray": 1, "pixels": 2, "layer": 1}]}, {"levels": True}, {"format_version": 1},
])
def test_malformed_manifests_are_refused_in_one_line(pkg, doc):
    folder, _, _ = pkg
    m = _manifest(folder)
    if "dtype" in doc:
        m["layout"]["dtype"] = doc["dtype"]
        text = json.dumps(m)
    elif doc.get("lineage") == "deep":
        deep = "[" * 200_000 + "]" * 200_000
        text = json.dumps(m).replace('"lineage": {', '"lineage": {"a": ' + deep + ", ", 1)
    else:
        m.update(doc)
        text = json.dumps(m)
    (folder / "manifest.json").write_text(text)
    res = invoke("handoff", "verify", folder, "--store", folder.parent / "nowhere")
    assert res.exit_code in (1, 2), res.output
    assert len(res.stderr.strip().splitlines()) == 1 and "Traceback" not in res.output, res.output


def test_huge_size_px_without_a_store_is_refused_before_any_allocation(pkg, monkeypatch):
    folder, _, _ = pkg
    m = _manifest(folder)
    m["size_px"] = [200_000, 200_000]  # 4e10 px: under the 2^36 sanity bound, far over memory
    _write_manifest(folder, m)
    monkeypatch.setattr(verify_mod, "_check_vector", lambda *a: pytest.fail("a file was read"))
    rep = verify_package(folder)
    assert not rep.ok and "GiB" in rep.verdict and "memory" in rep.verdict


def test_a_gds_that_crashes_gdstk_gives_a_refusal_line_not_a_signal(pkg):
    folder, _, _ = pkg
    m = _manifest(folder)
    name = next(f["path"] for f in m["files"] if f["format"] == "gds")
    data = bytearray((folder / name).read_bytes())
    at = data.find(bytes.fromhex("002c1003"))  # the first BOUNDARY's XY record header
    data[at + 2] = 0x1A  # an unknown record type there: gdstk 1.0 dereferences garbage (SIGSEGV)
    (folder / name).write_bytes(bytes(data))
    _relist(folder, m, name)
    _write_manifest(folder, m)
    line = _refused(invoke("handoff", "verify", folder, "--store", folder.parent / "nowhere"), 1)
    assert "crashed gdstk (signal SIG" in line and name in line


def _zip_bytes(members):
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of a duplicate name: the forgery wants one
        for name, data in members:
            z.writestr(name, data)
    return buf.getvalue()


def _members(zpath):
    with zipfile.ZipFile(zpath) as z:
        return [(n, z.read(n)) for n in z.namelist()]


def test_a_duplicate_zip_member_is_refused(made, pkg):
    folder, root, _ = pkg
    members = _members(made[0] / "pkg.zip")
    tif = next((n, d) for n, d in members if n.endswith(".tif"))
    forged = _zip_bytes([(tif[0], tif[1][:-1] + b"\0")] + members)  # a first copy that differs
    other = folder.parent / "other.zip"
    other.write_bytes(forged)
    _refused(invoke("handoff", "verify", other, "--store", root), 1, "twice")


def _declare_size(data: bytes, name: str, size: int) -> bytes:
    """The zip with ``name``'s uncompressed size (local header and central directory) set to ``size``."""
    out = bytearray(data)
    key = name.encode()
    for sig, off_size, off_name in ((b"PK\x03\x04", 22, 30), (b"PK\x01\x02", 24, 46)):
        at = 0
        while (at := out.find(sig, at)) >= 0:
            n = struct.unpack_from("<H", out, at + (26 if sig == b"PK\x03\x04" else 28))[0]
            if bytes(out[at + off_name:at + off_name + n]) == key:
                struct.pack_into("<I", out, at + off_size, size)
            at += 4
    return bytes(out)


@pytest.mark.parametrize("listed", [False, True])
def test_a_4_gib_zip_member_is_refused_without_being_extracted(made, pkg, monkeypatch, listed):
    folder, root, _ = pkg
    members = _members(made[0] / "pkg.zip")
    if listed:  # a listed file that declares 4 GiB
        name = next(n for n, _ in members if n.endswith(".tif"))
        data = _zip_bytes(members)
    else:  # an extra member of 4 GiB of zeros, stored as a small deflate stream
        name = "extra.bin"
        data = _zip_bytes(members + [(name, bytes(1 << 20))])
    zpath = folder.parent / "forged.zip"
    zpath.write_bytes(_declare_size(data, name, (4 << 30) - 2))
    opened = []
    real = zipfile.ZipFile.open
    monkeypatch.setattr(zipfile.ZipFile, "open", lambda self, n, *a, **k:
                        opened.append(getattr(n, "filename", n)) or real(self, n, *a, **k))
    rep = verify_package(zpath)
    assert not rep.ok and name in rep.verdict, rep.verdict
    assert "4294967294" in rep.verdict or "does not list" in rep.verdict
    assert name not in opened and opened == ["manifest.json"]


def test_a_zip_member_with_a_path_or_trailing_bytes_is_refused(made, pkg):
    folder, root, _ = pkg
    members = _members(made[0] / "pkg.zip")
    zpath = folder.parent / "forged.zip"
    zpath.write_bytes(_zip_bytes(members + [("../evil.txt", b"x")]))
    _refused(invoke("handoff", "verify", zpath, "--store", root), None, "plain file name")
    zpath.write_bytes((made[0] / "pkg.zip").read_bytes() + b"extra")
    _refused(invoke("handoff", "verify", zpath, "--store", root), None)


def test_a_folder_and_a_zip_of_different_exports_are_refused(made, tmp_path):
    base, root, _ = made
    for fmt, where in (("tiff", tmp_path / "a"), ("png", tmp_path / "b")):
        where.mkdir()
        res = invoke("handoff", "export", "layout:ramp", "--format", fmt, "-o", where / "pkg", "--zip",
                     "--store", root)
        assert res.exit_code == 0, res.output
    shutil.copy(tmp_path / "b" / "pkg.zip", tmp_path / "a" / "pkg.zip")  # the new zip beside the old folder
    for target in (tmp_path / "a" / "pkg", tmp_path / "a" / "pkg.zip"):
        _refused(invoke("handoff", "verify", target, "--store", root), 1, "manifest differs")
    shutil.copy(tmp_path / "b" / "pkg.zip", tmp_path / "a" / "copy.zip")  # a renamed copy stands alone
    assert invoke("handoff", "verify", tmp_path / "a" / "copy.zip", "--store", root).exit_code == 0


def test_a_png_chunk_crc_error_is_refused_and_worded_in_the_one_line(pkg, capfd):
    folder, _, _ = pkg
    m = _manifest(folder)
    name = next(f["path"] for f in m["files"] if f["format"] == "png")
    data = bytearray((folder / name).read_bytes())
    data[-1] ^= 0x01  # the IEND chunk's CRC: every pixel still decodes
    (folder / name).write_bytes(bytes(data))
    _relist(folder, m, name)
    _write_manifest(folder, m)
    rep = verify_package(folder)
    assert not rep.ok and "IEND: CRC error" in rep.verdict, rep.verdict
    assert "libpng" not in capfd.readouterr().err  # said in the verdict, not printed beside it
