"""The step-wedge layout: patches, levels, gaps and registration crosses."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.litho.step_wedge import patch_table, step_wedge, wedge_from_table


def test_default_wedge_is_fig_s1():
    wedge = step_wedge()
    grays = wedge.grays
    assert wedge.image.dtype == np.uint16
    assert len(wedge.patches) == 49 and grays[0] == 1 and grays[-1] == 1023
    assert np.all(np.diff(grays) > 0)
    assert {(p.row, p.col) for p in wedge.patches} == {(r, c) for r in range(7) for c in range(7)}


def test_patches_are_uniform_and_everything_else_unexposed_but_the_crosses():
    wedge = step_wedge((3, 4), patch=20, gap=6, n_levels=128, levels=range(10, 130, 10))
    covered = np.zeros(wedge.image.shape, bool)
    for p in wedge.patches:
        y0, y1, x0, x1 = p.bbox
        assert (y1 - y0, x1 - x0) == (20, 20)
        assert np.all(wedge.image[y0:y1, x0:x1] == p.gray)
        covered[y0:y1, x0:x1] = True
    outside = wedge.image[~covered]
    assert set(np.unique(outside)) == {0, 127}  # unexposed reference and the crosses at L-1


def test_crosses_are_centred_on_the_reported_fiducials_and_clear_of_patches():
    wedge = step_wedge((2, 2), patch=30, gap=10, n_levels=256, levels=[1, 2, 3, 4], margin=40)
    cross = wedge.image == 255
    half = 40 // 2
    for cy, cx in wedge.fiducials:
        ys, xs = np.nonzero(cross[cy - half : cy + half, cx - half : cx + half])
        assert ys.size > 0
        assert (ys.mean() + cy - half, xs.mean() + cx - half) == pytest.approx((cy, cx), abs=1e-9)
    for p in wedge.patches:
        y0, y1, x0, x1 = p.bbox
        assert not cross[y0:y1, x0:x1].any()
    assert step_wedge((2, 2), levels=[1, 2, 3, 4], fiducials=False).fiducials == ()


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"levels": [1, 2, 3]}, "49 values"),
        ({"shape": (1, 2), "levels": [1, 1024]}, "0..1023"),
        ({"shape": (1, 2), "levels": [1, 2], "gap": 4, "fiducial_size": 20}, "enlarge the margin"),
        ({"shape": (7, 7), "n_levels": 20}, "cannot spread 49"),
    ],
)
def test_bad_wedges_are_refused_in_one_line(kwargs, words):
    with pytest.raises(InputError, match=words) as info:
        step_wedge(**kwargs)
    assert "\n" not in str(info.value)


def test_patch_table_round_trips_through_wedge_from_table():
    wedge = step_wedge((3, 4), patch=20, gap=6, n_levels=128, levels=range(10, 130, 10))
    table = json.loads(json.dumps(patch_table(wedge)))  # as stored in a record's metadata
    extra = {"patches": table, "fiducials": [list(f) for f in wedge.fiducials]}
    rebuilt = wedge_from_table(wedge.image, extra, 128, "layout:w@1")
    assert rebuilt.patches == wedge.patches and rebuilt.fiducials == wedge.fiducials
    assert rebuilt.n_levels == 128 and rebuilt.image is wedge.image


@pytest.mark.parametrize("edit, message", [
    (lambda t: t.clear(), r"^layout:w@1 has no step-wedge patch table \(extra.patches\)"),
    (lambda t: t[3].pop(), r"^layout:w@1: step-wedge patch table row 3 is \[.*\], not 7 integers"),
    (lambda t: t[2].__setitem__(2, 11), r"^layout:w@1: patch \(1, 0\) box y .* does not hold gray 11"),
    (lambda t: t[0].__setitem__(3, -2), r"^layout:w@1: patch \(0, 0\) box y -2\.\."),
])
def test_a_bad_patch_table_is_refused_in_one_line(edit, message):
    wedge = step_wedge((2, 2), patch=16, gap=8, levels=[1, 2, 3, 4])
    table = patch_table(wedge)
    edit(table)
    with pytest.raises(InputError, match=message) as info:
        wedge_from_table(wedge.image, {"patches": table}, 1024, "layout:w@1")
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("shape, patch, gap, margin", [((7, 7), 64, 32, None), ((3, 4), 20, 6, None),
                                                        ((1, 5), 9, 0, 4), ((2, 1), 12, 3, 10)])
def test_the_wedge_shape_is_the_drawn_image_and_its_memory_holds_it_twice(shape, patch, gap, margin):
    """n patches with n − 1 gaps between them and a margin each side, per axis; the estimate holds the
    drawn uint16 image twice (as drawn and as stored) and its patch table."""
    from labflow.litho.step_wedge import wedge_memory_bytes, wedge_shape

    wedge = step_wedge(shape, patch, gap, n_levels=64, margin=margin, fiducials=False)
    m = 2 * gap if margin is None else margin
    assert wedge_shape(shape, patch, gap, margin) == wedge.image.shape == (
        2 * m + shape[0] * patch + (shape[0] - 1) * gap, 2 * m + shape[1] * patch + (shape[1] - 1) * gap)
    if margin is None:
        assert wedge_memory_bytes(shape, patch, gap) == 2 * wedge.image.nbytes + 256 * len(wedge.patches)
    assert wedge_shape((7, 7), 64, 32) == (768, 768)  # Fig. S1: 7 x 64 + 6 x 32 + 2 x 64
