"""Chapter 3.3's goal over seeds: the chapter executed once per seed, its drive table read back.

    GEOLOSS_CACHE=<a cache with chapter 3.3's book run> \
        python benchmarks/chain_seeds.py [--seeds 0 1 2] [--profile book] [--localisers ...]

Issue 23's goal for a localiser built from the capture alone — ≥ 90 % of the goals and SPL ≥ 0.8
over ≥ 20 start–goal pairs, ≤ 0.10 m / 3° while driving — is judged in the chapter on one seed.
A seed draws the start–goal pairs, the robot-height training views, the network's training, the
filters' particles and the odometry's noise; the capture, its SfM run and the scan do not
depend on it (they come from the step cache after the first seed). Each seed is the chapter
as the book runs it (``geoloss book --only 3.3-video-to-robot -p seed=K``), here with only the
references and the goal's candidate driving (``--localisers``), in a copy of the book's folders
so that the checkout's executed chapter is left alone. Prints each seed's drive table and goal
sentence, then the spread over the seeds.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CHAPTER = "3.3-video-to-robot"
GOAL = "retrieval + refinement + odometry (particle filter)"


def drive_table(executed: Path):
    """The chapter's drive table (the HTML of its ``episodes_table`` display) and its goal sentence."""
    import nbformat
    import pandas as pd
    from bs4 import BeautifulSoup

    nb = nbformat.read(executed, as_version=4)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    html = next(o["data"]["text/html"] for o in outputs
                if "estimate_heading_deg" in o.get("data", {}).get("text/html", ""))
    rows = BeautifulSoup(html, "html.parser").find("table").find_all("tr")
    header = [th.get_text(strip=True) for th in rows[0].find_all("th")][1:]
    body = {tr.find("th").get_text(strip=True): [float(td.get_text(strip=True)) for td in tr.find_all("td")]
            for tr in rows[1:] if tr.find("td") is not None}
    goal = next(o["data"]["text/markdown"] for o in outputs
                if o.get("data", {}).get("text/markdown", "").startswith("The goal for"))
    return pd.DataFrame(body, index=header).T, goal


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--profile", default="book")
    parser.add_argument("--localisers", nargs="+",
                        default=["ground truth", "AMCL (reconstructed map)", GOAL])
    args = parser.parse_args(argv)

    import pandas as pd

    from geoloss import book

    tables, started = [], time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="chain-seeds-") as tmp:
        root = Path(tmp)
        (root / "notebooks").symlink_to(ROOT / "notebooks")
        (root / "src").symlink_to(ROOT / "src")
        shutil.copytree(ROOT / "book", root / "book", ignore=shutil.ignore_patterns("_build", "chapters", "_vendor"))
        layout = book.BookLayout(root)
        for seed in args.seeds:
            t0 = time.perf_counter()
            rows = book.execute_notebooks(args.profile, [CHAPTER], layout=layout, progress=False, force=True,
                                          overrides={"seed": seed, "localisers": args.localisers,
                                                     "full_localisers": args.localisers})
            if rows[0]["status"] != "executed":
                raise SystemExit(f"seed {seed}: the chapter failed: {rows[0].get('error')}")
            table, goal = drive_table(layout.chapters / f"{CHAPTER}.ipynb")
            print(f"\nseed {seed} ({time.perf_counter() - t0:.0f} s)\n{table.round(3).to_string()}\n{goal}", flush=True)
            tables.append(table.assign(seed=seed))
    every = pd.concat(tables).rename_axis("localiser").reset_index()
    spread = every.groupby("localiser", sort=False).agg(
        seeds=("seed", "size"), success_min=("success_rate", "min"), success_max=("success_rate", "max"),
        spl_min=("spl", "min"), spl_max=("spl", "max"), position_m_max=("estimate_error_m", "max"),
        heading_deg_max=("estimate_heading_deg", "max"))
    print(f"\nover seeds {args.seeds} ({time.perf_counter() - started:.0f} s):\n{spread.round(3).to_string()}")
    goal = every[every.localiser == GOAL]
    met = ((goal.success_rate >= 0.9) & (goal.spl >= 0.8) & (goal.episodes >= 20)
           & (goal.estimate_error_m <= 0.10) & (goal.estimate_heading_deg <= 3.0))
    print(f"the goal met on {int(met.sum())} of {len(goal)} seeds by {GOAL}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
