"""HTML building blocks: escaped tables, sections, the page shell with inline CSS."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape

CSS = """
body { font-family: sans-serif; margin: 24px auto; max-width: 1400px; color: #222; }
h1 { font-size: 24px; } h2 { font-size: 19px; border-bottom: 1px solid #ccc; padding-bottom: 4px; margin-top: 34px; }
h3 { font-size: 16px; margin-top: 22px; }
table { border-collapse: collapse; margin: 8px 0 14px 0; font-size: 13px; }
th, td { border: 1px solid #bbb; padding: 3px 7px; text-align: right; }
th { background: #f0f0f0; } td.name, th.name { text-align: left; } th.seq { text-align: center; }
span.role { font-weight: normal; font-style: italic; }
td.rank1 { background: #2e9e6e; color: #fff; font-weight: bold; }
td.rank2 { background: #bfe6b3; } td.rank3 { background: #fdf2a6; }
td.better { color: #1d6b3a; } td.worse { color: #a33; font-weight: bold; }
.missing { color: #a33; font-style: italic; }
.claim-holds { color: #1d6b3a; font-weight: bold; } .claim-fails { color: #a33; font-weight: bold; }
.figures { display: flex; flex-wrap: wrap; gap: 12px; }
pre { background: #f6f6f6; padding: 8px; font-size: 12px; overflow-x: auto; max-height: 400px; }
.note { font-size: 13px; color: #444; }
"""


def table(header: Sequence[str], rows: Sequence[Sequence[object]], classes: Sequence[Sequence[str]] | None = None,
          table_id: str = "", name_cols: int = 1, header_rows: Sequence[str] = ()) -> str:
    """An HTML table; cells are escaped unless given as Raw; `classes` parallels `rows`."""
    out = [f'<table id="{escape(table_id)}">' if table_id else "<table>"]
    for hr in header_rows:
        out.append(hr)
    out.append("<tr>" + "".join(f'<th class="name">{_cell(h)}</th>' if i < name_cols else f"<th>{_cell(h)}</th>"
                                for i, h in enumerate(header)) + "</tr>")
    for r, row in enumerate(rows):
        cells = []
        for c, v in enumerate(row):
            cls = [classes[r][c]] if classes and classes[r][c] else []
            if c < name_cols:
                cls.append("name")
            attr = f' class="{" ".join(cls)}"' if cls else ""
            cells.append(f"<td{attr}>{_cell(v)}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


class Raw(str):
    """Trusted HTML that table() does not escape."""


def _cell(v: object) -> str:
    if isinstance(v, Raw):
        return str(v)
    if isinstance(v, float):
        return "n/a" if v != v else f"{v:.4g}"
    return escape(str(v))


def missing(what: str, why: str) -> str:
    return f'<p class="missing">{escape(what)} cannot be drawn: {escape(why)}</p>'


def section(title: str, body: str, section_id: str) -> str:
    return f'<section id="{escape(section_id)}"><h2>{escape(title)}</h2>\n{body}\n</section>'


def page(title: str, body: str) -> str:
    # The policy forbids every fetch: the page must open offline and send nothing.
    csp = "default-src 'none'; style-src 'unsafe-inline'; img-src data:"
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f'<meta http-equiv="Content-Security-Policy" content="{csp}">'
            # An inline icon keeps the browser from asking for /favicon.ico.
            '<link rel="icon" href="data:,">'
            f"<title>{escape(title)}</title><style>{CSS}</style></head>\n"
            f"<body><h1>{escape(title)}</h1>\n{body}\n</body></html>\n")
