"""``geoloss scenes list`` and ``geoloss scenes render SCENE --profile book`` (see :mod:`geoloss.scenes.suite`)."""

from __future__ import annotations

import argparse
from typing import Any

from geoloss.profiles import profile_names
from geoloss.scenes.suite import render_scene, suite_table


def _cmd_list(args: argparse.Namespace) -> int:
    rows = suite_table(args.profile)
    cols = list(rows[0])
    widths = [max(len(c), *(len(str(r[c])) for r in rows)) for c in cols]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for r in rows:
        print("  ".join(str(r[c]).ljust(w) for c, w in zip(cols, widths, strict=True)))
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    path = render_scene(args.scene, args.profile, seed=args.seed, out=args.out, workers=args.workers,
                        progress=not args.quiet, shadows=args.shadows)
    print(path)
    return 0


def add_subcommand(subparsers: Any) -> None:
    """Add ``scenes`` with ``list`` and ``render`` to the ``geoloss`` parser."""
    p = subparsers.add_parser("scenes", help="procedural scenes: list them, render them (7Scenes layout)")
    sub = p.add_subparsers(dest="scenes_command", metavar="ACTION")
    ls = sub.add_parser("list", help="the scene suite with the thesis' extents and train/test counts")
    ls.add_argument("--profile", choices=profile_names(), default=None,
                    help="also show the counts and resolution rendered at this profile")
    ls.set_defaults(func=_cmd_list)
    r = sub.add_parser("render", help="render a scene into the step cache (prints the folder)")
    r.add_argument("scene", help="scene name (see `geoloss scenes list`)")
    r.add_argument("--profile", choices=profile_names(), default="smoke")
    r.add_argument("--seed", type=int, default=0, help="scene and trajectory seed (default 0)")
    r.add_argument("--out", default=None, help="also copy the result to this folder (replaced)")
    r.add_argument("--workers", type=int, default=None, help="render processes (default: CPU count)")
    sh = r.add_mutually_exclusive_group()
    sh.add_argument("--shadows", dest="shadows", action="store_true", default=None,
                    help="cast shadow rays (default: only at the paper profile)")
    sh.add_argument("--no-shadows", dest="shadows", action="store_false", help="no shadow rays (faster)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=_cmd_render)
    p.set_defaults(func=lambda a: (p.print_help(), 0)[1])
