"""Where a book build's time went: seconds per chapter, and the cells that dominate each.

Reads the executed chapters that ``geoloss book`` wrote (``book/chapters/*.ipynb`` by default):
papermill records every chapter's and every cell's wall time in the notebook's metadata, so the
table is the build's own measurement, not a re-run. Prints a Markdown table (chapter, profile,
seconds, when it ran in minutes from the first chapter's start — with ``geoloss book --jobs 2``
two chapters overlap —, the ``--top`` slowest cells with their first source line), the sum of
the chapters' seconds and the span from the first start to the last end (the build's wall
time without the install and the HTML).

    .venv/bin/python benchmarks/book_time.py                 # the checkout's last build
    .venv/bin/python benchmarks/book_time.py /tmp/clone/book/chapters --top 3
"""

from __future__ import annotations

import argparse
import json
import sys
from datetime import datetime
from pathlib import Path


def chapter_times(folder: Path, top: int = 2) -> list[dict]:
    """One record per executed chapter of ``folder``: name, profile, seconds, slowest cells."""
    rows = []
    for path in sorted(folder.glob("*.ipynb")):
        if path.name.startswith("."):  # a chapter being written (its temporary)
            continue
        try:
            notebook = json.loads(path.read_text())
        except (OSError, ValueError) as err:
            sys.exit(f"{path}: not a readable notebook ({err})")
        papermill = notebook.get("metadata", {}).get("papermill", {})
        if papermill.get("duration") is None:  # never executed by papermill
            continue
        cells = []
        for cell in notebook.get("cells", []):
            seconds = cell.get("metadata", {}).get("papermill", {}).get("duration")
            if cell.get("cell_type") == "code" and seconds:
                first = next((ln.strip() for ln in "".join(cell["source"]).splitlines()
                              if ln.strip() and not ln.lstrip().startswith("#")), "")
                cells.append((float(seconds), first[:70]))
        cells.sort(reverse=True)
        rows.append({"chapter": path.stem, "profile": papermill.get("parameters", {}).get("profile"),
                     "seconds": float(papermill["duration"]), "start": papermill.get("start_time"),
                     "end": papermill.get("end_time"),
                     "slowest": cells[:top]})
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("folder", nargs="?", default="book/chapters", type=Path,
                        help="the executed chapters (default: book/chapters)")
    parser.add_argument("--top", type=int, default=2, help="slowest cells shown per chapter")
    args = parser.parse_args(argv)
    if not args.folder.is_dir():
        sys.exit(f"{args.folder}: no such folder (run `geoloss book` first)")
    rows = sorted(chapter_times(args.folder, args.top), key=lambda r: r["end"] or "")
    if not rows:
        sys.exit(f"{args.folder}: no chapter executed by papermill")
    stamps = [(_time(r["start"]), _time(r["end"])) for r in rows]
    first = min((a for a, _ in stamps if a), default=None)
    print("| chapter | profile | seconds | ran (min) | slowest cells |")
    print("| --- | --- | ---: | --- | --- |")
    for r, (a, b) in zip(rows, stamps, strict=True):
        cells = "; ".join(f"{s:.0f} s `{src}`" for s, src in r["slowest"])
        ran = f"{(a - first) / 60:.1f}–{(b - first) / 60:.1f}" if first and a and b else ""
        print(f"| {r['chapter']} | {r['profile']} | {r['seconds']:.1f} | {ran} | {cells} |")
    total = sum(r["seconds"] for r in rows)
    ends = [b for _, b in stamps if b]
    span = f"{(max(ends) - first) / 60:.1f} min from the first start to the last end" if first and ends else ""
    print(f"| **all {len(rows)}** | | **{total:.0f} s = {total / 60:.1f} min** | {span} | |")
    return 0


def _time(stamp: str | None) -> float | None:
    """Seconds since the epoch of papermill's ISO time stamp (None when absent)."""
    return datetime.fromisoformat(stamp).timestamp() if stamp else None


if __name__ == "__main__":
    raise SystemExit(main())
