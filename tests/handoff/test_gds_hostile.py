"""Hostile GDS/OASIS hierarchies and geometry: refused by name before anything is flattened or allocated.

A diamond hierarchy (each cell references the next twice) is summed in linear time; arrays count as
their columns x rows; undefined cells, self-crossing and zero-area polygons are refused on import; a
layout whose flattening or raster needs more memory than there is says its size and the memory.
"""

from __future__ import annotations

import gdstk
import numpy as np
import pytest
from typer.testing import CliRunner

from labflow.cli import app
from labflow.errors import InputError
from labflow.handoff.import_vector import rasterise_vector_file
from labflow.io.gds import CellCounts, hierarchy, read_vector
from labflow.store import Store


def _library(tmp_path, name: str, cells: list[gdstk.Cell], oasis: bool = False):
    lib = gdstk.Library(unit=1e-6, precision=1e-9)
    lib.add(*cells)
    path = tmp_path / f"{name}.{'oas' if oasis else 'gds'}"
    lib.write_oas(str(path)) if oasis else lib.write_gds(str(path))
    return path


def _diamond(levels: int) -> list[gdstk.Cell]:
    """Cell C0 references C1 twice, C1 references C2 twice, ...; the last holds one square."""
    cells = [gdstk.Cell(f"C{i}") for i in range(levels)]
    cells[-1].add(gdstk.rectangle((0, 0), (1, 1), layer=1))
    for parent, child in zip(cells, cells[1:]):
        parent.add(gdstk.Reference(child), gdstk.Reference(child))
    return cells


def _read(path, **kw):
    return rasterise_vector_file(path, 1e-6, 1024, (), False, **kw)


def test_a_diamond_hierarchy_is_summed_in_linear_time():
    cells = {f"C{i}": CellCounts(1, 4, ((f"C{i + 1}", 2),)) for i in range(200)}
    cells["C200"] = CellCounts(1, 4, ())
    h = hierarchy(cells, ["C0"], "x.gds")  # 2**200 paths: walking each would never end
    assert h.depth == 201 and h.references == 400 and h.undefined == []
    assert h.polygons == 2**201 - 1 and h.vertices == 4 * (2**201 - 1)
    assert h.peak_polygons == 2 * (2**200 - 1)  # one of C0's two references, all it holds


def test_a_reference_cycle_is_refused_by_name():
    with pytest.raises(InputError, match=r"x.gds: cell 'A' references itself \(through 'B'\)"):
        hierarchy({"A": CellCounts(1, 4, (("B", 1),)), "B": CellCounts(0, 0, (("A", 1),))}, [], "x.gds")


def test_a_7_kb_diamond_gds_is_refused_at_once_by_its_depth(tmp_path):
    path = _library(tmp_path, "diamond", _diamond(24))
    assert path.stat().st_size < 8000
    with pytest.raises(InputError, match=r"references are nested 23 deep; the DWL 66 allows at most 16"):
        _read(path)


def test_an_array_reference_counts_as_its_size_before_it_is_expanded(tmp_path):
    unit = gdstk.Cell("UNIT")
    unit.add(gdstk.rectangle((0, 0), (1, 1), layer=1))
    top = gdstk.Cell("TOP")
    top.add(gdstk.Reference(unit, columns=3000, rows=3000, spacing=(2, 2)))
    path = _library(tmp_path, "array", [unit, top])
    assert path.stat().st_size < 300
    with pytest.raises(InputError, match=r"2 cells and 9,000,000 references \(an array counted element by "
                                         r"element\) exceed the DWL 66 limit of 8,192"):
        read_vector(path)
    with pytest.raises(InputError, match=r"9,000,000 references"):
        _read(path)


def test_a_small_array_imports_element_by_element(tmp_path):
    unit = gdstk.Cell("UNIT")
    unit.add(gdstk.rectangle((0, 0), (1, 1), layer=3))
    top = gdstk.Cell("TOP")
    top.add(gdstk.Reference(unit, columns=4, rows=3, spacing=(2, 3)))
    vf = read_vector(_library(tmp_path, "array", [unit, top]))
    assert (vf.references, vf.polygons, vf.vertices) == (12, 12, 48)
    gray = _read(tmp_path / "array.gds")[0]
    expect = np.zeros((7, 7), int)
    expect[::3, ::2] = 3  # row 0 = top: squares at y = 6, 3, 0
    assert np.array_equal(gray, expect)


@pytest.mark.parametrize("oasis", [False, True])
def test_a_flattening_past_the_memory_budget_is_refused_with_its_size(tmp_path, oasis):
    path = _library(tmp_path, "deep", _diamond(17), oasis)  # 2**16 squares once flattened
    vf = read_vector(path)
    assert (vf.depth, vf.polygons) == (17, 2**16)
    with pytest.raises(InputError, match=r"holds 32,768 polygons \(131,072 vertices\) with every reference "
                                         r"and array expanded, about 0.0406 GB to flatten; this machine has "
                                         r"0.01 GB available"):
        read_vector(path, budget_bytes=10**7)
    with pytest.raises(InputError, match=r"its top cell holds 65,536 polygons"):
        _read(path, budget_bytes=6 * 10**7)


def test_an_undefined_cell_is_refused_by_name(tmp_path):
    top = gdstk.Cell("TOP")
    top.add(gdstk.rectangle((0, 0), (2, 2), layer=1), gdstk.Reference("GHOST", (5, 5)))
    path = _library(tmp_path, "ghost", [top])
    with pytest.raises(InputError, match=r"ghost.gds references cell 'GHOST', which it does not define"):
        _read(path)


SELF_CROSSING = [(0, 0), (2, 0), (2, 2), (1, 2), (1, -1), (0, -1)]  # its edge x = 1 crosses y = 0


@pytest.mark.parametrize("oasis", [False, True])
def test_a_self_crossing_polygon_is_refused_by_name(tmp_path, oasis):
    top = gdstk.Cell("TOP")
    top.add(gdstk.Polygon(SELF_CROSSING, layer=4))
    with pytest.raises(InputError, match=r"the polygon on layer 4/0 starting at \(0, 0\) µm crosses itself"):
        _read(_library(tmp_path, "cross", [top], oasis))


def test_a_zero_area_polygon_is_refused_and_never_widens_the_layout(tmp_path):
    top = gdstk.Cell("TOP")
    line = gdstk.Polygon([(2, 0), (9, 0), (9, 0), (2, 0)], layer=1)
    top.add(gdstk.rectangle((0, 0), (2, 2), layer=1), line)
    with pytest.raises(InputError, match=r"the polygon on layer 1/0 starting at \(2, 0\) µm encloses no "
                                         r"area"):
        _read(_library(tmp_path, "line", [top]))
    top = gdstk.Cell("TOP")  # a sliver that snapping to the grid collapses: it writes nothing
    top.add(gdstk.rectangle((0, 0), (2, 2), layer=1), gdstk.rectangle((2, 0.8), (9, 1.2), layer=1))
    gray = rasterise_vector_file(_library(tmp_path, "sliver", [top]), 1e-6, 1024, (), True)[0]
    assert np.array_equal(gray, np.ones((2, 2)))


def _far_apart(tmp_path, span_um: float):
    top = gdstk.Cell("TOP")
    top.add(gdstk.rectangle((0, 0), (1, 1), layer=1), gdstk.rectangle((span_um - 1, span_um - 1),
                                                                      (span_um, span_um), layer=1))
    return _library(tmp_path, "wide", [top])


def test_a_raster_past_the_memory_budget_is_refused_with_its_size_before_allocation(tmp_path):
    path = _far_apart(tmp_path, 30_000)  # a 30 mm x 30 mm layout at 1 µm
    with pytest.raises(InputError, match=r"wide.gds: the layout is 30,000 x 30,000 px at 1 µm \(57.6 GB to "
                                         r"rasterise\); this machine has 2 GB available; use a coarser "
                                         r"pitch"):
        _read(path, budget_bytes=2 * 10**9)
    assert _read(_far_apart(tmp_path, 3000), budget_bytes=2 * 10**9)[0].shape == (3000, 3000)


def test_layout_import_of_a_layout_no_machine_can_hold_says_so(tmp_path):
    store = Store.create(tmp_path / "labstore")
    path = _far_apart(tmp_path, 2e6)  # 2 m at 1 µm: 4e12 px
    out = CliRunner().invoke(app, ["layout", "import", str(path), "--pitch", "1um", "--store",
                                   str(store.root)])
    assert out.exit_code == 2, out.output
    line = out.output.strip()
    assert "\n" not in line and "damaged" not in line and "MemoryError" not in line
    assert "the layout is 2,000,000 x 2,000,000 px at 1 µm" in line and "GB available" in line
    assert store.catalog.query("1=1", ()) == []


def test_a_spike_that_doubles_back_along_an_edge_is_refused_and_never_widens_the_layout(tmp_path):
    # a 2 x 2 square whose first vertex moved along its bottom edge to x = 9: what one flipped XY byte
    # of a labflow export gave (the closing vertex keeps x = 0), a zero-width spike to x = 9
    top = gdstk.Cell("TOP")
    top.add(gdstk.Polygon([(9, 0), (2, 0), (2, 2), (0, 2), (0, 0)], layer=1))
    with pytest.raises(InputError, match=r"the polygon on layer 1/0 starting at \(9, 0\) µm crosses itself"):
        _read(_library(tmp_path, "spike", [top]))
