"""Loader throughput vs training-step throughput (images/s), the heads and the finetune regime.

    python benchmarks/loader.py [--frames 150] [--batch-size 75] [--backbone efficientnet-lite0]
                                [--steps 8] [--finetune-steps 2] [--threads N]

A synthetic 7Scenes-layout scene (640×480 PNGs) is written to a temporary folder and its
PoseDataset frame cache built first (untimed), so the loader is timed with the cache warm:

* loader: ``ImageSet(PoseDataset(train=True, 256, 224, the backbone's normalisation)).batch``
  — random 224 crops, normalisation, stacking — what the finetune regime's trainer calls in
  its process each step (no worker processes); also ``FeatureSet.batch`` (the heads regime's
  loader, cached taps);
* heads step: ``HeadModel`` forward, loss ID 6, backward, Adam step on a batch of taps;
* finetune step: the same for the whole network on a batch of images (the loading excluded).

Ratio = loader images/s ÷ step images/s (target ≥ 3: the loader is not the bottleneck).
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from geoloss import datasets as ds
from geoloss import features as ft
from geoloss import geometry, losses, models
from geoloss.config import BACKBONES
from geoloss.train import FeatureSet, ImageSet, batch_indices


def write_scene(root: Path, n: int) -> None:
    """``n`` training frames and 2 test frames, smooth random colour fields with noise."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:480, 0:640] / 480.0
    for i in range(n + 2):
        seq = 1 if i < n else 2
        a = rng.uniform(0, 2 * np.pi, 3)
        rgb = 127 + 100 * np.sin(xx[..., None] * (3 + a) + yy[..., None] * (2 + a[::-1]) + a)
        rgb = np.clip(rgb + rng.normal(0, 8, rgb.shape), 0, 255).astype(np.uint8)
        q = geometry.canonical_quat(np.r_[1.0, rng.normal(0, 0.2, 3)])
        ds.write_7scenes_frame(root, seq, i, rgb, rng.normal(0, 1, 3), q)
    ds.write_7scenes_splits(root, train=[1], test=[2])


def timed(fn, steps: int, warmup: int = 1) -> float:
    """Median seconds of ``fn()`` over ``steps`` runs after ``warmup`` runs."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def step_fn(model, batch, loss, optimizer):
    x, p, q = batch

    def step() -> None:
        p_hat, q_hat = model(x)
        total, _ = loss(p_hat, q_hat, p, q)
        optimizer.zero_grad(set_to_none=True)
        total.backward()
        optimizer.step()

    return step


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=150)
    ap.add_argument("--batch-size", type=int, default=75)
    ap.add_argument("--backbone", default="efficientnet-lite0", choices=list(BACKBONES))
    ap.add_argument("--steps", type=int, default=8, help="timed loader and heads steps")
    ap.add_argument("--finetune-steps", type=int, default=2, help="timed finetune steps")
    ap.add_argument("--threads", type=int, default=None)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    b = args.batch_size
    print(f"{platform.machine()}, {os.cpu_count()} CPUs, torch {torch.__version__}, "
          f"{torch.get_num_threads()} threads; {args.backbone}, batch {b}, 256 → 224 crops")
    loss = losses.get(6)
    with tempfile.TemporaryDirectory(prefix="geoloss-loader-") as tmp:
        root = Path(tmp) / "scene"
        t0 = time.perf_counter()
        write_scene(root, args.frames)
        table = ds.read_dataset(root)
        dataset = ft.pose_dataset(table, args.backbone, True, 256, 224,
                                  cache_dir=Path(tmp) / "frames")
        print(f"setup (write {args.frames + 2} PNGs, build the frame cache): "
              f"{time.perf_counter() - t0:.1f} s")
        images = ImageSet(dataset)
        counter = iter(range(10**9))

        def load() -> tuple:
            step = next(counter)
            idx, epoch = batch_indices(len(images), b, step, 0)
            return images.batch(idx, epoch)

        loader_s = timed(load, args.steps)
        n = min(b, len(images))
        loader_rate = n / loader_s

        model = models.build(args.backbone, freeze_backbone=True, seed=0)
        gen = torch.Generator().manual_seed(0)
        c1, c2 = model.backbone.TAP_CHANNELS
        taps = (torch.randn(len(images), c1, 4, 4, generator=gen),
                torch.randn(len(images), c2, 4, 4, generator=gen),
                torch.randn(len(images), model.backbone.FEATURE_DIM, generator=gen))
        features = FeatureSet(taps, torch.from_numpy(dataset.p_N3), torch.from_numpy(dataset.q_N4))
        idx = np.arange(n)
        feature_rate = n / timed(lambda: features.batch(idx, 0), args.steps)
        heads = ft.HeadModel(model).train()
        opt = torch.optim.Adam(heads.parameters(), lr=1e-4)
        heads_rate = n / timed(step_fn(heads, features.batch(idx, 0), loss, opt), args.steps)

        full = models.build(args.backbone, freeze_backbone=False, seed=0).train()
        opt = torch.optim.Adam(full.parameters(), lr=1e-4)
        finetune_rate = n / timed(step_fn(full, load(), loss, opt), args.finetune_steps)

    print(f"{'':<44}{'images/s':>10}")
    print(f"{'loader: PoseDataset crops (ImageSet.batch)':<44}{loader_rate:>10.1f}")
    print(f"{'loader: cached taps (FeatureSet.batch)':<44}{feature_rate:>10.1f}")
    print(f"{'heads step (HeadModel, loss 6, Adam)':<44}{heads_rate:>10.1f}")
    print(f"{'finetune step (whole network, loss 6, Adam)':<44}{finetune_rate:>10.1f}")
    print(f"ratio image loader / finetune step: {loader_rate / finetune_rate:.1f} (target >= 3)")
    print(f"ratio image loader / heads step:    {loader_rate / heads_rate:.2f}")
    print(f"ratio taps loader / heads step:     {feature_rate / heads_rate:.1f} (target >= 3)")


if __name__ == "__main__":
    main()
