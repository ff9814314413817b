"""The report as one self-contained web page: ``report/index.html`` with the scorecard first,
then a section per case (its tables and figures), every figure embedded, links to the
Markdown and CSV files beside it. Opens offline in any browser, no server."""
from __future__ import annotations

import base64
import html
import re
from pathlib import Path

from shiftbench.markup import clean_html, inside

STYLE = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 80em; padding: 0 1em;
       color: #222; line-height: 1.4; }
table { border-collapse: collapse; margin: 1em 0; font-size: 0.85em; display: block;
        overflow-x: auto; }
th, td { border: 1px solid #ccc; padding: 0.25em 0.5em; text-align: right; white-space: nowrap; }
th { background: #f2f2f2; position: sticky; top: 0; }
td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; height: auto; display: block; margin: 1em 0; }
nav a { margin-right: 1em; }
code { background: #f5f5f5; padding: 0 0.2em; }
"""


def _markdown(text: str) -> str:
    """Markdown as HTML, cleaned (shiftbench.markup): what a plugin or a received table put
    in the text shows as text, never runs."""
    import markdown
    return clean_html(markdown.markdown(text, extensions=["tables", "fenced_code"]))


def _figure_links(folder: Path, prefix: str, name: str) -> str:
    """Links to a figure's files: the PNG, and the PDF where the report wrote one."""
    exts = ["png"] + (["pdf"] if (folder / f"{name}.pdf").exists() else [])
    return " · ".join(f'<a href="{prefix}{name}.{e}">{html.escape(name)}.{e}</a>' for e in exts)


def _embed_images(page: str, folder: Path, embed: bool = True) -> str:
    """Every <img> of a PNG file inside ``folder`` becomes a data: URI (``embed``) or stays
    a link; an image from anywhere else (``..``, an absolute path, a URL, a link that leads
    out) is removed and its alt text left. A missing file inside is left as it is: the page
    test reports it."""
    def one(match):
        tag, src = match.group(0), html.unescape(match.group(1))
        path = None if "://" in src or src.startswith("data:") else inside(folder, src)
        if path is None:
            alt = re.search(r'\balt="([^"]*)"', tag)
            return alt.group(1) if alt else ""
        if not embed or path.suffix != ".png" or not path.is_file():
            return tag
        data = base64.b64encode(path.read_bytes()).decode("ascii")
        a, b = match.start(1) - match.start(), match.end(1) - match.start()
        return f"{tag[:a]}data:image/png;base64,{data}{tag[b:]}"
    return re.sub(r'<img\b[^>]*?\bsrc="([^"]*)"[^>]*>', one, page)


def _body(path: Path, link_prefix: str) -> str:
    """A Markdown file of the report as HTML, its first heading dropped, its relative links
    and images pointing where they are from the report folder."""
    text = path.read_text()
    text = re.sub(r"\A# .*\n", "", text)
    text = re.sub(r"\]\((?!https?:|/|#)([^)]+)\)", lambda m: f"]({link_prefix}{m.group(1)})", text)
    return _markdown(text)


#: the most figure bytes a page embeds when asked to decide (embed=None): base64 makes it a
#: third more, so the page stays under 5 MB and opens at once
EMBED_LIMIT = 3_500_000


def write(out: Path, title: str, sections: list[tuple], embed: bool | None = True) -> Path:
    """``out``/index.html from the report's files. ``sections``: (case, description, its
    folder, its figure names[, its own tables as (file stem, title)]) in report order; the
    scorecard (``out``/scorecard.md) and the
    index's header (``out``/index.md up to its first case) come first. ``embed``: the
    figures inside the page (one file to send); False links the PNG files beside it (a page
    that stays small, e.g. for reports kept in a repository); None embeds them when they
    total at most EMBED_LIMIT bytes, else links them."""
    if embed is None:
        sizes = [(folder / f"{f}.png").stat().st_size for _, _, folder, figures, *_ in sections
                 for f in figures if (folder / f"{f}.png").is_file()]
        embed = sum(sizes) <= EMBED_LIMIT
    parts = [f"<h1>{html.escape(title)}</h1>"]
    nav = ['<a href="#scorecard">scorecard</a>'] if (out / "scorecard.md").exists() else []
    nav += [f'<a href="#{html.escape(case)}">{html.escape(case)}</a>' for case, *_ in sections]
    parts.append("<nav>" + "".join(nav) + "</nav>")
    index = (out / "index.md").read_text() if (out / "index.md").exists() else ""
    header = index.split("\n## ", 1)[0]
    parts.append(_markdown(re.sub(r"\A# .*\n", "", header)))
    if (out / "scorecard.md").exists():
        parts.append('<h2 id="scorecard">Scorecard</h2>'
                     + _body(out / "scorecard.md", "")
                     + '<p><a href="scorecard.md">scorecard.md</a> · '
                       '<a href="scorecard.csv">scorecard.csv</a></p>')
    for case, description, folder, figures, *own in sections:
        prefix = "" if folder == out else f"{folder.relative_to(out).as_posix()}/"
        parts.append(f'<h2 id="{html.escape(case)}">{html.escape(case)}</h2>'
                     f"<p>{html.escape(description)}</p>")
        for name, heading in (("accuracy", "Accuracy"), *(own[0] if own else ()),
                              ("relative_cpu", "Relative CPU time"), ("scaling", "Scaling")):
            if (folder / f"{name}.md").exists():
                parts.append(f"<h3>{html.escape(heading)}</h3>"
                             + _body(folder / f"{name}.md", prefix)
                             + f'<p><a href="{prefix}{name}.md">{name}.md</a> · '
                               f'<a href="{prefix}{name}.csv">{name}.csv</a></p>')
        if figures:
            parts.append("<h3>Figures</h3>" + "".join(
                f'<figure><img src="{prefix}{f}.png" alt="{html.escape(f)}" loading="lazy">'
                f'<figcaption>{_figure_links(folder, prefix, f)}</figcaption>'
                "</figure>" for f in figures))
    page = ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{STYLE}</style></head><body>"
            + "\n".join(parts) + "</body></html>\n")
    path = out / "index.html"
    tmp = path.with_suffix(".html.tmp")
    tmp.write_text(_embed_images(page, out, embed))
    tmp.replace(path)
    return path
