"""Self-contained HTML report pages: the page head and style, value cells and tables.

The campaign report (:mod:`hisrig.campaign.report`) and the optimisation report
(:mod:`hisrig.design.report`) are written with these pieces, so that both format a value and a
table the same way; their figures are :class:`hisrig.plotting.ReportFigures`.
"""

from __future__ import annotations

import html
import math
from collections.abc import Sequence
from typing import Any

__all__ = ["PAGE_CSS", "cell", "page_head", "table"]

PAGE_CSS = """
body{font-family:system-ui,-apple-system,Segoe UI,Roboto,sans-serif;margin:2em auto;max-width:1200px;color:#222}
h1{font-size:1.6em}h2{border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:2em}
table{border-collapse:collapse;margin:.6em 0;font-size:.9em}td,th{border:1px solid #ccc;padding:.25em .5em;text-align:right}
th{background:#f3f3f3}td.l,th.l{text-align:left}img{max-width:100%;border:1px solid #eee;margin:.4em 0}
.small{font-size:.85em;color:#555}
"""
"""The style both reports share (a report adds its own rules after it)."""


def page_head(title: str, css: str) -> str:
    """The start of a page up to and including ``<body>``: ``title`` (escaped here) and the style."""
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{css}</style></head><body>")


def cell(v: Any, fmt: str = ".4g") -> str:
    """A value as table text: a number by ``fmt``, "–" for None and non-finite, yes/no, else escaped."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        return format(float(v), fmt) if math.isfinite(float(v)) else "–"
    return html.escape(str(v))


def table(headers: Sequence[str], rows: Sequence[Sequence[str]], left: int = 1) -> str:
    """An HTML table: ``headers`` (escaped here), ``rows`` of HTML cells; the first ``left`` columns
    left-aligned (class ``l``), the others right-aligned."""
    out = ["<table><tr>"]
    out += [f"<th class='{'l' if i < left else ''}'>{html.escape(h)}</th>" for i, h in enumerate(headers)]
    out.append("</tr>")
    for r in rows:
        out.append("<tr>" + "".join(f"<td class='{'l' if i < left else ''}'>{c}</td>" for i, c in enumerate(r)) + "</tr>")
    out.append("</table>")
    return "".join(out)
