"""A report page: the HTML shell, its Content-Security-Policy, plotly.js, the figures' data.

A page is one HTML file that works offline.  Its figures are ``<div>``
elements with their plotly data in ``<script type="application/json">``
blocks (data, never run); one small script, the same on every page, draws
them with ``Plotly.newPlot``.  plotly.js is either inlined in ``<head>``
(``plotlyjs="inline"``, the default: the page is one file to send to a
colleague) or read from ``plotly.min.js`` beside the page
(``plotlyjs="file"``: a result set of several pages shares one 4.8 MB
copy).

Every page carries a Content-Security-Policy (``<meta http-equiv>``) that
lets nothing be fetched even if an escape were missed: ``default-src
'none'``; scripts only by the SHA-256 of the inlined plotly.js and of the
drawing script (or ``'self'`` for the sibling file); styles inline (plotly
styles its SVG); images only ``data:`` (plotly's "download as PNG");
no base URL, no form target.

The shell is a jinja2 template with autoescape on: the title and every
string it is handed are escaped; the parts are HTML that
:mod:`masilc.reports.blocks` already escaped.
"""

from __future__ import annotations

import base64
import functools
import hashlib
import itertools
import json
from pathlib import Path
from typing import Iterable, Sequence

from masilc._io import atomic_write
from masilc._version import __version__
from masilc.errors import MasilcError
from masilc.reports.blocks import Part, esc

__all__ = ["figure", "render_page", "write_page", "content_security_policy", "PLOTLYJS_MODES", "PLOTLYJS_FILE",
           "DRAW_SCRIPT"]

#: How a page gets plotly.js: inlined, or from a file beside it.
PLOTLYJS_MODES = ("inline", "file")

#: The name of the shared plotly.js beside the pages (``plotlyjs="file"``).
PLOTLYJS_FILE = "plotly.min.js"

#: The one script a page runs besides plotly.js: it draws every figure from its JSON block.
DRAW_SCRIPT = (
    "document.querySelectorAll('script[type=\"application/json\"][data-figure]').forEach(function (s) {"
    "var f = JSON.parse(s.textContent); var d = document.getElementById(s.getAttribute('data-figure'));"
    "Plotly.newPlot(d, f.data, f.layout, f.config).then(function () {"
    "if (f.frames && f.frames.length) { return Plotly.addFrames(d, f.frames); } }); });"
)

_CSS = """
*,*::before,*::after{box-sizing:border-box}
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;max-width:1100px;margin:0 auto;padding:.5em 1em 2em;color:#222;line-height:1.45;overflow-wrap:anywhere}
h1{font-size:1.5em;margin:.6em 0 .2em}
h2{font-size:1.25em;margin:1.6em 0 .4em;border-bottom:1px solid #ddd;padding-bottom:.15em}
h3{font-size:1.08em;margin:1.3em 0 .3em}
.subtitle{color:#555;margin:0 0 .8em}
.scroll{max-width:100%;overflow-x:auto;margin:.5em 0 1.2em}
table{border-collapse:collapse;font-size:.9em}
th,td{border:1px solid #ccc;padding:.3em .5em;vertical-align:top;text-align:left;overflow-wrap:normal;word-break:normal;min-width:4.5em;max-width:32em}
td.measured,table.claims td{min-width:8em}
table.settings td,table.analysis td{overflow-wrap:anywhere;min-width:0}
th{background:#f3f3f3}
caption{text-align:left;color:#555;font-size:.92em;padding:.2em 0}
tr.failed td{background:#fbe3e1}
td.verdict.agrees{background:#e3f4e1;font-weight:bold}
td.verdict.differs{background:#fbe3e1;font-weight:bold}
section.verdict{border:2px solid #999;border-radius:6px;padding:.6em 1em;margin:.6em 0 1.4em;background:#fafafa}
section.verdict.ok{border-color:#2ca02c;background:#f2faf1}
section.verdict.bad{border-color:#d62728;background:#fdf3f2}
section.verdict .headline{font-size:1.12em;font-weight:600;margin:.2em 0 .5em}
section.verdict dl{display:grid;grid-template-columns:minmax(8em,max-content) 1fr;gap:.15em 1em;margin:0}
section.verdict dt{color:#555}
section.verdict dd{margin:0}
.sub{font-weight:600;margin:.7em 0 .2em}
ul.warnings li{color:#a33}
nav.toc ul{list-style:none;padding-left:0;margin:.2em 0;columns:2 16em}
nav.toc li.l3{padding-left:1.2em;font-size:.93em}
.figure{margin:.8em 0 1.6em;width:100%}
.figure .plot{width:100%}
.caption{color:#555;font-size:.9em}
code{background:#f3f3f3;padding:0 .2em;border-radius:3px}
footer{color:#777;font-size:.85em;margin-top:3em}
@media (max-width:600px){body{padding:.3em .6em 2em}section.verdict dl{grid-template-columns:1fr}section.verdict dd{margin-bottom:.3em}}
"""

_ids = itertools.count(1)


def figure(fig, *, caption: str | None = None) -> Part:
    """A plotly figure as a ``<div>`` and its data as a JSON block (drawn by :data:`DRAW_SCRIPT`).

    ``<``, ``>`` and ``&`` in the JSON are written as ``\\u003c`` etc., so no
    string in it can close the block.
    """
    import plotly.io as pio   # plotly is optional (the html extra): imported where a figure is made

    spec = json.loads(pio.to_json(fig, validate=False), parse_constant=lambda name: None)   # NaN, inf: gaps
    spec["config"] = {"displaylogo": False, "responsive": True}
    text = (json.dumps(spec, separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")
            .replace(">", "\\u003e").replace("&", "\\u0026"))
    div_id = f"fig{next(_ids)}"
    cap = f'<p class="caption">{esc(caption)}</p>' if caption else ""
    return Part(f'<div class="figure"><div class="plot" id="{div_id}"></div>'
                f'<script type="application/json" data-figure="{div_id}">{text}</script>{cap}</div>', is_figure=True)


def _sha256(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode("ascii") + "'"


@functools.lru_cache(maxsize=1)
def _plotlyjs() -> tuple[str, str]:
    """(plotly.js, its CSP hash source), computed once per process."""
    from plotly.offline import get_plotlyjs   # optional dependency, as above

    js = get_plotlyjs()
    return js, _sha256(js)


def content_security_policy(script_sources: Sequence[str]) -> str:
    """The page's policy: nothing fetched, only the given scripts run."""
    scripts = " ".join(script_sources) or "'none'"
    return (f"default-src 'none'; script-src {scripts}; style-src 'unsafe-inline'; img-src data:; "
            "font-src 'none'; connect-src 'none'; object-src 'none'; frame-src 'none'; base-uri 'none'; "
            "form-action 'none'")


@functools.lru_cache(maxsize=1)
def _template():
    import jinja2   # optional (the html extra): imported where the first page is rendered

    env = jinja2.Environment(loader=jinja2.PackageLoader("masilc.reports", "templates"),
                             autoescape=True, undefined=jinja2.StrictUndefined, keep_trailing_newline=True)
    return env.get_template("page.html")


def render_page(title: str, parts: Iterable[Part], *, plotlyjs: str | None = "inline", subtitle: str = "") -> str:
    """The whole HTML page.

    Parameters
    ----------
    title : str
        User text allowed (escaped).
    parts : iterable of Part
    plotlyjs : {"inline", "file"} or None
        Where plotly.js comes from when the page has figures; None: not at
        all (for tests of the HTML alone).
    subtitle : str
        One line under the title (escaped).
    """
    import markupsafe   # jinja2's own dependency: optional, as jinja2 is

    if plotlyjs is not None and plotlyjs not in PLOTLYJS_MODES:
        raise MasilcError(f"plotlyjs: expected one of {', '.join(PLOTLYJS_MODES)}, got {plotlyjs!r}")
    parts = list(parts)
    has_figures = any(p.is_figure for p in parts)
    sources, inline, src = [], "", ""
    if has_figures and plotlyjs == "inline":
        inline, digest = _plotlyjs()
        sources.append(digest)
    elif has_figures and plotlyjs == "file":
        src = PLOTLYJS_FILE
        sources.append("'self'")
    if has_figures:
        sources.append(_sha256(DRAW_SCRIPT))
    return _template().render(
        title=str(title), subtitle=str(subtitle), version=__version__, css=markupsafe.Markup(_CSS),
        csp=content_security_policy(sources), plotly_inline=markupsafe.Markup(inline), plotly_src=src,
        parts=[markupsafe.Markup(p.html) for p in parts], has_figures=has_figures,
        bootstrap=markupsafe.Markup(DRAW_SCRIPT))


def write_page(path, title: str, parts: Iterable[Part], *, plotlyjs: str = "inline", subtitle: str = "") -> Path:
    """Write :func:`render_page` to ``path`` atomically (and ``plotly.min.js`` beside it for ``"file"``)."""
    parts = list(parts)
    text = render_page(title, parts, plotlyjs=plotlyjs, subtitle=subtitle)
    path = Path(path)
    if plotlyjs == "file" and any(p.is_figure for p in parts):
        js = _plotlyjs()[0]
        lib = path.parent / PLOTLYJS_FILE
        if not (lib.is_file() and lib.stat().st_size == len(js.encode("utf-8")) and lib.read_text() == js):
            atomic_write(lib, lambda fh: fh.write(js), binary=False)
    return atomic_write(path, lambda fh: fh.write(text), binary=False)
