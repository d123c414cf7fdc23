"""Where a book build's time went: seconds per chapter, and the cells that dominate each.

Reads the executed chapters that ``geoloss book`` wrote (``book/chapters/*.ipynb`` by default):
papermill records every chapter's and every cell's wall time in the notebook's metadata, so the
table is the build's own measurement, not a re-run. Prints a Markdown table (chapter, profile,
seconds, the ``--top`` slowest cells with their first source line) and the total.

    .venv/bin/python benchmarks/book_time.py                 # the checkout's last build
    .venv/bin/python benchmarks/book_time.py /tmp/clone/book/chapters --top 3
"""

from __future__ import annotations

import argparse
import json
import sys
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
                     "seconds": float(papermill["duration"]), "end": papermill.get("end_time"),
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
    print("| chapter | profile | seconds | slowest cells |")
    print("| --- | --- | ---: | --- |")
    for r in rows:
        cells = "; ".join(f"{s:.0f} s `{src}`" for s, src in r["slowest"])
        print(f"| {r['chapter']} | {r['profile']} | {r['seconds']:.1f} | {cells} |")
    total = sum(r["seconds"] for r in rows)
    print(f"| **all {len(rows)}** | | **{total:.0f} s = {total / 60:.1f} min** | |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
