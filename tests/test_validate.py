"""One validation idiom: the coercer's rules, and the one pitch check used by every pitch."""

from __future__ import annotations

import json
import math
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.validate import (
    FRACTION,
    PITCH,
    OneOf,
    Range,
    check_fields,
    check_options,
    check_pitch,
    coerce,
    fill,
)

_R2 = np.add.outer(*(2 * [(np.arange(32) - 16.0) ** 2]))
SPOT = np.exp(-_R2 / 4) + 1e-3 * np.random.default_rng(0).random((32, 32))  # a point source's PSF
PITCH_RULE = "must be finite|a pitch must be positive, from 1 pm to 1 m"
BAD_PITCHES = [0.0, -1.0, math.inf, math.nan, float("1e400"), 2.0, 1e-13, -0.0]


@dataclass(frozen=True)
class Example:
    name: str
    size_px: int = 8
    offset: int = 0
    distance_m: float = 1e-3
    window_m: float = 0.0
    pitch_m: float = 1e-6
    share: Annotated[float, FRACTION] = 0.5
    mode: Literal["a", "b"] = "a"
    ratio: Literal[1, 2, 4] = 2
    shape: tuple[int, int] = (1, 1)
    lengths_m: tuple[float, ...] = ()
    limit: Annotated[float, Range(0, 10)] | None = None
    side: Annotated[int, OneOf((16, 32))] = 16

    def __post_init__(self) -> None:
        check_fields(self, "example")


def _fill(**values):
    return fill("recipe 'ex'", Example, {"name": "x"}, values)


def test_defaults_and_conversions():
    p = _fill(distance_m=1, ratio=4.0, shape=[2, 3], lengths_m=[1, 2e-6], limit=3, side=32.0, size_px=8.0)
    assert p.distance_m == 1.0 and isinstance(p.distance_m, float)
    assert p.ratio == 4 and type(p.ratio) is int  # 4.0 matches the literal 4, stored as 4
    assert p.shape == (2, 3) and p.lengths_m == (1.0, 2e-6) and p.limit == 3.0
    assert type(p.side) is int and type(p.size_px) is int  # whole floats become ints
    assert _fill(window_m=0.0, offset=0).window_m == 0.0  # a default of 0 lets 0 mean "not set"
    q = Example("x", size_px=np.int64(3), distance_m=np.float32(0.5))  # numpy scalars, from code
    assert type(q.size_px) is int and type(q.distance_m) is float and q.distance_m == 0.5


@pytest.mark.parametrize("values, message", [
    ({"sise_px": 3}, r"recipe 'ex' has no parameter 'sise_px'; did you mean 'size_px'\? allowed: name"),
    ({"colour": 3}, "has no parameter 'colour'; allowed: name, size_px, offset, distance_m"),
    ({"size_px": "8"}, r"parameter 'size_px' must be int; got '8' \(str\)"),
    ({"size_px": 2.5}, "parameter 'size_px' must be int; got 2.5"),
    ({"size_px": True}, "parameter 'size_px' must be int; got True"),
    ({"distance_m": False}, "parameter 'distance_m' must be float; got False"),
    ({"size_px": 0}, "parameter 'size_px' is 0; it must be at least 1"),
    ({"offset": -1}, "parameter 'offset' is -1; it must be at least 0"),
    ({"distance_m": 0.0}, "parameter 'distance_m' is 0.0 m; a length must be positive"),
    ({"window_m": -1e-3}, r"'window_m' is -0.001 m; a length must be zero \(not set\) or positive"),
    ({"distance_m": math.nan}, "parameter 'distance_m' is nan; it must be finite"),
    ({"pitch_m": 2.0}, "'pitch_m' is 2.0 m; a pitch must be positive, from 1 pm to 1 m"),
    ({"share": 1.0}, r"parameter 'share' is 1.0; it must be in \(0, 1\)"),
    ({"mode": "c"}, "parameter 'mode' is 'c'; allowed: 'a', 'b'"),
    ({"ratio": 3}, "parameter 'ratio' is 3; allowed: 1, 2, 4"),
    ({"ratio": True}, "parameter 'ratio' is True; allowed: 1, 2, 4"),  # True == 1, but not a ratio
    ({"shape": [1, 2, 3]}, "parameter 'shape' must be a list of 2; got 3"),
    ({"shape": 4}, "parameter 'shape' must be a list; got 4"),
    ({"lengths_m": [1e-6, -1e-6]}, r"parameter 'lengths_m'\[1\] is -1e-06 m; a length must be positive"),
    ({"limit": 11}, r"parameter 'limit' is 11.0; it must be in \[0, 10\]"),
    ({"side": 24}, "parameter 'side' is 24; allowed: 16, 32"),
])
def test_each_refusal_is_one_line_naming_the_key_and_the_rule(values, message):
    with pytest.raises(InputError, match=message) as info:
        _fill(**values)
    assert "\n" not in str(info.value)


def test_a_missing_value_is_named():
    with pytest.raises(InputError, match="recipe 'ex' needs parameter\\(s\\) name; add it"):
        fill("recipe 'ex'", Example, {}, ask="; add it")


def test_objects_built_in_python_are_checked_the_same_way():
    assert Example("x", distance_m=2).distance_m == 2.0
    with pytest.raises(InputError, match="example parameter 'mode' is 'z'; allowed: 'a', 'b'"):
        Example("x", mode="z")


def test_options_of_a_callable_follow_its_hints():
    def model(width: int = 4, gain: Annotated[float, Range(0, lo_open=True)] = 1.0, tag: str = "") -> None:
        """A stand-in constructor."""

    assert check_options("model 'm'", model, {"width": 2, "gain": 3}) == {"width": 2, "gain": 3.0}
    with pytest.raises(InputError, match="model 'm' has no option 'colour'; allowed: width, gain, tag"):
        check_options("model 'm'", model, {"colour": 1})
    with pytest.raises(InputError, match="option 'gain' is 0.0; it must be > 0"):
        check_options("model 'm'", model, {"gain": 0.0})


def test_range_words():
    assert Range(0, 1, hi_open=True).describe() == "in [0, 1)"
    assert Range(2).describe() == ">= 2" and Range(hi=5, hi_open=True).describe() == "< 5"
    assert PITCH.lo == 1e-12 and PITCH.hi == 1.0
    assert coerce("x", 1, Annotated[int, Range(1, 1, text="1 (a plane)")]) == 1
    with pytest.raises(InputError, match=r"^x is 2; it must be 1 \(a plane\)$"):
        coerce("x", 2, Annotated[int, Range(1, 1, text="1 (a plane)")])


@pytest.mark.parametrize("value", BAD_PITCHES)
def test_the_pitch_check_refuses_what_no_grid_can_be(value):
    with pytest.raises(InputError, match=rf"^--pitch is .*({PITCH_RULE})$"):
        check_pitch(value, "--pitch")


def test_the_pitch_check_passes_physical_pitches_and_refuses_non_numbers():
    assert check_pitch(1e-12) == (1e-12,) and check_pitch((100e-9, 1)) == (100e-9, 1.0)
    for bad in ([], ["1um"], (True, 1e-6)):
        with pytest.raises(InputError, match="must be one or two numbers"):
            check_pitch(bad, "pitch")
    with pytest.raises(InputError, match="; check the file header$"):
        check_pitch((0.0, 1e-6), "scan pitch", "check the file header")


def _sites():
    """Every place that takes a pitch, each as a callable of one pitch value (metres)."""
    from labflow.capture.psf import extract_psf
    from labflow.handoff.grid import pitch_nm
    from labflow.io.afm.dispatch import read_afm_bytes
    from labflow.io.afm.gsf_writer import write_gsf
    from labflow.io.afm.model import check_grid
    from labflow.litho.physical import GaussianBlur
    from labflow.litho.registry import build_model
    from labflow.optics.grid import Grid
    from labflow.recipes._runtime.params import build_params
    from labflow.recipes._runtime.registry import load_recipe

    def recipe(name, key, base=None):
        return lambda v: build_params(name, load_recipe(name).Params, base or {}, {key: v})

    def gsf(v):
        with tempfile.TemporaryDirectory() as folder:
            write_gsf(Path(folder) / "z.gsf", np.zeros((2, 2)), v)

    def manifest(v):
        from labflow.handoff.manifest import ORIENTATION, WRITTEN_LEVELS, parse_manifest

        files = [{"path": "a.tif", "format": "tiff", "bytes": 1, "sha256": "0" * 64},
                 {"path": "preview.png", "format": "preview", "bytes": 1, "sha256": "0" * 64}]
        parse_manifest(json.dumps({
            "format": "labflow-handoff", "format_version": 2, "created": "", "lineage": {},
            "layout": {"id": None, "ref": None, "dtype": "uint16", "sha256": "0" * 64},
            "pitch_m": [1e-6, v], "size_px": [4, 4], "origin_m": [0.0, 0.0], "bbox_m": None, "levels": 1024,
            "polarity": None, "writer": None, "orientation": ORIENTATION, "written_levels": WRITTEN_LEVELS[0],
            "level_table": [{"gray": 0, "pixels": 16}], "files": files, "zip": None}).encode(),
            "manifest.json")

    return {
        "optics Grid": lambda v: Grid((4, 4), (v, v)),
        "AFM file header": lambda v: check_grid(np.zeros((2, 2)), (1e-7, v), "scan.gsf XReal"),
        "AFM pitch from the caller":
            lambda v: read_afm_bytes(b"1 2\n3 4\n", "m.txt", pitch=(v, v), z_unit="m"),
        "handoff grid": pitch_nm,
        "GSF writer": gsf,
        "handoff manifest": manifest,
        "sensor pitch": lambda v: extract_psf(SPOT, v, size=8),
        "litho blur": lambda v: GaussianBlur(1e-6, v),
        "litho model option": lambda v: build_model("physical", pitch=v),
        "recipe layout.step-wedge": recipe("layout.step-wedge", "pitch_m"),
        "recipe layout.import": recipe("layout.import", "pitch_m", {"file": "x.png"}),
        "recipe afm.ingest": recipe("afm.ingest", "pitch_m", {"files": ["x"]}),
        "recipe design.hologram": recipe("design.hologram", "design_pitch_m", {"target": "x"}),
    }


@pytest.mark.parametrize("site", sorted(_sites()))
@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan, 2.0])
def test_every_pitch_goes_through_the_one_check(site, value):
    call = _sites()[site]
    arg = [value, value] if site == "recipe afm.ingest" else value
    with pytest.raises(InputError, match=PITCH_RULE) as info:
        call(arg)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("site", sorted(_sites()))
def test_every_pitch_site_takes_a_physical_pitch(site):
    _sites()[site]([1e-6, 1e-6] if site == "recipe afm.ingest" else 1e-6)  # so the refusals are the pitch's
