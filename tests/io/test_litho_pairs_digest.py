"""The digest that names an imported folder of registered pairs (labflow.io.litho_pairs.folder_sha256)."""

from __future__ import annotations

import hashlib

from labflow.io.litho_pairs import folder_sha256


def test_a_folder_digest_names_its_exact_files(tmp_path):
    """The imported-folder digest follows every byte and name, and not the order files were written in."""
    for order in ("ab", "ba"):
        root = tmp_path / order
        (root / "mask").mkdir(parents=True)
        for name in order:
            (root / "mask" / f"{name}.tif").write_bytes(name.encode() * 3)
    assert folder_sha256(tmp_path / "ab") == folder_sha256(tmp_path / "ba")
    expected = hashlib.sha256(b"a.tif" + b"aaa" + b"b.tif" + b"bbb").hexdigest()
    assert folder_sha256(tmp_path / "ab") == expected
    (tmp_path / "ab" / "mask" / "b.tif").write_bytes(b"bbc")
    assert folder_sha256(tmp_path / "ab") != expected
