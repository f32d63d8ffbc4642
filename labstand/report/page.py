"""A small HTML page builder: sections, paragraphs, tables, figures and notes, escaped throughout.

The page is one file with inline CSS and ``<img>`` tags pointing at PNG files in the same directory,
so the report directory can be zipped, mailed or opened from a USB stick in any browser.
"""

from __future__ import annotations

import html
import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

log = logging.getLogger(__name__)

_CSS = """
body { font-family: system-ui, -apple-system, 'Segoe UI', sans-serif; margin: 2em auto; max-width: 1100px;
       color: #222; line-height: 1.4; padding: 0 1em; }
h1 { border-bottom: 2px solid #345; padding-bottom: .2em; }
h2 { margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: .5em 0 1em 0; font-size: 90%; }
th, td { border: 1px solid #ccc; padding: .2em .5em; text-align: left; vertical-align: top; }
th { background: #eef; }
figure { margin: 1em 0; }
figure img { max-width: 100%; border: 1px solid #ddd; }
figcaption { font-size: 90%; color: #444; }
.note { background: #fff6dd; border-left: 4px solid #e0a800; padding: .4em .8em; margin: .6em 0; }
.status-ok { color: #1a7f37; } .status-retried { color: #b26b00; } .status-failed { color: #c62828; font-weight: bold; }
code { background: #f3f3f3; padding: 0 .2em; }
pre { background: #f6f6f6; padding: .5em; overflow-x: auto; font-size: 85%; }
summary { cursor: pointer; margin: .3em 0; }
"""


@dataclass(frozen=True)
class Table:
    """A table: column headers and rows of cell text (already formatted).

    ``cell_classes`` optionally gives a CSS class per cell (same shape as ``rows``; '' for none).
    """

    headers: tuple[str, ...]
    rows: tuple[tuple[str, ...], ...]
    cell_classes: tuple[tuple[str, ...], ...] = ()


@dataclass
class Page:
    """An HTML page being assembled in order; :meth:`write` saves it."""

    title: str
    _parts: list[str] = field(default_factory=list)
    images: list[str] = field(default_factory=list)

    def heading(self, text: str, level: int = 2) -> None:
        anchor = "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-")
        self._parts.append(f'<h{level} id="{html.escape(anchor)}">{html.escape(text)}</h{level}>')

    def paragraph(self, text: str) -> None:
        self._parts.append(f"<p>{html.escape(text)}</p>")

    def note(self, text: str) -> None:
        """A visible remark: something absent, assumed or worth a second look."""
        self._parts.append(f'<div class="note">{html.escape(text)}</div>')

    def preformatted(self, summary: str, text: str) -> None:
        """Long text (a configuration dump) in a collapsed block the reader can open."""
        self._parts.append(f"<details><summary>{html.escape(summary)}</summary><pre>{html.escape(text)}</pre>"
                           f"</details>")

    def definitions(self, items: Sequence[tuple[str, str]]) -> None:
        """A two-column key/value table."""
        self.table(Table(headers=("item", "value"), rows=tuple((k, v) for k, v in items)))

    def table(self, table: Table) -> None:
        out = ["<table>", "<tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in table.headers) + "</tr>"]
        for i, row in enumerate(table.rows):
            classes = table.cell_classes[i] if i < len(table.cell_classes) else ()
            cells = []
            for j, cell in enumerate(row):
                cls = classes[j] if j < len(classes) and classes[j] else ""
                attr = f' class="{html.escape(cls)}"' if cls else ""
                cells.append(f"<td{attr}>{html.escape(cell)}</td>")
            out.append("<tr>" + "".join(cells) + "</tr>")
        out.append("</table>")
        self._parts.append("\n".join(out))

    def figure(self, filename: str, caption: str) -> None:
        """An image in the report directory, referenced by its bare file name."""
        if "/" in filename or "\\" in filename:
            raise ValueError(f"figure file name must be a bare name in the report directory, got {filename!r}")
        self.images.append(filename)
        self._parts.append(f'<figure><img src="{html.escape(filename)}" alt="{html.escape(caption)}">'
                           f"<figcaption>{html.escape(caption)}</figcaption></figure>")

    def render(self) -> str:
        body = "\n".join(self._parts)
        return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
                f"<title>{html.escape(self.title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
                f"<h1>{html.escape(self.title)}</h1>\n{body}\n</body>\n</html>\n")

    def write(self, path: Path) -> Path:
        """Write the page; every referenced image must already exist next to it."""
        path = Path(path)
        missing = [name for name in self.images if not (path.parent / name).is_file()]
        if missing:
            raise FileNotFoundError(f"{path}: the page references figures that were not written: {missing}")
        path.write_text(self.render(), encoding="utf-8")
        log.info("wrote %s (%d figures)", path, len(self.images))
        return path
