"""Vendor fields that a damaged or hand-edited file leaves without a value are read as absent."""

from __future__ import annotations

import gzip

import pytest

from labflow.io.afm import read_afm


def test_anasys_trace_retrace_tag_without_a_value_is_an_unknown_direction(shared_data, tmp_path):
    """A ``<Tag Name="TraceRetrace" />`` with no ``Value`` attribute made the reader crash with an
    AttributeError; now the map's direction is "unknown" and its heights read as before.

    The real document is cut to its first HeightMap ("Height 1", 144.669 nm at the top left, a
    PrimaryTrace) to keep the test fast."""
    raw = (shared_data / "afm-more" / "anasys-axz" / "PEA_BDA_film.axz").read_bytes()
    document = gzip.decompress(raw).decode("utf-16")
    first = document[:document.index("</HeightMap>") + len("</HeightMap>")] + "</HeightMaps></Document>"
    tag = '<Tag Name="TraceRetrace" Value="PrimaryTrace" />'
    assert first.count(tag) == 1
    for name, text, direction in (("as-written", first, "trace"),
                                  ("no-value", first.replace(tag, '<Tag Name="TraceRetrace" />'), "unknown")):
        path = tmp_path / f"{name}.axz"
        path.write_bytes(gzip.compress(text.encode("utf-16")))
        (channel,) = read_afm(path).channels
        assert (channel.name, channel.direction) == ("Height 1", direction)
        assert channel.data[0, 0] == pytest.approx(144.66896057128906e-9, rel=1e-7)
