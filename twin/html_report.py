"""What the HTML pages share (twin.planner.plan_report, pipeline.eval_report, rigtwin.validate_report):
numbers as table text, matplotlib figures and PNG files inlined as base64, escaping, the short
page head and table rows. Plain strings in, HTML strings out; matplotlib is imported only by the
figure helpers."""
from __future__ import annotations

import base64
import html
import io
import math
from pathlib import Path


def escape(v) -> str:
    """HTML text of any value (str() of it, escaped)."""
    return html.escape(str(v))


def fmt(v, digits: int = 3, *, none: str | None = "-", whole_from: bool = True) -> str:
    """A table value as HTML text: a finite float to `digits` significant digits (from 10**digits
    up as a whole number when whole_from), a non-finite one as Python writes it, None as `none`
    (none=None: like any other value, 'None'), anything else escaped."""
    if v is None and none is not None:
        return none
    if isinstance(v, float):
        if not math.isfinite(v):
            return str(v)
        if whole_from and v != 0 and abs(v) >= 10 ** digits:
            return f"{v:.0f}"
        return f"{v:.{digits}g}"
    return escape(v)


def figure_png(fig, dpi: int) -> bytes:
    """PNG bytes of a matplotlib figure (tight bounding box); the figure stays open."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return buf.getvalue()


def figure_b64(fig, dpi: int) -> str:
    """Base64 PNG of a matplotlib figure, which is closed afterwards."""
    import matplotlib.pyplot as plt

    data = figure_png(fig, dpi)
    plt.close(fig)
    return base64.b64encode(data).decode()


def img_b64(b64: str | None, width=None) -> str:
    """An inline <img> of base64 PNG data ('' without data)."""
    if not b64:
        return ""
    w = f" width='{width}'" if width else ""
    return f"<img{w} src='data:image/png;base64,{b64}'>"


def img_file(path, width=None) -> str:
    """A PNG file inlined as an <img>, or a note when the file is not there."""
    p = Path(path)
    if not p.exists():
        return f"<p><i>({escape(p.name)} not available)</i></p>"
    return img_b64(base64.b64encode(p.read_bytes()).decode(), width)


def page_head(title: str, css: str) -> str:
    """The start of a self-contained page: doctype, charset, title and style."""
    return f"<!doctype html><meta charset='utf-8'><title>{escape(title)}</title><style>{css}</style>"


def tr(*cells: str, tag: str = "td", classes=()) -> str:
    """One table row of cells that are HTML already; classes: a class name per cell ('': none)."""
    classes = tuple(classes) + ("",) * (len(cells) - len(classes))
    return "<tr>" + "".join(f"<{tag} class={c}>{x}</{tag}>" if c else f"<{tag}>{x}</{tag}>"
                            for x, c in zip(cells, classes)) + "</tr>"


def table(rows, head=None) -> str:
    """<table> of rows (tr() strings), after an optional header row of escaped titles."""
    top = tr(*(escape(h) for h in head), tag="th") if head else ""
    return "<table>" + top + "".join(rows) + "</table>"
