"""The result view as HTML: the one view the web page and the self-contained report share.

Both render ``templates/result_view.html.j2`` and run ``static/result.js`` (with uPlot, vendored
in ``static/``) over the same payload (:func:`view_payload`): the ``check --json`` object, the
plot series of :mod:`auditor.report.series` and the parameter file of
:mod:`auditor.report.params`. The report inlines the scripts, styles and data, so it opens from
disk with no network; its Content-Security-Policy (a ``<meta>``, as a file has no headers)
allows exactly its own inline scripts and styles by their SHA-256 hashes and nothing else.
"""

from __future__ import annotations

import base64
import hashlib
import json
import os
from functools import lru_cache
from pathlib import Path

from .result import AuditResult, _strict

PACKAGE = Path(__file__).resolve().parents[1]
STATIC = PACKAGE / "static"
TEMPLATES = PACKAGE / "templates"

#: the scripts and styles of the result view, in load order (also served by the web page)
SCRIPTS = ("uPlot.iife.min.js", "result.js")
STYLES = ("uPlot.min.css", "result.css")


@lru_cache(maxsize=None)
def environment(*extra_dirs: str):
    """The Jinja environment (autoescaping on) over the shared templates plus ``extra_dirs``."""
    import jinja2

    loader = jinja2.FileSystemLoader([str(TEMPLATES), *extra_dirs])
    return jinja2.Environment(loader=loader, autoescape=True, trim_blocks=True, lstrip_blocks=True)


def static_text(name: str) -> str:
    return (STATIC / name).read_text(encoding="utf-8")


def json_for_script(data) -> str:
    """JSON that is safe inside ``<script type="application/json">``: no ``<``, ``>`` or ``&``
    can close the element or start markup, whatever the log's strings hold."""
    text = json.dumps(_strict(data), separators=(",", ":"), allow_nan=False)
    return text.replace("<", "\\u003c").replace(">", "\\u003e").replace("&", "\\u0026")


def view_payload(report: dict | AuditResult, series: dict | None, *, filename: str | None = None,
                 links: dict | None = None) -> dict:
    """What result.js renders: the report, its plot series, the parameter file, links."""
    from .params import params_file

    if isinstance(report, AuditResult):
        report = report.to_dict()
    name = filename or os.path.basename((report.get("log") or {}).get("path") or "") or "flight"
    return {"report": report, "series": series, "params": params_file(report), "links": links,
            "filename": name}


def _sha256(text: str) -> str:
    return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode("utf-8")).digest()).decode() + "'"


def render_report(payload: dict) -> str:
    """The self-contained HTML report of one payload (see :func:`view_payload`)."""
    scripts = [static_text(n) for n in SCRIPTS]
    style = "\n".join(static_text(n) for n in STYLES)
    csp = ("default-src 'none'; "
           f"script-src {' '.join(_sha256(s) for s in scripts)}; "
           f"style-src {_sha256(style)}; img-src data: blob:; base-uri 'none'; form-action 'none'")
    return environment().get_template("report.html.j2").render(
        title=payload.get("filename") or "ekf-audit report", csp=csp, style=style, scripts=scripts,
        data_json=json_for_script(payload))


def report_csp(html: str) -> str:
    """The policy a rendered report declares in its meta tag (the server sends it as a header)."""
    marker = 'http-equiv="Content-Security-Policy" content="'
    start = html.index(marker) + len(marker)
    return html[start:html.index('"', start)].replace("&#39;", "'")


def write_report(log, audited, path: str | os.PathLike) -> int:
    """Write the HTML report of ``log`` to ``path`` (atomically); returns its size in bytes.
    ``audited``: the engine's Evaluation of the log (or its AuditResult, then re-evaluated)."""
    from ..atomic import atomic_write
    from .series import plot_series

    result = getattr(audited, "result", audited)
    html = render_report(view_payload(result, plot_series(log, audited)))
    with atomic_write(path) as fh:
        fh.write(html)
    return len(html.encode("utf-8"))


def write_error_report(result: AuditResult, path: str | os.PathLike) -> int:
    """The report of a log that could not be read: its one-line error, nothing else."""
    from ..atomic import atomic_write

    html = render_report(view_payload(result, None))
    with atomic_write(path) as fh:
        fh.write(html)
    return len(html.encode("utf-8"))
