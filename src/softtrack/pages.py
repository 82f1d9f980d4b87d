"""Self-contained HTML pages (figures embedded as base64 PNG, videos linked beside the page): the demo,
evaluation, study and fidelity pages build on these helpers. Cell values are escaped here, once:
callers pass plain text (or ``Raw`` for markup they built)."""

from __future__ import annotations

import base64
import html
from pathlib import Path


class Raw(str):
    """Markup a caller built itself (a link, a code span): table() does not escape it."""


def image_tag(png: Path, alt: str) -> str:
    data = base64.b64encode(Path(png).read_bytes()).decode()
    return f'<img alt="{html.escape(alt)}" src="data:image/png;base64,{data}" style="max-width:100%">'


def fmt(v, nd: int = 3) -> str:
    """A value as a reader wants it: floats rounded, mappings as `key value` pairs, lists joined, None as a dash."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "–" if v != v else f"{v:.{nd}f}"
    if isinstance(v, dict):
        return ", ".join(f"{k} {fmt(x, nd)}" for k, x in v.items()) or "none"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x, nd) for x in v) or "none"
    return str(v)


def _cell(c) -> str:
    return c if isinstance(c, Raw) else html.escape(c if isinstance(c, str) else fmt(c))


def table(headers: list[str], rows: list[list], caption: str | None = None) -> str:
    head = "".join(f"<th>{_cell(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{_cell(c)}</td>" for c in r) + "</tr>" for r in rows)
    cap = f"<caption>{html.escape(caption)}</caption>" if caption else ""
    return f"<table>{cap}<thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def definitions(items: dict[str, str]) -> str:
    """A short glossary of a table's columns."""
    return "<dl class='defs'>" + "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>"
                                           for k, v in items.items()) + "</dl>"


def intro(what: str, how: str, verdict: str) -> str:
    """The opening block every page starts with: what was run, how to read it, one verdict sentence."""
    return (f"<div class='intro'><p><b>What was run.</b> {what}</p><p><b>How to read it.</b> {how}</p>"
            f"<p class='verdict'><b>Verdict.</b> {verdict}</p></div>")


def video_tag(src: str, caption: str) -> str:
    """A video linked by its path relative to the page (MP4 files stay beside the page, not inside it)."""
    return (f"<figure class='video'><video src='{html.escape(src)}' controls muted loop playsinline preload='metadata' "
            f"width='480'></video><figcaption>{html.escape(caption)}</figcaption></figure>")


def video_grid(videos: list[tuple[str, str]]) -> str:
    return "<div class='videos'>" + "".join(video_tag(s, c) for s, c in videos) + "</div>"


def page(title: str, sections: list[tuple[str, str]], lead: str = "") -> str:
    css = ("body{font-family:system-ui,sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;line-height:1.4}"
           "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #bbb;padding:4px 8px;text-align:right}"
           "th{background:#eee}caption{text-align:left;font-style:italic;padding:2px}code{background:#f4f4f4;padding:1px 3px}"
           ".intro{background:#f6f8fa;border-left:4px solid #4a7;padding:0.3em 1em}.verdict{font-size:1.05em}"
           "dl.defs{display:grid;grid-template-columns:max-content auto;gap:2px 12px;font-size:0.92em}"
           "dl.defs dt{font-weight:bold}dl.defs dd{margin:0}.videos{display:flex;flex-wrap:wrap;gap:12px}"
           "figure.video{margin:0}figcaption{font-size:0.9em;max-width:480px}pre{background:#f6f6f6;padding:0.6em}")
    body = "".join(f"<h2>{html.escape(h)}</h2>{content}" for h, content in sections)
    return f"<!doctype html><html lang='en'><head><meta charset='utf-8'><title>{html.escape(title)}</title>" \
           f"<style>{css}</style></head><body><h1>{html.escape(title)}</h1>{lead}{body}</body></html>"
