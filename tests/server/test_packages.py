"""Report records served as their pages; handoff packages downloaded as a zip with their manifest, every
file checked against the record (a pushed record may name any folder and path)."""

from __future__ import annotations

import hashlib
import io
import json
import time
import zipfile

import numpy as np

from labflow.report.html import Report
from labflow.server.packages import REPORT_POLICY
from labflow.store import Array, Store
from tests.server.conftest import lineage


def _emptied(folder, within_s: float = 10.0) -> bool:
    """Whether ``folder`` is empty, waiting up to ``within_s`` for the server's removal after the reply
    (the zip is unlinked by a task that runs once the response has been sent)."""
    end = time.monotonic() + within_s
    while list(folder.iterdir()) and time.monotonic() < end:
        time.sleep(0.05)
    return not list(folder.iterdir())


def put_report(store: Store, parent: str):
    """A report record whose page has a heading, a table and an image (a data: URI)."""
    page = Report("Step wedge: contrast")
    page.heading("Contrast")
    page.table(["level", "depth [nm]"], [[0, 0.0], [1023, 812.5]])
    page.image(np.linspace(0, 1, 64 * 48).reshape(48, 64), "the wedge as measured")
    html = np.frombuffer(page.html().encode("utf-8"), np.uint8)
    return store.put("report", "wedge-contrast", {
        "report_type": "imaging_design", "title": "Step wedge: contrast", "inputs": {"design": parent},
        "metrics": {"depth_max_m": 8.125e-7}, "warnings": []}, {"html": Array(html, "1")}, parents=[parent])


def put_handoff(store: Store, folder, parent: str, files: dict[str, bytes] | None = None, listed=None):
    """A package folder (a manifest and ``files``) and the handoff record listing it (``listed``: paths
    listed instead of the files' own)."""
    files = {"layout.gds": np.random.default_rng(3).bytes(300_000), "tiles/t0.png": b"\x89PNG..."} \
        if files is None else files
    folder.mkdir(parents=True, exist_ok=True)
    for rel, data in files.items():
        (folder / rel).parent.mkdir(parents=True, exist_ok=True)
        (folder / rel).write_bytes(data)
    manifest = json.dumps({"format": "labflow-handoff", "files": sorted(files)}).encode()
    (folder / "manifest.json").write_bytes(manifest)
    entries = [{"path": rel, "format": "gds" if rel.endswith(".gds") else "png", "bytes": len(data),
                "sha256": hashlib.sha256(data).hexdigest()} for rel, data in files.items()]
    for entry, rel in zip(entries, listed or []):
        entry["path"] = rel
    return store.put("handoff", "lens", {
        "package": str(folder), "zip": None, "layout_sha256": "a" * 64,
        "manifest_sha256": hashlib.sha256(manifest).hexdigest(), "files": entries,
        "verification": {"ok": True, "verdict": "every file matches the layout"}}, parents=[parent])


def test_a_report_record_is_served_as_its_page_in_a_sandbox(store, served, keys):
    a, lay, _ = lineage(store)
    rep = put_report(store, a.id)
    server = served(store)
    page = server.request("GET", f"/records/{rep.id}", keys["read"]).body.decode()
    assert f'href="/records/{rep.id}/page"' in page
    r = server.request("GET", f"/records/{rep.id}/page", keys["read"])
    assert r.status == 200 and r.body == rep.read("html").tobytes()
    assert r.headers["content-type"] == "text/html; charset=utf-8"
    assert r.headers["content-security-policy"] == REPORT_POLICY and REPORT_POLICY.startswith("sandbox ")
    r = server.request("GET", f"/records/{a.id}/page", keys["read"])
    assert r.status == 404 and "is not a report" in r.body.decode()
    assert "/page" not in server.request("GET", f"/records/{a.id}", keys["read"]).body.decode()


def test_a_handoff_package_downloads_whole_with_its_manifest(store, served, keys, tmp_path):
    a, lay, _ = lineage(store)
    folder = tmp_path / "lens-handoff"
    rec = put_handoff(store, folder, lay.id)
    server = served(store)
    page = server.request("GET", f"/records/{rec.id}", keys["read"]).body.decode()
    assert f'href="/records/{rec.id}/package"' in page and "its 2 file(s) and manifest" in page
    r = server.request("GET", f"/records/{rec.id}/package", keys["read"])
    assert r.status == 200 and r.headers["content-type"] == "application/zip"
    assert 'filename="handoff-lens-v1.zip"' in r.headers["content-disposition"]
    with zipfile.ZipFile(io.BytesIO(r.body)) as z:
        assert sorted(z.namelist()) == ["lens/layout.gds", "lens/manifest.json", "lens/tiles/t0.png"]
        for rel in ("layout.gds", "manifest.json", "tiles/t0.png"):
            assert z.read(f"lens/{rel}") == (folder / rel).read_bytes()
    r = server.request("GET", f"/records/{rec.id}/package/manifest.json", keys["read"])
    assert r.status == 200 and r.body == (folder / "manifest.json").read_bytes()
    assert _emptied(store.tmp_dir)  # the zip was served from tmp/ and removed


def test_a_changed_missing_or_escaping_package_file_is_never_sent(store, served, keys, tmp_path):
    a, lay, _ = lineage(store)
    server = served(store)
    (tmp_path / "secret.txt").write_text("outside the package")

    def refused(rec, status: int, words: str, route: str = "package") -> None:
        r = server.request("GET", f"/records/{rec.id}/{route}", keys["read"])
        assert r.status == status and words in r.body.decode(), (route, r.status, r.body[-300:])
        assert b"outside the package" not in r.body and b"PK\x03\x04" not in r.body
        assert not list(store.tmp_dir.iterdir())

    changed = put_handoff(store, tmp_path / "changed", lay.id)
    (tmp_path / "changed" / "layout.gds").write_bytes(b"\0" * 300_000)  # same size, other bytes
    refused(changed, 500, "is not the file the record lists")
    assert server.request("GET", f"/records/{changed.id}/package/manifest.json", keys["read"]).status == 200
    (tmp_path / "changed" / "manifest.json").write_text("{}")
    refused(changed, 500, "manifest.json in the package")
    refused(changed, 500, "the manifest of the package", "package/manifest.json")
    missing = put_handoff(store, tmp_path / "missing", lay.id)
    (tmp_path / "missing" / "tiles" / "t0.png").unlink()
    refused(missing, 404, "is not whole at")
    for n, rel in enumerate(["../secret.txt", "/etc/passwd", "a/../../secret.txt", "tiles\\..\\..\\x"]):
        escaping = put_handoff(store, tmp_path / f"escaping{n}", lay.id, listed=[rel])
        refused(escaping, 500, "outside its package")
    linked = put_handoff(store, tmp_path / "linked", lay.id, files={"layout.gds": b"outside the package"})
    (tmp_path / "linked" / "layout.gds").unlink()
    (tmp_path / "linked" / "layout.gds").symlink_to(tmp_path / "secret.txt")
    refused(linked, 500, "is a link")
    elsewhere = put_handoff(store, tmp_path / "made-elsewhere", lay.id, files={"layout.gds": b"GDS"})
    for path in (tmp_path / "made-elsewhere").rglob("*"):  # as if pushed from the machine that made it
        path.unlink()
    refused(elsewhere, 404, "is not whole at")
    refused(elsewhere, 404, "is not whole at", "package/manifest.json")
    refused(lay, 404, "is not a handoff record")
