"""One HTML page from a Markdown report (the campaign, comparison, sensor-set and robustness
reports write their ``.md`` and this page of it side by side)."""

from __future__ import annotations

STYLE = ("body{font-family:sans-serif;max-width:1200px;margin:auto}"
         "table{border-collapse:collapse}td,th{border:1px solid #bbb;padding:3px 6px}"
         "img{max-width:100%}")
RIGHT_ALIGNED = "td,th{text-align:right}"


def markdown_page(title: str, md: str, numeric_tables: bool = True) -> str:
    """A standalone HTML page of ``md`` (Markdown with tables); ``numeric_tables`` right-aligns
    the table cells."""
    import markdown

    style = STYLE + (RIGHT_ALIGNED if numeric_tables else "")
    return ("<!doctype html><html><head><meta charset='utf-8'><title>hydraulic_ftc "
            f"{title}</title><style>{style}</style></head><body>"
            + markdown.markdown(md, extensions=["tables"]) + "</body></html>")
