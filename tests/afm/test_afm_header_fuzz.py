"""Single-byte changes of the header of every real AFM file: each is refused (InputError), reads
the same numbers, or changes only what the changed field is free to say. Never another exception.

For every format the header is laid out from its own specification (lines and keys, TIFF tags,
Igor's section sizes, the Gwyddion serialisation) and each field gets the set of read-back
attributes it may change: ``FREE[format][field]``. A field not listed there is structural (a
size, offset, count, type code, key name or section marker): a change of it must be refused or
leave every number as it was. ``metadata`` (the vendor header kept verbatim) may always change.

Every byte of every declared size, offset and count field is changed to two other values
(``^0x01`` and ``^0x80``); long free text (notes, unused header lines, tag values the reader
ignores) is sampled deterministically with one value. The statistics per file are printed
(``pytest -s``).
"""

from __future__ import annotations

import re
import struct
from collections import Counter
from collections.abc import Iterator

import numpy as np
import pytest

from labflow.errors import InputError
from labflow.io.afm import AfmFile, read_afm_bytes
from labflow.io.afm.park import _FIELDS as PARK_FIELDS
from labflow.io.afm.park import _V2_FIELDS as PARK_V2_FIELDS

UM = 1e-6
SCALE = frozenset({"affine", "z_unit"})  # a value unit or factor: z = a·z + b, or another unit
NAME = frozenset({"name", "quantity", "direction"})  # the quantity and direction follow the name

# Per format: header field -> read-back attributes a change in it may alter (besides metadata).
FREE: dict[str, dict[str, frozenset[str]]] = {
    "nanoscope": {"scan size": frozenset({"pitch"}), "@2:z scale": SCALE, "@sens.": SCALE,
                  "@2:image data": NAME, "line direction": frozenset({"direction"})},
    "nid": {"Dim0Range": frozenset({"pitch"}), "Dim1Range": frozenset({"pitch"}),
            "Dim0Unit": frozenset({"pitch"}), "Dim2Min": SCALE, "Dim2Range": SCALE,
            "Dim2Unit": SCALE, "Dim2Name": NAME, "Name": NAME},
    "gsf": {"XReal": frozenset({"pitch", "origin"}), "YReal": frozenset({"pitch", "origin"}),
            "XYUnits": frozenset({"pitch", "origin"}), "XOffset": frozenset({"origin"}),
            "YOffset": frozenset({"origin"}), "ZUnits": SCALE, "Title": NAME},
    "gwyddion-ascii": {"Width": frozenset({"pitch"}), "Height": frozenset({"pitch"}),
                       "Value units": SCALE | {"quantity"}, "Channel": NAME},
    "ibw": {"note": frozenset({"pitch_convention"}), "data units": SCALE,
            "dimension units": frozenset({"pitch", "origin"}), "labels": NAME | SCALE},
    "park-tiff": {"source_name": NAME, "width_um": frozenset({"pitch"}),
                  "height_um": frozenset({"pitch"}), "x_offset_um": frozenset({"origin"}),
                  "y_offset_um": frozenset({"origin"}), "data_gain": SCALE, "data_scale": SCALE,
                  "data_offset": SCALE, "z_unit": SCALE, "forward": frozenset({"direction"})},
    "gwy": {"title": NAME, "unitstr": SCALE | {"pitch", "origin"}, "xreal": frozenset({"pitch", "origin"}),
            "yreal": frozenset({"pitch", "origin"}), "xoff": frozenset({"origin"}),
            "yoff": frozenset({"origin"})},
    "xyz": {},
}
NONE: frozenset[str] = frozenset()

# (offset, field, free attributes, number of values to try)
Position = tuple[int, str, frozenset, int]


def _lines(raw: bytes, start: int, stop: int) -> Iterator[tuple[int, bytes]]:
    """``(offset, line without its end)`` for each line of ``raw[start:stop]``."""
    pos = start
    for line in raw[start:stop].split(b"\n"):
        yield pos, line.rstrip(b"\r")
        pos += len(line) + 1


def _sample(k: int, every: int) -> bool:
    """A deterministic choice of one in ``every`` (multiplicative hash, not a pattern)."""
    return (k * 2654435761) % 2**32 % every == 0


def _line_positions(raw: bytes, start: int, stop: int, key_of, free: dict, structural,
                    every: int, stride: int = 3) -> list[Position]:
    """Positions in a text header: structural lines every byte of the value (two values) and
    two bytes of the key, free lines one byte in ``stride``, other lines one in ``every``."""
    out: list[Position] = []
    for k, (offset, line) in enumerate(_lines(raw, start, stop)):
        if not line:
            continue
        key, value_at = key_of(line)
        rule = next((f for name, f in free.items() if key is not None and key.startswith(name)),
                    None)
        if key is not None and structural(key, line):
            out += [(offset + i, key, NONE, 2) for i in range(value_at, len(line))]
            out += [(offset + i, key, NONE, 2) for i in (0, max(value_at - 2, 0))]
        elif rule is not None:
            out += [(offset + i, key, rule, 1) for i in range(k % stride, len(line), stride)]
        elif line and _sample(k, every):
            out.append((offset + (k * 7919) % len(line), key or "other", NONE, 1))
    return out


def nanoscope(raw: bytes) -> list[Position]:
    end = raw.find(b"\\*File list end")
    sizes = ("data offset", "data length", "bytes/pixel", "samps/line", "number of lines")

    def key_of(line: bytes) -> tuple[str | None, int]:
        if line.startswith(b"\\*"):
            return "*" + line[2:].decode("latin-1").lower(), 2
        key, sep, _ = line[1:].partition(b": ")
        return (key.decode("latin-1").strip().lower(), len(key) + 3) if sep else (None, 0)

    def structural(key: str, line: bytes) -> bool:
        return key in sizes or key in ("*ciao image list", "*file list")

    return _line_positions(raw, 0, end + 16, key_of, FREE["nanoscope"], structural, every=20,
                           stride=10)


def nid(raw: bytes) -> list[Position]:
    split = raw.find(b"#!")
    sizes = ("Points", "Lines", "SaveBits", "SaveSign", "SaveOrder", "SaveMode", "Count")

    def key_of(line: bytes) -> tuple[str | None, int]:
        if line.startswith(b"[DataSet-"):
            return "[section]", 0
        if line.startswith(b"["):
            return "[other section]", 0
        key, sep, _ = line.partition(b"=")
        key_text = re.sub(r"^Gr\d+-", "", key.decode("latin-1"))
        return (key_text, len(key) + 1) if sep else (None, 0)

    def structural(key: str, line: bytes) -> bool:
        return key in sizes or key == "[section]" or key.startswith("Ch")

    # [DataSet] and the first and last image sections in full; of the six between, the sizes
    first, last = raw.find(b"[DataSet-0:1]"), raw.find(b"[DataSet-1:7]")
    after = raw.find(b"\n[", last + 1)
    text = _line_positions(raw, 0, split, key_of, FREE["nid"], structural, every=16, stride=6)
    keep = [p for p in text if not first <= p[0] < last or p[1] in sizes[:3] or p[0] >= after]
    # the GrN-ChM references: one value each (their damage is refused by name, not by size)
    keep = [(o, f, r, 1 if f.startswith("Ch") else v) for o, f, r, v in keep]
    return keep + [(split + i, "#!", NONE, 2) for i in range(2)]


def gsf(raw: bytes) -> list[Position]:
    end = raw.find(b"\x00")

    def key_of(line: bytes) -> tuple[str | None, int]:
        key, sep, _ = line.partition(b"=")
        return (key.decode("latin-1").strip(), len(key) + 1) if sep else ("magic", 0)

    text = _line_positions(raw, 0, end, key_of, FREE["gsf"], lambda k, line: k not in FREE["gsf"],
                           every=1)
    return text + [(i, "padding", NONE, 2) for i in range(end, end + 4 - end % 4)]


def gwyddion_ascii(raw: bytes) -> list[Position]:
    stop = raw.rfind(b"\n#") + 1
    stop = raw.find(b"\n", stop) + 1

    def key_of(line: bytes) -> tuple[str | None, int]:
        key, sep, _ = line[1:].partition(b":")
        return (key.decode("utf-8", "replace").strip(), len(key) + 2) if sep else ("comment", 0)

    return _line_positions(raw, 0, stop, key_of, FREE["gwyddion-ascii"],
                           lambda k, line: k not in FREE["gwyddion-ascii"], every=1)


def xyz(raw: bytes) -> list[Position]:
    """The coordinate columns are the structure of an XYZ file: every byte before the z value."""
    out = []
    for offset, line in _lines(raw, 0, len(raw)):
        z_at = line.rstrip().rfind(b" ")
        out += [(offset + i, "x y", NONE, 2) for i in range(max(z_at + 1, 0))]
    return out


def ibw(raw: bytes) -> list[Position]:
    order = "<" if raw[:2] == b"\x05\x00" else ">"
    wfm, formula, note, data_units = struct.unpack_from(order + "4l", raw, 4)
    dim_units, labels = struct.unpack_from(order + "4l", raw, 20), struct.unpack_from(order + "4l", raw, 36)
    out: list[Position] = [(i, "binary/wave header", NONE, 2) for i in range(64 + 320)]
    pos = 64 + wfm
    regions = [("formula", formula, NONE, 1), ("note", note, FREE["ibw"]["note"], 3000),
               ("data units", data_units, FREE["ibw"]["data units"], 1),
               ("dimension units", sum(dim_units), FREE["ibw"]["dimension units"], 1),
               ("labels", sum(labels), FREE["ibw"]["labels"], 12)]
    for field, size, rule, every in regions:
        out += [(pos + i, field, rule, 1) for i in range(size) if every == 1 or _sample(i, every)]
        if field == "note":  # the note's FastScanSize line in full: it sets the convention
            at = raw.find(b"FastScanSize:", pos, pos + size)
            out += [(at + i, field, rule, 1) for i in range(0, 30, 3) if at >= 0]
        pos += size
    out += [(pos + i, "after the wave", NONE, 1) for i in range(len(raw) - pos)
            if _sample(i, 16000)]
    return out


def park_tiff(raw: bytes) -> list[Position]:
    import tifffile

    with tifffile.TiffFile(raw_io(raw)) as tif:
        page = tif.pages[0]
        ifd = (page.offset, page.offset + 2 + 12 * len(page.tags) + 4)
        values = {t.code: (t.valueoffset, t.valuebytecount) for t in page.tags.values()}
        page_codes = [t.code for t in page.tags.values()]
    out: list[Position] = [(i, "TIFF header", NONE, 2) for i in range(8)]
    park_entries = [ifd[0] + 2 + 12 * k for k, t in enumerate(page_codes) if t >= 50432]
    out += [(i, "IFD", NONE, 2 if any(e <= i < e + 12 for e in park_entries) else 1)
            for i in range(*ifd) if i < ifd[0] + 2 or any(e <= i < e + 12 for e in park_entries)
            or _sample(i, 6)]
    for code in (273, 279):  # strip offsets and byte counts
        start, size = values[code]
        out += [(start + i, f"tag {code}", NONE, 1) for i in range(size) if _sample(i, 8)]
    for code in (305, 306, 320):  # software, date, colour map: not read
        start, size = values[code]
        out += [(start + i, f"tag {code}", NONE, 1) for i in range(size) if _sample(i, 64)]
    start, size = values[50435]
    pos = start
    for field, code in PARK_FIELDS + PARK_V2_FIELDS:
        width = 2 * code if isinstance(code, int) else struct.calcsize(code)
        rule = FREE["park-tiff"].get(field, NONE)
        if rule:  # a free value: its top bytes and one in six of the rest
            picks = [i for i in range(width) if i >= width - 2 or _sample(pos + i, 6)]
        else:
            picks = list(range(width)) if field in ("nx", "ny", "image_type", "data_type") else \
                [i for i in range(width) if _sample(pos + i, 8)]
        out += [(pos + i, field, rule, 2 if field in ("nx", "ny", "data_type") else 1)
                for i in picks]
        pos += width
    out += [(i, "header tail", NONE, 1) for i in range(pos, start + size) if _sample(i, 8)]
    return out


def raw_io(raw: bytes):
    import io

    return io.BytesIO(raw)


def gwy(raw: bytes) -> list[Position]:
    """Walk the serialisation (the GWYP specification) and keep every structural byte."""
    out: list[Position] = []
    scalar = {b"b": 1, b"c": 1, b"i": 4, b"q": 8, b"d": 8}
    array = {b"C": 1, b"I": 4, b"Q": 8, b"D": 8}

    def cstring(pos: int) -> int:
        return raw.index(b"\x00", pos) + 1

    def obj(pos: int, path: str, in_meta: bool) -> int:
        name_end = cstring(pos)
        if not in_meta:
            out.extend((pos + i, f"{path} type name", NONE, 1) for i in range(name_end - pos - 1))
        (size,) = struct.unpack_from("<I", raw, name_end)
        out.extend((name_end + i, f"{path} size", NONE, 2) for i in range(4))
        pos, end = name_end + 4, name_end + 4 + size
        k = 0
        while pos < end:
            comp_end = cstring(pos)
            comp = raw[pos:comp_end - 1].decode("latin-1")
            code = raw[comp_end:comp_end + 1]
            meta = in_meta or comp.endswith("/meta")
            keep = not in_meta or _sample(k, 150)
            rule = FREE["gwy"].get("title" if comp.endswith("/title") else comp, NONE)
            if keep:
                out.extend((pos + i, f"{path}{comp} name", rule if comp.endswith("/title") else
                            NONE, 1) for i in range(0, comp_end - pos - 1, 2 if in_meta else 1))
                out.append((comp_end, f"{path}{comp} type", NONE, 2))
            pos = comp_end + 1
            if code in scalar:
                if keep:
                    out.extend((pos + i, f"{path}{comp}", rule, 1) for i in range(scalar[code])
                               if rule or code != b"d" or i >= 6)
                pos += scalar[code]
            elif code == b"s":
                stop = cstring(pos)
                if keep:
                    out.extend((pos + i, f"{path}{comp}", rule, 1) for i in range(stop - pos)
                               if stop - pos < 40 or _sample(i, 16))
                pos = stop
            elif code == b"o":
                pos = obj(pos, f"{path}{comp}/", meta)
            elif code in array or code in (b"S", b"O"):
                (count,) = struct.unpack_from("<I", raw, pos)
                out.extend((pos + i, f"{path}{comp} count", NONE, 2) for i in range(4))
                pos += 4
                if code in array:
                    pos += count * array[code]
                else:
                    for _ in range(count):
                        pos = cstring(pos) if code == b"S" else obj(pos, f"{path}{comp}[]/", meta)
            k += 1
        return end

    out.extend((i, "magic", NONE, 2) for i in range(4))
    obj(4, "", False)
    # channels between the first and the last: their sizes and counts, a quarter of the rest
    middle = re.compile(r"^/[12]/")
    return [p for p in out if not middle.match(p[1]) or p[1].endswith(("size", "count"))
            or _sample(p[0], 4)]


LAYOUT = {".di": nanoscope, ".nid": nid, ".gsf": gsf, ".ibw": ibw, ".tiff": park_tiff,
          ".gwy": gwy, "export": gwyddion_ascii, "xyz": xyz}
FILES = [  # file, layout, read_afm arguments
    ("di-3.di", ".di", {}), ("nid-1.nid", ".nid", {}), ("GwiddionReader_chip.gsf", ".gsf", {}),
    ("IgorIBWReader_P0089OP0027.ibw", ".ibw", {}),
    ("10x10-one_channel_without_name.ibw", ".ibw", {"pitch": (UM, UM)}),
    ("example_ps.tiff", ".tiff", {}), ("PTO_110_Virgin0001.gwy", ".gwy", {}),
    ("gwyfile_test.gwy", ".gwy", {"pitch": (UM, UM)}),
    ("gwyddion-export-english.txt", "export", {}), ("xyz-1.txt", "xyz", {"pitch": (UM, UM)}),
]


def _relation(a: np.ndarray, b: np.ndarray) -> str:
    """How ``b`` differs from ``a``: ``"affine"`` where b = k·a + c everywhere, else ``"data"``."""
    if a.shape != b.shape or not (np.isfinite(a).all() and np.isfinite(b).all()):
        return "data"
    design = np.c_[a.ravel(), np.ones(a.size)]
    fit, *_ = np.linalg.lstsq(design, b.ravel(), rcond=None)
    scale = max(np.abs(b).max(), 1e-300)
    return "affine" if np.abs(design @ fit - b.ravel()).max() <= 1e-9 * scale else "data"


def changes(before: AfmFile, after: AfmFile) -> set[str]:
    """The read-back attributes in which ``after`` differs from ``before``."""
    if len(after.channels) != len(before.channels):
        return {"channels"}
    out = set()
    for a, b in zip(before.channels, after.channels):
        out |= {attr for attr in ("name", "quantity", "direction", "z_unit", "pitch", "origin",
                                  "pitch_convention", "pitch_source")
                if getattr(a, attr) != getattr(b, attr)}
        if not np.array_equal(a.data, b.data, equal_nan=True):
            out.add(_relation(a.data, b.data))
    if after.instrument_metadata != before.instrument_metadata:
        out.add("metadata")
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name, layout, kwargs", FILES, ids=[f[0] for f in FILES])
def test_header_byte_changes(shared_data, name, layout, kwargs):
    raw = (shared_data / "afm" / name).read_bytes()
    before = read_afm_bytes(raw, name, **kwargs)
    positions = sorted(set(LAYOUT[layout](raw)))
    stats, bad = Counter(), []
    for offset, field, free, values in positions:
        for flip in (0x01, 0x80)[:values]:
            damaged = bytearray(raw)
            damaged[offset] ^= flip
            stats["tried"] += 1
            try:
                after = read_afm_bytes(bytes(damaged), name, **kwargs)
            except InputError as error:
                assert "\n" not in str(error) and name in str(error), str(error)
                stats["refused"] += 1
                continue
            except Exception as error:  # noqa: BLE001 - any other exception is the failure sought
                bad.append(f"byte {offset} ({field}) ^{flip:#04x}: {type(error).__name__}: {error}")
                continue
            changed = changes(before, after) - {"metadata"}
            if not changed:
                stats["identical"] += 1
            elif changed <= free:
                stats["free field"] += 1
            else:
                bad.append(f"byte {offset} ({field}) ^{flip:#04x} changed {sorted(changed)}, "
                           f"free there: {sorted(free) or 'nothing'}")
    print(f"\n{name}: {dict(stats)}")
    assert not bad, f"{len(bad)} of {stats['tried']} changes read wrongly:\n" + "\n".join(bad[:30])
