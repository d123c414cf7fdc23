"""The thesis' regime on a GPU: the GoogLeNet PoseNet fine-tuned end to end, ID 0 and ID 6.

    python benchmarks/gpu_finetune.py [--scene chess] [--frame-scale 0.25] [--iterations 3000]
                                      [--seeds 0] [--batch-size 75] [--json]

Fine-tunes the whole network (``regime="finetune"``, backbone ``googlenet``, PoseNet's pooled
head, Adam 1e-4 constant, batch 75: the thesis' settings, fewer iterations so that it fits ten
minutes of one GPU) on the synthetic stand-in for a 7Scenes scene, and prints the figures of
``benchmarks/localise.py`` (ID 0, ID 6, mean pose, retrieval, pose oracle; test and novel splits)
plus the training seconds per run. GoogLeNet starts from the torchvision state dict at
``$GEOLOSS_GOOGLENET_WEIGHTS`` if set (no weights ship here), else from random weights, which the
output says. Without CUDA it refuses to start unless ``--allow-cpu`` is given (then use a tiny
``--iterations``: it is a check that the script runs, not a measurement).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

from geoloss.config import RunConfig
from geoloss.experiments import data, regression

sys.path.insert(0, os.path.dirname(__file__))
from localise import _figures  # noqa: E402  (same figures as the CPU benchmark)


def main() -> None:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="chess")
    ap.add_argument("--frame-scale", type=float, default=0.25)
    ap.add_argument("--iterations", type=int, default=3000)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--batch-size", type=int, default=75)
    ap.add_argument("--allow-cpu", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if not torch.cuda.is_available() and not args.allow_cpu:
        sys.exit("gpu_finetune.py: no CUDA device (pass --allow-cpu for a smoke run)")

    t0 = time.perf_counter()
    dataset = data.resolve_dataset(args.scene, "book", frame_scale=args.frame_scale)
    base = RunConfig(dataset=str(dataset), regime="finetune", backbone="googlenet", head="posenet",
                     iterations=args.iterations, batch_size=args.batch_size, lr=1e-4,
                     lr_schedule="constant")
    results = regression.run_study(regression.study(base, ["0", "6"], args.seeds),
                                   progress=not args.json)
    # the baselines read the heads regime's Lite0 features (retrieval's descriptor)
    lookup = RunConfig(dataset=str(dataset))
    report = _figures(results, lookup, "test")
    if data.has_split(dataset, "novel"):
        report["novel"] = _figures(results, lookup, "novel")
    report.update({
        "device": torch.cuda.get_device_name(0) if torch.cuda.is_available() else "cpu",
        "googlenet_weights": os.environ.get("GEOLOSS_GOOGLENET_WEIGHTS") or "random init",
        "iterations": args.iterations, "train_seconds": float(results["train_seconds"].mean()),
        "total_seconds": round(time.perf_counter() - t0, 1),
    })
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        print(f"{report['device']}, GoogLeNet from {report['googlenet_weights']}, "
              f"{args.iterations} iterations ({report['train_seconds']:.0f} s a run): ID 0 "
              f"{report['id0_m']:.3f} m / {report['id0_deg']:.2f}°, ID 6 {report['id6_m']:.3f} m / "
              f"{report['id6_deg']:.2f}°; retrieval {report['retrieval_m']:.3f} m / "
              f"{report['retrieval_deg']:.2f}°, mean pose {report['mean_pose_m']:.3f} m")


if __name__ == "__main__":
    main()
