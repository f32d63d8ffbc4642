"""A small HTML page builder: sections, paragraphs, tables, figures and notes, escaped throughout.

The page is one self-contained file: inline CSS and every figure embedded, as inline SVG
(:mod:`labstand.report.plots`) or a base64 PNG (a matplotlib figure); each ``<figure>`` keeps its
name in ``data-name``. So the report can be mailed or opened from a USB stick in any browser.
Figures and whole sections may be futures (:mod:`labstand.report.render`) that are resolved when the
page is rendered.
"""

from __future__ import annotations

import base64
import html
import logging
import re
from concurrent.futures import Future
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence, Union

from labstand.report.plots import ID_PREFIX

Part = Union[str, Future]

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
figure img, figure svg { max-width: 100%; border: 1px solid #ddd; }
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
    _parts: list[Part] = field(default_factory=list)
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

    def figure(self, name: str, image: "str | bytes | Future", caption: str) -> None:
        """A figure embedded in the page: SVG text or PNG bytes (or a future of either); ``name`` labels it
        (``data-name``) and, for SVG, becomes its element id (unique on the page)."""
        if "/" in name or "\\" in name or not name:
            raise ValueError(f"figure name must be a bare file-like name, got {name!r}")
        self.images.append(name)
        self._parts.append(_FigurePart(name, image, caption))

    def fragment(self, parts: Future) -> None:
        """A whole section built elsewhere (a future of another Page's :meth:`parts`)."""
        self._parts.append(parts)

    def parts(self) -> list[str]:
        """The page body so far as HTML strings (figures and fragments resolved)."""
        out: list[str] = []
        for part in self._parts:
            if isinstance(part, _FigurePart):
                out.append(part.html())
            elif isinstance(part, Future):
                fragment = part.result()
                out.extend(fragment.parts)
                self.images.extend(fragment.images)
            else:
                out.append(part)
        return out

    def render(self) -> str:
        body = "\n".join(self.parts())
        return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
                f"<title>{html.escape(self.title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n"
                f"<h1>{html.escape(self.title)}</h1>\n{body}\n</body>\n</html>\n")

    def write(self, path: Path) -> Path:
        """Write the page (one file, figures inside)."""
        path = Path(path)
        text = self.render()
        path.write_text(text, encoding="utf-8")
        log.info("wrote %s (%d figures, %.1f MB)", path, len(self.images), len(text) / 1e6)
        return path


@dataclass(frozen=True)
class Fragment:
    """A section built in another process: its HTML parts (figures embedded) and figure names."""

    parts: tuple[str, ...]
    images: tuple[str, ...]


def fragment_of(page: Page) -> Fragment:
    """What :meth:`Page.fragment` takes back from a worker that built ``page``."""
    return Fragment(parts=tuple(page.parts()), images=tuple(page.images))


@dataclass(frozen=True)
class _FigurePart:
    name: str
    image: "str | bytes | Future"
    caption: str

    def html(self) -> str:
        data = self.image.result() if isinstance(self.image, Future) else self.image
        name, caption = html.escape(self.name), html.escape(self.caption)
        if isinstance(data, str):
            # the figure's ids (its clip paths) take its name, so no two figures on the page share one
            slug = re.sub(r"[^A-Za-z0-9_-]", "-", self.name)
            return (f'<figure data-name="{name}">{data.replace(ID_PREFIX, slug)}'
                    f"<figcaption>{caption}</figcaption></figure>")
        encoded = base64.b64encode(data).decode("ascii")
        return (f'<figure data-name="{name}"><img src="data:image/png;base64,{encoded}" '
                f'alt="{caption}"><figcaption>{caption}</figcaption></figure>')
