"""Self-contained HTML reports: text, tables and images embedded as PNG, one file, no network."""

from __future__ import annotations

import base64
import html
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

PAGE_PX = 1060
"""The page's widest content, CSS pixels: a figure up to :data:`FIGURE_PX` wide is drawn at its own size."""
FIGURE_PX = PAGE_PX - 20  # a figure's margins: .5em on each side


def png_bytes(image: np.ndarray, gamma: float = 1.0, scale: tuple[float, float] | None = None) -> bytes:
    """An image scaled to 0..255 (min to max, or ``scale`` = (black, white) clipped, then ``** gamma``)
    and encoded as 8-bit PNG."""
    import cv2

    a = np.asarray(image, dtype=np.float64)
    low, high = scale if scale is not None else (float(a.min()), float(a.max()))
    a = np.clip((a - low) / ((high - low) or 1.0), 0.0, 1.0) ** gamma
    ok, buf = cv2.imencode(".png", np.rint(a * 255).astype(np.uint8))
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def encode_png(image: np.ndarray) -> bytes:
    """An 8-bit gray or RGB image (rows, columns[, 3]) encoded as PNG, as it is (no scaling)."""
    import cv2

    rgb = np.asarray(image, dtype=np.uint8)
    ok, buf = cv2.imencode(".png", rgb[..., ::-1] if rgb.ndim == 3 else rgb)
    if not ok:
        raise RuntimeError("PNG encoding failed")
    return buf.tobytes()


def write_png(path: Path, image: np.ndarray) -> Path:
    """Save an 8-bit gray or RGB image (rows, columns[, 3]) as PNG, whole or not at all."""
    from labflow.outputs import write_atomic

    return write_atomic(path, encode_png(image))


@dataclass
class Report:
    """An HTML page built section by section; :meth:`write` saves it as one file."""

    title: str
    parts: list[str] = field(default_factory=list)

    def heading(self, text: str) -> None:
        self.parts.append(f"<h2>{html.escape(text)}</h2>")

    def text(self, text: str) -> None:
        self.parts.append(f"<p>{html.escape(text)}</p>")

    def table(self, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
        head = "".join(f"<th>{html.escape(str(h))}</th>" for h in header)
        body = "".join("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in row) + "</tr>"
                       for row in rows)
        self.parts.append(f"<table><tr>{head}</tr>{body}</table>")

    def warning(self, text: str) -> None:
        """A flagged line the reader must not miss (a clipped PSF core, a channel left out)."""
        self.parts.append(f'<p class="warning">&#9888; {html.escape(text)}</p>')

    def _png(self, png: bytes, caption: str, width_px: int, pixelated: bool,
             shown: list[dict] | None = None) -> None:
        data = base64.b64encode(png).decode()
        style = ' style="image-rendering:pixelated"' if pixelated else ""
        what = "" if shown is None else f" data-panels='{html.escape(json.dumps(shown), quote=True)}'"
        self.parts.append(f'<figure><img width="{width_px}"{style}{what} alt="{html.escape(caption)}" '
                          f'src="data:image/png;base64,{data}"><figcaption>{html.escape(caption)}'
                          f"</figcaption></figure>")

    def link(self, text: str, href: str, what: str = "") -> None:
        """A paragraph linking to another page beside this one (``href`` relative to this page)."""
        tail = f" {html.escape(what)}" if what else ""
        self.parts.append(f'<p><a href="{html.escape(href, quote=True)}">{html.escape(text)}</a>{tail}</p>')

    def image(self, image: np.ndarray, caption: str, gamma: float = 1.0, width_px: int = 320,
              scale: tuple[float, float] | None = None) -> None:
        """An array as a gray image, min to max or on a given ``scale`` (black, white): images to be
        compared share one. Bare pixels, with neither scale bar nor colour bar: report pages show
        fields with :meth:`figure` (:func:`labflow.report.figures.fields_figure`) instead."""
        self._png(png_bytes(image, gamma, scale), caption, width_px, pixelated=True)

    def plot(self, image: np.ndarray, caption: str) -> None:
        """A plot already rendered to 8-bit RGB pixels (a stored figure), shown as it is: its own
        width and colours, neither resampled nor rescaled. It is a chart: no image panels."""
        self._png(encode_png(image), caption, int(image.shape[1]), pixelated=False, shown=[])

    def figure(self, fig, caption: str, width_px: int | None = None) -> None:
        """A matplotlib figure, rendered to PNG at 100 dpi and embedded, shown at its own size unless
        ``width_px`` is given; the figure is closed. The page states what each panel shows
        (:func:`labflow.report.figures.panels`) in the image's ``data-panels``."""
        import matplotlib.pyplot as plt

        from labflow.report.figures import panels

        fig.set_dpi(100)
        shown = panels(fig)  # draws the figure once; its pixels are taken from that drawing
        pixels = np.asarray(fig.canvas.buffer_rgba())[..., :3]
        width = int(pixels.shape[1])
        plt.close(fig)
        self._png(encode_png(pixels), caption, width_px or width, pixelated=False, shown=shown)

    def html(self) -> str:
        """The whole page as one string: no scripts, every image a data URI, links only to pages beside it."""
        style = (f"body{{font-family:sans-serif;max-width:{PAGE_PX}px;margin:2em auto}}"
                 "table{border-collapse:collapse}td,th{border:1px solid #999;padding:.2em .5em}"
                 "figure{display:inline-block;margin:.5em;max-width:100%}img{max-width:100%;height:auto}"
                 ".warning{background:#fff3cd;border-left:4px solid #d39e00;padding:.3em .6em}")
        return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(self.title)}"
                f"</title><style>{style}</style></head><body><h1>{html.escape(self.title)}</h1>"
                + "\n".join(self.parts) + "</body></html>\n")

    def write(self, path: Path) -> Path:
        Path(path).write_text(self.html(), encoding="utf-8")
        return Path(path)
