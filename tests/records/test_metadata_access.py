"""No code outside labflow/records indexes a record's metadata by a string: values pass as typed fields.

Checked on the syntax of every module: ``<x>.metadata["key"]``, ``metadata["key"]`` and
``<x>.metadata.get("key", ...)`` (also ``pop``/``setdefault``) with a literal key are findings.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PKG = ROOT / "labflow"
RECORDS = PKG / "records"


def _is_metadata(node: ast.AST) -> bool:
    return (isinstance(node, ast.Name) and node.id == "metadata") or (
        isinstance(node, ast.Attribute) and node.attr == "metadata")


def _is_text(node: ast.AST | None) -> bool:
    return isinstance(node, ast.Constant) and isinstance(node.value, str)


def metadata_findings(source: str, where: str) -> list[str]:
    """``where:line`` of each string-keyed metadata access in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Subscript) and _is_metadata(node.value) and _is_text(node.slice):
            found.append(f"{where}:{node.lineno}")
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
              and node.func.attr in ("get", "pop", "setdefault") and _is_metadata(node.func.value)
              and node.args and _is_text(node.args[0])):
            found.append(f"{where}:{node.lineno}")
    return found


def test_no_string_keyed_metadata_outside_the_records_package():
    offenders = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if RECORDS in path.parents:
            continue
        offenders += metadata_findings(path.read_text(), rel)
    assert not offenders, f"read these through labflow.records: {offenders}"


def test_the_rule_finds_each_form_and_nothing_else():
    planted = ("a = rec.metadata['pitch_m']\n"
               "b = metadata[\"levels\"]\n"
               "c = store.get(x).metadata.get('polarity', 'depth')\n"
               "d = w.metadata.setdefault('extra', {})\n"
               "e = rec.metadata[key]\n"              # a computed key: not this rule's business
               "f = meta['pitch_m']\n"                # another name
               "g = rec.metadata\n"
               "h = rec.arrays['gray'].pitch\n"
               "i = rec.metadata.get(key)\n")
    assert metadata_findings(planted, "m.py") == ["m.py:1", "m.py:2", "m.py:3", "m.py:4"]

