"""How much memory a sharded design iteration needs per rank, and how many ranks a grid needs.

The model is linear in the samples each rank holds, as measured (``benchmarks/bench_sharded.py``,
``benchmarks/results/sharded_cpu.json``): a rank's peak is a fixed part (the interpreter, torch and
its allocator's start) plus a number of bytes per simulation sample of its slab (the field, its
spectrum, the fabricated height and the graph between them, the exchange buffers, the litho model's
checkpointed tiles). The halo (a few design rows) and the replicated sensor window are negligible.
A plan counts P = 1, 2, 4, ... ranks and fits a rank when its bytes are at most 90 % of the device's
memory (the rest for the allocator's fragmentation and the runtime).

This module imports no torch, so the CLI can plan without it.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

from labflow.errors import InputError

HEADROOM = 0.9
"""Fraction of a device's memory a plan fills at most."""


@dataclass(frozen=True)
class MemoryModel:
    """Peak bytes of one rank: ``fixed_bytes + (per_sample + per_channel * C) * samples_of_its_slab``."""

    fixed_bytes: float
    per_sample: float
    per_channel: float
    measured: str


MODELS: dict[str, MemoryModel] = {
    "hologram": MemoryModel(fixed_bytes=0.926e9, per_sample=90.5, per_channel=0.0,
                            measured="fit to the CPU ranks' peaks at 8192^2 over P = 1, 2, 4, "
                                     "benchmarks/results/sharded_cpu.json"),
    "imaging": MemoryModel(fixed_bytes=0.458e9, per_sample=159.8, per_channel=63.6,
                           measured="fit to the CPU peaks at 1024^2 and 2048^2 for C = 1 and 3, "
                                    "benchmarks/results/sharded_imaging_cpu.json"),
}
"""Measured models of the sharded hologram (Fraunhofer) and imaging (BL-ASM per channel) iterations."""

_UNITS = {"": 1, "b": 1, "kb": 1e3, "mb": 1e6, "gb": 1e9, "tb": 1e12, "kib": 2**10, "mib": 2**20,
          "gib": 2**30, "tib": 2**40}


def parse_bytes(text: str, what: str = "--device-memory") -> float:
    """``"80GB"``, ``"80 GiB"``, ``"24e9"`` → bytes (GB = 10⁹, GiB = 2³⁰).

    Raises
    ------
    InputError
        Naming ``what``, for anything else or a size that is not positive.
    """
    m = re.fullmatch(r"\s*([0-9.]+(?:e[0-9]+)?)\s*([kmgt]i?b|b)?\s*", str(text).lower())
    try:
        value = float(m.group(1)) * _UNITS[m.group(2) or ""] if m else float("nan")
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise InputError(f"{what}: {text!r} is not a memory size; write e.g. 80GB, 24GiB or 24e9 (bytes)")
    return value


def parse_grid(text: str, what: str = "--plan") -> tuple[int, int]:
    """``"128640x85760"`` → ``(128640, 85760)`` simulation samples (rows, columns)."""
    m = re.fullmatch(r"\s*(\d+)\s*[x×]\s*(\d+)\s*", str(text))
    if not m or min(int(m.group(1)), int(m.group(2))) < 1:
        raise InputError(f"{what}: {text!r} is not a grid; write ROWSxCOLUMNS of simulation samples, "
                         "e.g. 128640x85760")
    return int(m.group(1)), int(m.group(2))


@dataclass(frozen=True)
class Plan:
    """Bytes per rank of one design iteration for P = 1, 2, 4, ... and the smallest P that fits."""

    kind: str
    grid: tuple[int, int]
    channels: int
    device_memory: float
    formula: str
    bytes_per_rank: dict[int, int] = field(default_factory=dict)
    smallest_ranks: int | None = None

    def text(self) -> str:
        """The plan as lines for a terminal."""
        rows = [f"{self.kind} iteration on {self.grid[0]} x {self.grid[1]} simulation samples "
                f"({self.grid[0] * self.grid[1]:.3g}), {self.device_memory / 1e9:.4g} GB per device:",
                f"  {self.formula}"]
        rows += [f"  P = {p:>5}: {b / 1e9:10.2f} GB per rank" + ("  <- smallest that fits"
                                                                   if p == self.smallest_ranks else "")
                 for p, b in self.bytes_per_rank.items()]
        if self.smallest_ranks is None:
            rows.append(f"  no P up to the grid's {self.grid[0]} rows fits {self.device_memory / 1e9:.4g} GB")
        return "\n".join(rows)


def _model(kind: str) -> MemoryModel:
    if kind not in MODELS:
        raise InputError(f"no memory model for {kind!r}; plan one of {sorted(MODELS)}")
    return MODELS[kind]


def rank_bytes(kind: str, grid: tuple[int, int], ranks: int, channels: int = 3) -> int:
    """Peak bytes of the rank with the most rows when ``grid`` is split over ``ranks`` ranks."""
    m = _model(kind)
    rows = -(-grid[0] // ranks)
    per = m.per_sample + (m.per_channel * channels if kind == "imaging" else 0.0)
    return int(m.fixed_bytes + per * rows * grid[1])


def plan(kind: str, grid: tuple[int, int], device_memory: float, channels: int = 3) -> Plan:
    """P = 1, 2, 4, ... until one fits (or P passes the grid's rows), with each one's bytes per rank.

    Parameters
    ----------
    kind : {"hologram", "imaging"}
        The design iteration.
    grid : tuple of int
        Simulation samples (rows, columns).
    device_memory : float
        Memory of one device (GPU, or a CPU rank's share), bytes.
    channels : int
        Wavelengths of an imaging design (C).
    """
    m = _model(kind)
    per = f"{m.per_sample:.4g} B"
    if kind == "imaging":
        per += f" + {m.per_channel:.4g} B x C (C = {channels})"
    formula = (f"bytes per rank = {m.fixed_bytes / 1e9:.3g} GB + ({per}) x ceil(rows / P) x columns; "
               f"fits when <= {HEADROOM:.0%} of the device ({m.measured})")
    sizes: dict[int, int] = {}
    smallest, p = None, 1
    while p <= grid[0]:
        sizes[p] = rank_bytes(kind, grid, p, channels)
        if sizes[p] <= HEADROOM * device_memory:
            smallest = p
            break
        p *= 2
    return Plan(kind, grid, channels, device_memory, formula, sizes, smallest)


def require_fits(kind: str, grid: tuple[int, int], ranks: int, device_memory: float,
                 channels: int = 3) -> None:
    """Refuse, in one line, a run whose ranks would not fit their devices.

    Raises
    ------
    InputError
        Naming the bytes per rank, the device's memory and the smallest P that fits.
    """
    need = rank_bytes(kind, grid, ranks, channels)
    if need <= HEADROOM * device_memory:
        return
    best = plan(kind, grid, device_memory, channels).smallest_ranks
    advice = f"use at least {best} ranks" if best else "no number of ranks fits; use a coarser grid"
    raise InputError(f"a {kind} design on {grid[0]} x {grid[1]} samples needs {need / 1e9:.3g} GB per rank "
                     f"on {ranks} rank(s), more than {HEADROOM:.0%} of the {device_memory / 1e9:.4g} GB "
                     f"device; {advice} (labflow design {kind} --plan {grid[0]}x{grid[1]})")
