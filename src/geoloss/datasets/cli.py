"""``geoloss datasets {fetch,list,check}``."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from geoloss.datasets.fetch import fetch
from geoloss.datasets.layouts import discover, read_dataset
from geoloss.datasets.table import summarize, verify_files
from geoloss.paths import data_root

__all__ = ["add_subcommand"]


def _cmd_fetch(args: argparse.Namespace) -> int:
    out = fetch(args.dataset, args.scene, root=args.root, url=args.url, sha256=args.sha256,
                progress=not args.quiet, overwrite=args.overwrite)
    print(out)
    return 0


def _cmd_list(args: argparse.Namespace) -> int:
    root = Path(args.root) if args.root else data_root()
    found = discover(root)
    if found.empty:
        print(f"no datasets under {root}")
    else:
        print(found.to_string(index=False))
    return 0


def _cmd_check(args: argparse.Namespace) -> int:
    table = read_dataset(args.path, decode=args.decode)
    if not args.decode:  # a decoded file is whole; otherwise read every byte of every file
        verify_files(table)
    s = summarize(table)
    size = s.get("image_size")
    ex, ey, ez = s["extent_m"]
    print(f"{args.path}: {s.get('layout', '?')}, {s['n_frames']} frames "
          f"(train {s['n_train']}, test {s['n_test']}), {s['n_sequences']} sequences"
          + (f", images {size[0]}x{size[1]}" if size else ""))
    print(f"extent (m): x {ex:.3f}  y {ey:.3f}  z {ez:.3f}")
    return 0


def add_subcommand(subparsers: Any) -> None:
    """Add ``geoloss datasets {fetch,list,check}`` to the CLI."""
    parser = subparsers.add_parser("datasets", help="fetch, list and check pose datasets")
    sub = parser.add_subparsers(dest="datasets_command", metavar="ACTION")

    def _help(args: argparse.Namespace) -> int:
        parser.print_help()
        return 2

    parser.set_defaults(func=_help)

    p = sub.add_parser("fetch", help="download and extract a scene (7scenes or cambridge)")
    p.add_argument("dataset", choices=["7scenes", "cambridge"])
    p.add_argument("scene", help="e.g. chess, KingsCollege")
    p.add_argument("--root", default=None, help="data root (default: $GEOLOSS_DATA or data/)")
    p.add_argument("--url", default=None, help="archive URL (overrides the official one)")
    p.add_argument("--sha256", default=None, help="expected SHA-256 of the archive")
    p.add_argument("--overwrite", action="store_true", help="replace an existing scene folder")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=_cmd_fetch)

    p = sub.add_parser("list", help="datasets found under the data root")
    p.add_argument("--root", default=None, help="data root (default: $GEOLOSS_DATA or data/)")
    p.set_defaults(func=_cmd_list)

    p = sub.add_parser("check", help="read a scene folder and print its summary")
    p.add_argument("path", help="scene folder (7Scenes, Cambridge or COLMAP layout)")
    p.add_argument("--decode", action="store_true",
                   help="fully decode every image (slower; by default every file is checked whole "
                        "without decoding: PNG chunk CRCs, JPEG end markers)")
    p.set_defaults(func=_cmd_check)
