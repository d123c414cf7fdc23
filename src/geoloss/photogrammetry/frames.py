"""Frames: every k-th frame of a video, image folders gathered as one image root of sequences.

* :func:`extract_frames` — every ``k``-th frame of a video (PyAV), optionally the sharpest of each
  window of ``k`` and a rejection of blurred frames (:func:`sharpness`, variance of the Laplacian).
* :func:`prepare_images` — videos and image folders as one image root: one sub-folder (= one
  *sequence*) per input; image folders are linked in as they are.
* :func:`image_files` / :func:`image_names` — the colour frames of a folder or an image root, by
  the layout's own naming (a 7Scenes folder's ``*.color.png``, never its ``*.depth.png``).
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from geoloss.datasets.sevenscenes import is_colour_frame
from geoloss.errors import DataError
from geoloss.photogrammetry.log import say

__all__ = ["IMAGE_SUFFIXES", "VIDEO_SUFFIXES", "check_same_size", "extract_frames", "image_files",
           "image_names", "prepare_images", "sequence_of", "sharpness"]

VIDEO_SUFFIXES = (".mp4", ".mov", ".avi", ".mkv", ".m4v", ".webm")
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def sharpness(rgb: np.ndarray) -> float:
    """Variance of the Laplacian of the grey image (0..255 units²); low means blurred."""
    from scipy import ndimage

    img = np.asarray(rgb, dtype=np.float32)
    grey = img @ np.array([0.299, 0.587, 0.114], np.float32) if img.ndim == 3 else img
    return float(ndimage.laplace(grey).var())


def _decode(video: Path) -> Iterator[tuple[int, float, np.ndarray]]:
    """``(index, time_s, rgb)`` of every frame; DataError naming the video on a decoding error."""
    import av

    try:
        container = av.open(str(video))
    except (av.error.FFmpegError, OSError, ValueError) as err:
        raise DataError(f"[frames] cannot open the video ({err.__class__.__name__}: {err})",
                        path=video) from None
    with container:
        if not container.streams.video:
            raise DataError("[frames] the video has no frames (no video stream)", path=video)
        stream = container.streams.video[0]
        try:
            for i, frame in enumerate(container.decode(stream)):
                t = float(frame.time) if frame.time is not None else math.nan
                yield i, t, frame.to_ndarray(format="rgb24")
        except av.error.FFmpegError as err:
            raise DataError(f"[frames] decoding failed ({err})", path=video) from None


def extract_frames(video: str | Path, out_dir: str | Path, every: int = 5, sharpest: bool = False,
                   min_sharpness_ratio: float | None = None, max_frames: int | None = None,
                   overwrite: bool = False) -> Path:
    """Write every ``every``-th frame of ``video`` as ``out_dir/frame-XXXXXX.png``; returns ``out_dir``.

    The thesis kept every 5th frame of 50 fps video (10 frames per second). ``sharpest``: keep the
    sharpest frame of each window of ``every`` frames instead of the first. With
    ``min_sharpness_ratio = r`` a kept frame whose :func:`sharpness` is below ``r`` × the median of
    the kept frames is rejected as blurred. ``frames.csv`` lists every kept frame (source index,
    time in seconds, sharpness, whether it was rejected). Finished output (``frames.csv`` present)
    is reused unless ``overwrite``. Raises :class:`~geoloss.errors.DataError` naming the video for
    an unreadable file, a video without frames or frames of different sizes.
    """
    video, out_dir = Path(video), Path(out_dir)
    if every < 1:
        raise ValueError("every must be >= 1")
    if (out_dir / "frames.csv").is_file() and not overwrite:
        return out_dir
    if not video.is_file():
        raise DataError("[frames] the video does not exist", path=video)
    from PIL import Image

    tmp = out_dir.with_name(f".{out_dir.name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    rows: list[dict[str, Any]] = []
    size = None
    window: list[tuple[int, float, np.ndarray, float]] = []

    def flush() -> None:
        if not window:
            return
        best = max(window, key=lambda w: w[3]) if sharpest else window[0]
        i, t, rgb, s = best
        name = f"frame-{len(rows):06d}.png"
        Image.fromarray(rgb).save(tmp / name)
        rows.append({"image": name, "source_frame": i, "time_s": t, "sharpness": s})
        window.clear()

    try:
        for i, t, rgb in _decode(video):
            if size is None:
                size = rgb.shape[:2]
            elif rgb.shape[:2] != size:
                raise DataError(f"[frames] frame {i} is {rgb.shape[1]}x{rgb.shape[0]}, the first was "
                                f"{size[1]}x{size[0]}: frames of different sizes", path=video)
            if not sharpest and i % every:
                continue
            window.append((i, t, rgb, sharpness(rgb)))
            if not sharpest or len(window) == every:
                flush()
            if max_frames is not None and len(rows) >= max_frames:
                break
        flush()
        if not rows:
            raise DataError("[frames] the video has no frames", path=video)
        if min_sharpness_ratio is not None:
            median = float(np.median([r["sharpness"] for r in rows]))
            for r in rows:
                r["rejected"] = r["sharpness"] < min_sharpness_ratio * median
                if r["rejected"]:
                    (tmp / r["image"]).unlink()
            if all(r["rejected"] for r in rows):
                raise DataError("[frames] every frame was rejected as blurred", path=video)
        import pandas as pd

        pd.DataFrame(rows).to_csv(tmp / "frames.csv", index=False)
        if out_dir.exists():
            shutil.rmtree(out_dir)
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        os.replace(tmp, out_dir)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out_dir


def _images_of(names: Sequence[str]) -> list[str]:
    """The colour frames among file names: images, and in a 7Scenes-style folder (``*.color.png``
    beside ``*.depth.png``) only the colour ones, by the layout's own naming."""
    images = [n for n in names if Path(n).suffix.lower() in IMAGE_SUFFIXES]
    if any(is_colour_frame(n) for n in images):
        return [n for n in images if is_colour_frame(n)]
    return [n for n in images if not n.endswith(".depth.png")]


def image_files(folder: Path) -> list[Path]:
    """The colour frames of a folder, sorted (depth maps of a 7Scenes-layout folder are not)."""
    return sorted(folder / n for n in _images_of([p.name for p in folder.iterdir() if p.is_file()]))


def check_same_size(images: Sequence[Path], stage: str = "images",
                    labels: Sequence[str | Path] | None = None) -> tuple[int, int]:
    """``(width, height)`` shared by all ``images``; DataError naming the first that differs
    (as ``labels[i]``, e.g. the user's own file rather than a link to it)."""
    from PIL import Image, UnidentifiedImageError

    labels = list(images) if labels is None else list(labels)
    size = None
    for img, label in zip(images, labels, strict=True):
        try:
            with Image.open(img) as im:
                s = im.size
        except (UnidentifiedImageError, OSError) as err:
            raise DataError(f"[{stage}] cannot read the image ({err})", path=label) from None
        if size is None:
            size = s
        elif s != size:
            raise DataError(f"[{stage}] image is {s[0]}x{s[1]} but {labels[0]} is "
                            f"{size[0]}x{size[1]}: one shared camera needs frames of one size",
                            path=label)
    if size is None:
        raise DataError(f"[{stage}] no images")
    return size


def prepare_images(inputs: Sequence[str | Path], out_dir: str | Path, every: int = 5,
                   sharpest: bool = False, min_sharpness_ratio: float | None = None,
                   max_frames: int | None = None, progress: bool = False) -> Path:
    """Gather videos and image folders as one image root: one sub-folder (= sequence) per input.

    A video ``a/b/room1.mp4`` becomes ``out_dir/room1/frame-XXXXXX.png`` (:func:`extract_frames`);
    an image folder is linked as ``out_dir/<folder name>``; a folder whose sub-folders hold the
    images (e.g. ``seq-01/``, ``seq-02/``) contributes each sub-folder. All images must have one
    size (one shared camera). Returns ``out_dir``.
    """
    out_dir = Path(out_dir)
    if not inputs:
        raise DataError("[images] no input videos or image folders")
    out_dir.mkdir(parents=True, exist_ok=True)
    images: list[Path] = []  # what SfM will read (links, extracted frames) ...
    labels: list[Path | str] = []  # ... and how to name each to the user
    created: list[Path] = []  # removed again if an input turns out bad: nothing half-written
    try:
        for item in map(Path, inputs):
            if item.is_file() and item.suffix.lower() in VIDEO_SUFFIXES:
                say(progress, f"frames from {item} (every {every}th)")
                target = out_dir / item.stem
                if not target.exists():
                    created.append(target)
                folder = extract_frames(item, target, every, sharpest, min_sharpness_ratio, max_frames)
                frames = image_files(folder)
                images += frames
                labels += [f"{item} (frame {k})" for k in range(len(frames))]
            elif item.is_dir():
                subs = [d for d in sorted(item.iterdir()) if d.is_dir() and image_files(d)]
                sources = [item] if image_files(item) else subs
                if not sources:
                    raise DataError("[images] the folder has no images (.png/.jpg) and no image "
                                    "sub-folders", path=item)
                for src in sources:
                    link = out_dir / src.name
                    if link.is_symlink() or link.exists():
                        if link.resolve() != src.resolve():
                            raise DataError(f"[images] two inputs are both called {src.name!r}", path=src)
                    else:
                        link.symlink_to(src.resolve(), target_is_directory=True)
                        created.append(link)
                    files = image_files(src)
                    images += [link / f.name for f in files]
                    labels += files
            elif item.is_file():
                raise DataError(f"[frames] not a video ({', '.join(VIDEO_SUFFIXES)}) or an image folder",
                                path=item)
            else:
                raise DataError("[images] does not exist", path=item)
        if not images:
            raise DataError("[images] the inputs hold no frames", path=out_dir)
        check_same_size(images, labels=labels)
    except BaseException:
        for path in created:
            if path.is_symlink() or path.is_file():
                path.unlink(missing_ok=True)
            else:
                shutil.rmtree(path, ignore_errors=True)
        raise
    return out_dir


def sequence_of(name: str) -> str:
    """The sequence of an image name: its first folder (``""`` for a flat image root)."""
    parts = Path(name).parts
    return parts[0] if len(parts) > 1 else ""


def image_names(image_dir: Path) -> list[str]:
    """Names (``seq/frame.png``, relative to ``image_dir``) of every colour frame under an image
    root, sorted; sequence folders may be links."""
    names = []
    for folder, dirs, files in os.walk(image_dir, followlinks=True):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        rel = Path(folder).relative_to(image_dir)
        names += [str(rel / f) for f in _images_of(files)]
    return sorted(names)
