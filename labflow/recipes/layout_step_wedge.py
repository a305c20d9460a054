"""Recipe ``layout.step-wedge``: the step-wedge test pattern that calibrates the writer's contrast curve."""

from __future__ import annotations

from dataclasses import dataclass

from labflow.recipes._runtime.runner import RunContext
from labflow.records import Layout
from labflow.validate import warn_unusual_layout


@dataclass(frozen=True)
class Params:
    """Parameters. ``levels``: gray levels of the writer (1024 for the DWL 66+ grayscale mode).

    ``patch_px`` and ``gap_px`` are the patch side and the unexposed gap between patches, in writer
    pixels of ``pitch_m``; the unexposed margin (the zero-depth reference, with the registration
    crosses in its corners) is twice the gap.
    """

    name: str = "step-wedge"
    pitch_m: float = 1e-6
    levels: int = 1024
    patch_px: int = 64
    gap_px: int = 32
    rows: int = 7
    cols: int = 7

    def memory_bytes(self) -> int:
        """Peak memory estimate, bytes (:func:`labflow.litho.step_wedge.wedge_memory_bytes`): the uint16
        image (with its margin of twice the gap) twice, as drawn and as stored, and ~256 B of patch
        table per patch."""
        from labflow.litho.step_wedge import wedge_memory_bytes

        return wedge_memory_bytes((self.rows, self.cols), self.patch_px, self.gap_px)


def run(ctx: RunContext, p: Params) -> None:
    """Draw a rows × cols step wedge with gray levels spread over 1..L-1 (supplement Fig. S1).

    The layout holds depth levels (``polarity = "depth"``); its ``extra`` metadata keeps the patch
    table and the fiducial centres, from which :func:`labflow.litho.step_wedge.wedge_from_table`
    rebuilds the wedge.
    """
    from labflow.litho.step_wedge import patch_table, step_wedge

    wedge = step_wedge((p.rows, p.cols), p.patch_px, p.gap_px, n_levels=p.levels)
    grays = wedge.grays
    warn_unusual_layout(f"layout {p.name}", wedge.image.shape, p.pitch_m)
    ctx.progress("drawn", 1.0)
    layout = Layout(
        description=f"{p.rows}x{p.cols} step wedge, gray {grays.min()}..{grays.max()} of {p.levels}, "
                    f"{p.patch_px} px patches, {p.gap_px} px gaps, crosses at gray {p.levels - 1}",
        pitch_m=(p.pitch_m, p.pitch_m), levels=p.levels, polarity="depth",
        extra={"patches": patch_table(wedge), "patch_columns": ["row", "col", "gray", "y0", "x0", "y1", "x1"],
               "fiducials": [list(f) for f in wedge.fiducials], "margin_px": 2 * p.gap_px})
    ctx.put("layout", p.name, layout.to_metadata(),
            {"gray": layout.grid_array("gray", wedge.image, "1", origin=(0.0, 0.0))})
