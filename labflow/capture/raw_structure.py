"""The TIFF/DNG structure of a camera RAW file, walked and checked before LibRaw decodes it.

LibRaw decodes what a file declares and fills what it cannot decode with zeros, so a damaged tag
gives a plausible mosaic with exit 0. This module reads the structure itself and refuses, in one
line naming the tag:

- the container: byte order (``II``/``MM``), magic (42, or Olympus ``RO`` / Panasonic ``U``), the IFD
  chain and SubIFDs, with loops, out-of-file offsets, more than :data:`MAX_IFDS` IFDs or more than
  :data:`MAX_ENTRIES` entries in one IFD refused; every tag's out-of-line value must lie in the file,
  a tag must not repeat, and (DNG) the entries must be sorted by tag number as TIFF 6.0 requires, so a
  changed tag number shows;
- the image LibRaw decodes (a DNG's largest main image, NewSubFileType 0; another vendor's largest
  CFA image): width and height (2 to :data:`MAX_SIDE` px, at most :data:`MAX_PIXELS`), one sample per
  pixel, BitsPerSample 8 to 16 of unsigned integers, tile or strip tables of exactly the count the
  geometry needs, each block inside the file and overlapping neither another block nor the file's
  header, IFDs or tag values. An uncompressed block of a DNG holds exactly ``rows x ceil(columns x
  bits / 8)`` bytes (another vendor's: at least that, at most twice); a JPEG block (compression 7,
  lossless or DCT) starts with a SOI marker, its frame header (SOFn) declares the block's number of
  samples and (DNG) BitsPerSample as its precision, and it holds between one bit per 8x8 block (a DCT
  block's shortest code) and four bytes per sample (a Huffman code with its magnitude bits); a DNG's
  ActiveArea lies inside the image and its DefaultCrop inside the ActiveArea; a deflate block (8)
  at least 1/1032 of its raw size (deflate's largest ratio) and at most that size plus its block
  overhead; any other compression at most four times the raw size. The data of every other IFD
  (previews, masks) must lie inside the file;
- levels: WhiteLevel above every BlackLevel and not above the largest ``bits``-bit value (65535 where
  a LinearizationTable maps the samples); a LinearizationTable of 2 to 65536 SHORT values that never
  falls;
- colour: that image must be a CFA image (PhotometricInterpretation 32803) with CFARepeatPatternDim
  and a CFAPattern of matching length; a LinearRaw (34892, demosaiced) DNG and a plain TIFF are
  refused with their reason.

Vendor formats: a DNG gets every check above. A non-DNG TIFF-based RAW (NEF, ARW, PEF, SRW, ...)
gets the container checks, the CFA requirement and the checks of its largest CFA image, except Canon
CR2 (signature ``CR`` at byte 8), whose raw IFD keeps its pattern in the maker data: it gets the
container checks and every IFD's data inside the file. Olympus ORF and Panasonic RW2 (their own magic
numbers, vendor tags for the raw data) get the container checks only. Non-TIFF formats (CR3, RAF, ...)
are not walked here; :func:`labflow.capture.raw.check_mosaic` checks the decoded mosaic of them all.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

from labflow.errors import InputError

MAX_IFDS = 256
MAX_ENTRIES = 4096
MAX_SIDE = 100_000
MAX_PIXELS = 500_000_000  # 1 GB of uint16 mosaic

TYPE_SIZES = {1: 1, 2: 1, 3: 2, 4: 4, 5: 8, 6: 1, 7: 1, 8: 2, 9: 4, 10: 8, 11: 4, 12: 8, 13: 4,
              16: 8, 17: 8, 18: 8}
TAG_NAMES = {254: "NewSubFileType", 256: "ImageWidth", 257: "ImageLength", 258: "BitsPerSample",
             259: "Compression", 262: "PhotometricInterpretation", 271: "Make", 272: "Model",
             273: "StripOffsets", 277: "SamplesPerPixel", 278: "RowsPerStrip", 279: "StripByteCounts",
             284: "PlanarConfiguration", 322: "TileWidth", 323: "TileLength", 324: "TileOffsets",
             325: "TileByteCounts", 330: "SubIFDs", 339: "SampleFormat", 33421: "CFARepeatPatternDim",
             33422: "CFAPattern", 50706: "DNGVersion", 50708: "UniqueCameraModel",
             50712: "LinearizationTable", 50713: "BlackLevelRepeatDim", 50714: "BlackLevel",
             50717: "WhiteLevel"}
CFA, LINEAR_RAW = 32803, 34892
_INT_TYPES = (1, 3, 4, 6, 8, 9, 13, 16, 17)


@dataclass(frozen=True)
class Entry:
    """One IFD entry: tag, TIFF field type, count and the bytes of its value."""

    tag: int
    type: int
    count: int
    raw: bytes
    order: str  # struct byte-order prefix

    def values(self) -> tuple[float, ...]:
        """The value as numbers (integers, or rationals as floats)."""
        if self.type in (5, 10):
            code = "I" if self.type == 5 else "i"
            nums = struct.unpack(f"{self.order}{2 * self.count}{code}", self.raw)
            return tuple(n / d if d else math.nan for n, d in zip(nums[::2], nums[1::2]))
        code = {1: "B", 2: "B", 3: "H", 4: "I", 6: "b", 7: "B", 8: "h", 9: "i", 11: "f", 12: "d",
                13: "I", 16: "Q", 17: "q", 18: "Q"}[self.type]
        return struct.unpack(f"{self.order}{self.count}{code}", self.raw)

    def text(self) -> str:
        """An ASCII value without its trailing NULs."""
        return self.raw.split(b"\x00", 1)[0].decode("latin-1").strip()


@dataclass(frozen=True)
class Ifd:
    """One image file directory: where it is and its entries by tag."""

    where: str  # e.g. "IFD0", "IFD0/SubIFD1"
    offset: int
    entries: dict[int, Entry] = field(default_factory=dict)

    def get(self, tag: int, default: tuple[float, ...] | None = None) -> tuple[float, ...] | None:
        """The numbers of ``tag``, or ``default`` where it is absent."""
        e = self.entries.get(tag)
        return default if e is None else e.values()

    def one(self, tag: int, default: int | None = None) -> int | None:
        """The single integer value of ``tag``, or ``default`` where absent."""
        v = self.get(tag)
        return default if v is None else int(v[0])


@dataclass(frozen=True)
class Block:
    """A tile or strip of a checked image: its bytes in the file and its place in the image (px)."""

    offset: int
    count: int
    row: int
    column: int
    rows: int
    columns: int


@dataclass(frozen=True)
class RawLayout:
    """What the structure check learned of a TIFF-based RAW file.

    Attributes
    ----------
    camera
        Make and model (or UniqueCameraModel), ``""`` where absent.
    dng
        Whether IFD0 has a DNGVersion tag.
    width, height
        Size of the main CFA image, pixels (0 where the vendor format keeps it elsewhere).
    bits
        Its BitsPerSample (0 where unknown).
    blocks
        Its tiles or strips, in file order of the tables.
    """

    camera: str = ""
    dng: bool = False
    width: int = 0
    height: int = 0
    bits: int = 0
    blocks: tuple[Block, ...] = ()


class _Reader:
    def __init__(self, data: bytes, name: str) -> None:
        self.data, self.name, self.size = data, name, len(data)
        self.order = "<" if data[:2] == b"II" else ">"
        self.used: list[tuple[int, int, str]] = [(0, 8, "the header")]  # structure bytes

    def fail(self, what: str) -> InputError:
        return InputError(f"RAW file {self.name} is corrupt: {what}; copy the file again")

    def unpack(self, code: str, offset: int) -> tuple[int, ...]:
        n = struct.calcsize(self.order + code)
        if offset < 0 or offset + n > self.size:
            raise self.fail(f"structure at byte {offset} runs past the end ({self.size} bytes)")
        return struct.unpack_from(self.order + code, self.data, offset)

    def ifd(self, offset: int, where: str) -> tuple[Ifd, int]:
        """The IFD at ``offset`` and the offset of the next one (0 at the end of the chain)."""
        if offset < 8 or offset + 2 > self.size:
            raise self.fail(f"{where} at byte {offset} lies outside the file's {self.size} bytes")
        (n,) = self.unpack("H", offset)
        if n == 0 or n > MAX_ENTRIES:
            raise self.fail(f"{where} at byte {offset} declares {n} entries (1 to {MAX_ENTRIES})")
        end = offset + 2 + 12 * n + 4
        if end > self.size:
            raise self.fail(f"{where} at byte {offset} ({n} entries) runs past the end ({self.size} bytes)")
        self.used.append((offset, end, where))
        entries: dict[int, Entry] = {}
        for i in range(n):
            at = offset + 2 + 12 * i
            tag, kind, count = self.unpack("HHI", at)
            if kind not in TYPE_SIZES:
                if tag in TAG_NAMES:
                    raise self.fail(f"{where} tag {_tag(tag)} has field type {kind}, not a TIFF type")
                continue  # a type this reader does not know is ignored, as the TIFF spec says
            nbytes = TYPE_SIZES[kind] * count
            if nbytes <= 4:
                raw = self.data[at + 8:at + 8 + nbytes]
            else:
                (vo,) = self.unpack("I", at + 8)
                if vo + nbytes > self.size:
                    raise self.fail(f"{where} tag {_tag(tag)} ({count} values) at byte {vo} runs past "
                                    f"the end ({self.size} bytes)")
                raw = self.data[vo:vo + nbytes]
                self.used.append((vo, vo + nbytes, f"{where} tag {_tag(tag)}"))
            if tag in entries:
                raise self.fail(f"{where} has tag {_tag(tag)} twice")
            entries[tag] = Entry(tag, kind, count, raw, self.order)
        (nxt,) = self.unpack("I", end - 4)
        return Ifd(where, offset, entries), nxt

    def walk(self, first: int) -> list[Ifd]:
        """Every IFD of the chain from ``first`` and their SubIFDs, loops and excess refused."""
        out: list[Ifd] = []
        seen: set[int] = set()
        todo: list[tuple[int, str]] = [(first, "IFD0")]
        chain = 0
        while todo:
            offset, where = todo.pop(0)
            if offset in seen:
                raise self.fail(f"{where} at byte {offset} points back at an IFD already read (a loop)")
            seen.add(offset)
            if len(seen) > MAX_IFDS:
                raise self.fail(f"more than {MAX_IFDS} IFDs")
            ifd, nxt = self.ifd(offset, where)
            out.append(ifd)
            subs = ifd.get(330, ())
            assert subs is not None
            todo += [(int(s), f"{where}/SubIFD{k}") for k, s in enumerate(subs)]
            if nxt and "/" not in where:
                chain += 1
                todo.append((nxt, f"IFD{chain}"))
            elif nxt and nxt not in seen:  # a SubIFD's own chain
                todo.append((nxt, f"{where}+1"))
            elif nxt:
                raise self.fail(f"{where} links to byte {nxt}, an IFD already read (a loop)")
        return out


def _tag(tag: int) -> str:
    return TAG_NAMES.get(tag, str(tag))


def check_structure(data: bytes, name: str) -> RawLayout:
    """Walk and check a TIFF-based RAW file's structure (see the module docstring).

    Parameters
    ----------
    data
        The whole file.
    name
        The file's path or name, for messages.

    Returns
    -------
    RawLayout
        Camera name, whether it is a DNG, and the checked main CFA image's geometry and blocks.

    Raises
    ------
    InputError
        For any structural defect, non-CFA image or inconsistent level, naming the tag, in one line.
    """
    r = _Reader(data, name)
    if len(data) < 16 or data[:2] not in (b"II", b"MM"):
        raise r.fail("no TIFF byte-order mark")
    (magic,) = r.unpack("H", 2)
    if magic == 43:
        raise InputError(f"RAW file {name} is a BigTIFF; camera RAW files are classic TIFF (DNG, NEF, ...)")
    if magic not in (42, 0x4F52, 0x55):
        raise r.fail(f"TIFF magic number {magic} (42 expected)")
    (first,) = r.unpack("I", 4)
    ifds = r.walk(first)
    ifd0 = ifds[0]
    camera = " ".join(ifd0.entries[t].text() for t in (271, 272) if t in ifd0.entries
                      and ifd0.entries[t].type == 2).strip()
    if not camera and 50708 in ifd0.entries and ifd0.entries[50708].type == 2:
        camera = ifd0.entries[50708].text()
    dng = 50706 in ifd0.entries
    if dng:  # TIFF 6.0 (and so DNG) sorts the entries: a changed tag number shows as disorder
        for ifd in ifds:
            tags = list(ifd.entries)
            if tags != sorted(tags):
                i = next(k for k in range(1, len(tags)) if tags[k] < tags[k - 1])
                raise r.fail(f"{ifd.where} entries are out of order (tag {tags[i]} after {tags[i - 1]}; "
                             f"TIFF sorts them by tag number)")
    if magic != 42:  # ORF / RW2: vendor raw tags, container checked only
        return RawLayout(camera, False)
    if not dng and data[8:10] == b"CR":  # Canon CR2
        for ifd in ifds:
            _blocks(r, ifd, exact=False, dng=False)
        return RawLayout(camera, False)
    if dng:
        mains = [i for i in ifds if i.one(254, 0) == 0]  # NewSubFileType 0: the main image
        if not mains:
            raise InputError(f"RAW file {name} is a DNG without a main image (no IFD has NewSubFileType "
                             f"0; previews and masks only); it is not a camera RAW")
    else:
        mains = [i for i in ifds if i.one(262) == CFA]
        if not mains:
            kinds = sorted({str(i.one(262, -1)) for i in ifds})
            raise InputError(f"{name} is a plain TIFF image (PhotometricInterpretation {', '.join(kinds)}; "
                             f"no CFA image, no DNGVersion), not a camera RAW; capture a RAW file (DNG, "
                             f"CR2, NEF, ...)")
    main = max(mains, key=lambda i: (i.one(256, 0) or 0) * (i.one(257, 0) or 0))
    photometric = main.one(262)
    if photometric == LINEAR_RAW:
        raise InputError(f"RAW file {name} is a LinearRaw DNG (demosaiced, PhotometricInterpretation "
                         f"34892): it holds no Bayer mosaic; convert the camera's RAW without demosaicing")
    if photometric != CFA:
        raise InputError(f"RAW file {name}: its main image ({main.where}) has PhotometricInterpretation "
                         f"{photometric}, not a colour-filter-array mosaic (32803); it is not a camera RAW")
    _cfa(r, main)
    _levels(r, main)
    blocks = tuple(_blocks(r, main, exact=True, dng=dng))
    if dng:
        _crop(r, main, main.one(256, 0) or 0, main.one(257, 0) or 0)
    for ifd in ifds:  # previews, masks, other images: their data inside the file
        if ifd is not main:
            _blocks(r, ifd, exact=False, dng=dng)
    _overlaps(r)
    return RawLayout(camera, dng, main.one(256, 0) or 0, main.one(257, 0) or 0, _bits(r, main), blocks)


def _bits(r: _Reader, ifd: Ifd) -> int:
    bits = ifd.get(258, (1,))
    assert bits is not None
    if len(set(bits)) != 1 or not 8 <= bits[0] <= 16:
        raise r.fail(f"{ifd.where} BitsPerSample {list(bits)}: a mosaic has 8 to 16 bits per sample")
    fmt = ifd.one(339, 1)
    if fmt != 1:
        raise r.fail(f"{ifd.where} SampleFormat {fmt}: a mosaic is unsigned integer (1)")
    return int(bits[0])


def _cfa(r: _Reader, ifd: Ifd) -> None:
    dim, pattern = ifd.get(33421), ifd.get(33422)
    if dim is None or pattern is None:
        missing = " and ".join(_tag(t) for t, v in ((33421, dim), (33422, pattern)) if v is None)
        raise InputError(f"RAW file {r.name}: its CFA image ({ifd.where}) has no {missing} tag, so its "
                         f"colour pattern is unknown; the file is not a usable Bayer RAW")
    if len(dim) != 2 or not all(1 <= d <= 16 for d in dim) or len(pattern) != int(dim[0] * dim[1]):
        raise r.fail(f"{ifd.where} CFAPattern has {len(pattern)} values for a CFARepeatPatternDim "
                     f"{list(map(int, dim))}")
    if ifd.one(277, 1) != 1:
        raise r.fail(f"{ifd.where} SamplesPerPixel {ifd.one(277)}: a CFA mosaic has one sample per pixel")


def _levels(r: _Reader, ifd: Ifd) -> None:
    """BlackLevel, WhiteLevel and LinearizationTable of a CFA image (DNG tags; defaults elsewhere)."""
    bits = _bits(r, ifd)
    table = ifd.get(50712)
    if table is not None:
        if not 2 <= len(table) <= 65536 or ifd.entries[50712].type != 3:
            raise r.fail(f"{ifd.where} LinearizationTable has {len(table)} values of type "
                         f"{ifd.entries[50712].type} (2 to 65536 SHORT values)")
        drops = [i for i in range(1, len(table)) if table[i] < table[i - 1]]
        if drops:
            i = drops[0]
            raise r.fail(f"{ifd.where} LinearizationTable falls at entry {i} ({int(table[i - 1])} -> "
                         f"{int(table[i])}; {len(drops)} fall(s)): a sensor's linearisation is "
                         f"non-decreasing")
    top = 65535 if table is not None else 2 ** bits - 1
    white = ifd.get(50717, (float(top),))
    black = ifd.get(50714, (0.0,))
    assert white is not None and black is not None
    if not all(math.isfinite(b) and b >= 0 for b in black):
        raise r.fail(f"{ifd.where} BlackLevel {list(black)[:4]} is not a finite non-negative level")
    w = min(white)
    if not w <= top:
        raise r.fail(f"{ifd.where} WhiteLevel {w:g} is above the largest {bits}-bit value {top}")
    if not max(black) < w:
        raise r.fail(f"{ifd.where} WhiteLevel {w:g} is not above the BlackLevel {max(black):g}")


def _blocks(r: _Reader, ifd: Ifd, exact: bool, dng: bool) -> list[Block]:
    """The tiles or strips of ``ifd``, checked inside the file (and, if ``exact``, in number and size).

    An uncompressed block of a DNG must hold exactly its samples; one of another vendor's file at
    least them and at most twice as many bytes (some pad their rows).
    """
    tiled = 324 in ifd.entries or 325 in ifd.entries
    off_tag, cnt_tag = (324, 325) if tiled else (273, 279)
    offsets, counts = ifd.get(off_tag), ifd.get(cnt_tag)
    if offsets is None and counts is None:
        if exact:
            raise r.fail(f"{ifd.where} has neither strips nor tiles")
        return []
    if offsets is None or counts is None or len(offsets) != len(counts):
        raise r.fail(f"{ifd.where} {_tag(off_tag)} and {_tag(cnt_tag)} differ in length")
    blocks = []
    for k, (o, c) in enumerate(zip(offsets, counts)):
        o, c = int(o), int(c)
        if c <= 0 or o < 8 or o + c > r.size:
            raise r.fail(f"{ifd.where} {'tile' if tiled else 'strip'} {k} at byte {o} + {c} lies outside "
                         f"the file's {r.size} bytes")
        blocks.append((o, c))
    if not exact:
        return []
    width, height = ifd.one(256, 0) or 0, ifd.one(257, 0) or 0
    if not (2 <= width <= MAX_SIDE and 2 <= height <= MAX_SIDE and width * height <= MAX_PIXELS):
        raise r.fail(f"{ifd.where} image size {width}x{height} px (2 to {MAX_SIDE} a side, at most "
                     f"{MAX_PIXELS} px)")
    bits = _bits(r, ifd)
    if tiled:
        tw, tl = ifd.one(322, 0) or 0, ifd.one(323, 0) or 0
        if not (1 <= tw <= MAX_SIDE and 1 <= tl <= MAX_SIDE):
            raise r.fail(f"{ifd.where} tile size {tw}x{tl} px")
        across, down = -(-width // tw), -(-height // tl)
        places = [(j * tl, i * tw, tl, tw) for j in range(down) for i in range(across)]
    else:
        rps = min(ifd.one(278, 2 ** 32 - 1) or 0, height)
        if rps < 1:
            raise r.fail(f"{ifd.where} RowsPerStrip {ifd.one(278)}")
        places = [(j * rps, 0, min(rps, height - j * rps), width) for j in range(-(-height // rps))]
    if len(blocks) != len(places):
        raise r.fail(f"{ifd.where} has {len(blocks)} {_tag(off_tag)} for a {width}x{height} image that "
                     f"needs {len(places)}")
    compression = ifd.one(259, 1)
    out = []
    for k, ((o, c), (row, col, rows, cols)) in enumerate(zip(blocks, places)):
        full = rows * -(-cols * bits // 8)
        what = f"{ifd.where} {'tile' if tiled else 'strip'} {k} at byte {o}"
        if compression == 1 and (c != full if dng else not full <= c <= 2 * full + 65536):
            raise r.fail(f"{what} holds {c} bytes; uncompressed {rows}x{cols} px of {bits} bits is {full}")
        elif compression == 7:
            precision, samples = _jpeg_frame(r, o, c, what)
            if samples != rows * cols or (dng and precision != bits):
                raise r.fail(f"{what}: its JPEG frame holds {samples} samples of {precision} bits, the "
                             f"{rows}x{cols} px block {rows * cols} of {bits} bits")
            if not rows * cols / 512 <= c <= 4 * rows * cols + 65536:
                raise r.fail(f"{what} holds {c} bytes, outside one bit per 8x8 block to 4 bytes per "
                             f"sample for its {rows}x{cols} px (JPEG)")
        elif compression == 8 and not full / 1032 <= c <= full + 5 * (full // 65535 + 1) + 65536:
            raise r.fail(f"{what} holds {c} bytes, outside what deflate makes of {full} bytes")
        elif compression not in (1, 7, 8) and not c <= 4 * full + 65536:
            raise r.fail(f"{what} holds {c} bytes, more than 4 times its {full} raw bytes")
        r.used.append((o, o + c, "image " + what))
        out.append(Block(o, c, row, col, min(rows, height - row), min(cols, width - col)))
    return out


_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_frame(r: _Reader, offset: int, count: int, what: str) -> tuple[int, int]:
    """Precision (bits) and samples (lines x samples per line x components) of the JPEG at ``offset``.

    The markers from SOI to the frame header (SOFn) are walked within the block's ``count`` bytes.
    """
    end = offset + count
    if r.data[offset:offset + 2] != b"\xff\xd8":
        raise r.fail(f"{what} does not start with a JPEG SOI marker (compression 7)")
    at = offset + 2
    for _ in range(64):
        if at + 4 > end or r.data[at] != 0xFF:
            break
        marker = r.data[at + 1]
        (length,) = struct.unpack_from(">H", r.data, at + 2)
        if marker in _SOF and length >= 8 and at + 10 <= end:
            precision, lines, per_line, components = struct.unpack_from(">BHHB", r.data, at + 4)
            return precision, lines * per_line * components
        if marker == 0xDA or length < 2:
            break
        at += 2 + length
    raise r.fail(f"{what}: no JPEG frame header (SOF) before its scan data")


def _crop(r: _Reader, ifd: Ifd, width: int, height: int) -> None:
    """A DNG's ActiveArea inside the image and its DefaultCrop inside the ActiveArea."""
    area = ifd.get(50829, (0, 0, height, width))
    assert area is not None
    if len(area) != 4 or not (0 <= area[0] < area[2] <= height and 0 <= area[1] < area[3] <= width):
        raise r.fail(f"{ifd.where} ActiveArea {[int(a) for a in area]} is not inside the "
                     f"{width}x{height} image")
    origin, size = ifd.get(50719, (0, 0)), ifd.get(50720)
    assert origin is not None
    if size is None:
        return
    aw, ah = area[3] - area[1], area[2] - area[0]
    if len(origin) != 2 or len(size) != 2 or not (min(origin) >= 0 and min(size) > 0 and
                                                  origin[0] + size[0] <= aw and origin[1] + size[1] <= ah):
        raise r.fail(f"{ifd.where} DefaultCropOrigin {list(origin)} + DefaultCropSize {list(size)} does not "
                     f"fit the {aw:g}x{ah:g} active area")


def _overlaps(r: _Reader) -> None:
    """Refuse image data overlapping other image data or the file's structure (IFDs, tag values)."""
    spans = sorted(r.used)
    reach = spans[0]
    for span in spans[1:]:
        if span[0] < reach[1] and (span[2].startswith("image ") or reach[2].startswith("image ")):
            (a0, a1, a), (b0, b1, b) = reach, span
            raise r.fail(f"{b.removeprefix('image ')} (bytes {b0}-{b1}) overlaps "
                         f"{a.removeprefix('image ')} (bytes {a0}-{a1})")
        reach = max(reach, span, key=lambda s: s[1])
