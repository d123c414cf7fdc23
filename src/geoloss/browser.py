"""The built book as a reader's browser sees it: headless Chromium, its network cut off.

:func:`screenshot` and :func:`rendered_dom` render a page offline (anything it would fetch from
the network fails), :func:`network_requests` records every request a page makes to the network
(Chromium's own net log), :func:`broken_references` finds every local link, image and script of the
built book that does not resolve. ``make test`` installs Debian's ``chromium`` for them.
"""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

from geoloss.errors import GeolossError

__all__ = ["broken_references", "find_chromium", "network_requests", "rendered_dom", "screenshot"]

#: Chromium's headless flags: software rendering, no sandbox (CI runs as root) and an unreachable
#: proxy, so that anything a page would fetch from the network fails: what renders is offline
_CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars",
                   "--proxy-server=127.0.0.1:9", "--virtual-time-budget=20000",
                   "--disable-background-networking", "--disable-component-update", "--no-first-run",
                   "--disable-sync")


def find_chromium() -> str:
    """The headless browser's executable (Debian's ``chromium``; ``bash scripts/system-deps.sh
    chromium`` installs it, ``make test`` does)."""
    import shutil

    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    raise GeolossError("no headless Chromium on PATH: `bash scripts/system-deps.sh chromium` installs it")


def _chromium(*args: str, timeout_s: int = 180) -> subprocess.CompletedProcess:
    cmd = [find_chromium(), *_CHROMIUM_FLAGS, *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)


def screenshot(page: str | Path, png: str | Path, size: tuple[int, int] = (1280, 900)) -> Path:
    """A PNG of the HTML ``page`` as headless Chromium renders it offline (``size`` in px),
    written atomically; returns its path."""
    page, png = Path(page).resolve(), Path(png)
    if not page.is_file():
        raise GeolossError(f"{page}: no such page (build the book first: geoloss book)")
    png.parent.mkdir(parents=True, exist_ok=True)
    tmp = png.with_name(f".{png.stem}.{os.getpid()}.tmp.png")
    try:
        result = _chromium(f"--window-size={size[0]},{size[1]}", f"--screenshot={tmp}", page.as_uri())
        if not tmp.is_file():
            raise GeolossError(f"{page}: Chromium wrote no screenshot ({result.stderr.strip()[-300:]})")
        os.replace(tmp, png)
    finally:
        tmp.unlink(missing_ok=True)
    return png


def rendered_dom(page: str | Path) -> str:
    """The DOM of ``page`` after its scripts ran (MathJax typeset), as headless Chromium sees it
    offline. ``page`` is a file or a ``http://127.0.0.1:…`` URL (a local server, e.g. JupyterLab:
    Chromium reaches the loopback past its unreachable proxy)."""
    is_url = str(page).startswith(("http://", "https://"))
    page = str(page) if is_url else Path(page).resolve()
    result = _chromium("--dump-dom", page if is_url else page.as_uri())
    if result.returncode != 0 or "<html" not in result.stdout:
        raise GeolossError(f"{page}: Chromium could not render it ({result.stderr.strip()[-300:]})")
    return result.stdout


def network_requests(page: str | Path) -> list[str]:
    """Every URL the ``page`` asked the network for while it loaded and its scripts ran (offline:
    each request fails, but Chromium's net log records it). Local files and ``data:`` URIs are
    not network requests; the browser's own background requests (initiator "not an origin") are
    left out, so an empty list means the page reads fully offline."""
    import json
    import tempfile

    page = Path(page).resolve()
    if not page.is_file():
        raise GeolossError(f"{page}: no such page (build the book first: geoloss book)")
    with tempfile.TemporaryDirectory(prefix="geoloss-netlog-") as tmp:
        log = Path(tmp) / "net.json"
        result = _chromium(f"--log-net-log={log}", f"--user-data-dir={Path(tmp) / 'profile'}",
                           "--dump-dom", page.as_uri())
        if result.returncode != 0 or not log.is_file():
            raise GeolossError(f"{page}: Chromium could not render it ({result.stderr.strip()[-300:]})")
        text = log.read_text(errors="replace").rstrip().rstrip(",")
        # a net log cut short (Chromium killed at exit) lacks its closing brackets
        netlog = json.loads(text if text.endswith("}") and text.count("[") == text.count("]") else text + "]}")
    start_job = netlog["constants"]["logEventTypes"]["URL_REQUEST_START_JOB"]
    urls: list[str] = []
    for event in netlog["events"]:
        params = event.get("params") or {}
        if event.get("type") != start_job or "url" not in params:
            continue
        if params.get("initiator") == "not an origin" or params["url"].split(":", 1)[0] in ("file", "data", "blob"):
            continue
        if params["url"] not in urls:
            urls.append(params["url"])
    return urls


def broken_references(html_dir: str | Path) -> list[str]:
    """Every local link, image and script of the built book that does not resolve: ``"<page>:
    <what>"`` lines (empty: none). A link's ``#fragment`` must be an id on its target page; an
    image must be a local file or a ``data:`` URI, never a URL (the book is read offline)."""
    from html.parser import HTMLParser
    from urllib.parse import unquote, urlsplit

    html_dir = Path(html_dir)

    class Refs(HTMLParser):
        def __init__(self) -> None:
            super().__init__()
            self.ids: set[str] = set()
            self.refs: list[tuple[str, str]] = []

        def handle_starttag(self, tag, attrs):
            a = dict(attrs)
            if a.get("id"):
                self.ids.add(a["id"])
            if tag == "a" and a.get("href"):
                self.refs.append(("link", a["href"]))
            elif tag == "img" and a.get("src"):
                self.refs.append(("image", a["src"]))
            elif tag == "script" and a.get("src"):
                self.refs.append(("script", a["src"]))

    parsed: dict[Path, Refs] = {}

    def parse(path: Path) -> Refs:
        if path not in parsed:
            parser = Refs()
            parser.feed(path.read_text(errors="replace"))
            parsed[path] = parser
        return parsed[path]

    problems = []
    pages = [p for p in sorted(html_dir.rglob("*.html")) if "_static" not in p.parts]
    for page in pages:
        for kind, ref in parse(page).refs:
            url = urlsplit(ref)
            if url.scheme in ("http", "https", "mailto", "data", "javascript") or ref.startswith("//"):
                if kind == "image" and url.scheme in ("http", "https"):
                    problems.append(f"{page.relative_to(html_dir)}: image from the network {ref}")
                continue
            target = (page.parent / unquote(url.path)).resolve() if url.path else page
            if not target.exists():
                problems.append(f"{page.relative_to(html_dir)}: {kind} {ref} (no {target.name})")
            elif kind == "link" and url.fragment and target.suffix == ".html":
                if unquote(url.fragment) not in parse(target).ids:
                    problems.append(f"{page.relative_to(html_dir)}: link {ref} (no #{url.fragment})")
    return problems
