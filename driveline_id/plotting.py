"""The one way drvid gets matplotlib: the Agg backend (files, no display), imported when
a plot is drawn so that commands which draw none never pay for it."""

from __future__ import annotations

from typing import Any


def pyplot() -> Any:
    """``matplotlib.pyplot`` on the Agg backend."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


#: the look of every HTML page drvid writes (validation and diagnosis reports)
PAGE_STYLE = ("body{font-family:sans-serif;margin:2em auto;max-width:1100px}"
              "table{border-collapse:collapse;margin:1em 0}"
              "td,th{border:1px solid #bbb;padding:3px 8px;text-align:right}"
              "th:first-child,td:first-child{text-align:left}"
              ".pass{background:#dfd}.fail{background:#fdd}img{max-width:100%}"
              "pre{background:#f4f4f4;padding:1em;overflow-x:auto;white-space:pre-wrap}")


def html_document(title: str, body: str) -> str:
    """A self-contained HTML page: ``title`` as its title and heading, ``body`` below."""
    import html

    t = html.escape(title)
    return (f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>{t}</title>"
            f"<style>{PAGE_STYLE}</style></head><body>\n<h1>{t}</h1>\n{body}\n</body></html>\n")


def embedded_png(data: bytes, alt: str, caption: str | None = None) -> str:
    """An ``<img>`` carrying the PNG ``data`` itself (base64), in a figure if captioned."""
    import base64
    import html

    b64 = base64.b64encode(data).decode("ascii")
    img = f"<img alt='{html.escape(alt)}' src='data:image/png;base64,{b64}'>"
    if caption is None:
        return img
    return f"<figure>{img}<figcaption>{html.escape(caption)}</figcaption></figure>"
