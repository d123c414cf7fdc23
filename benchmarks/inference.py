"""Inference speed and memory at batch 1: EfficientNet-Lite0 PoseNet beside GoogLeNet PoseNet.

    python benchmarks/inference.py [--size 224] [--runs 30] [--warmup 5] [--threads N]

Each model is measured in a fresh subprocess (so that one model's allocations do not hide
the other's peak memory): ``geoloss.evaluate.latency`` (ms per frame, median and 90th
percentile, frames/s = 1000 / median) of ``model.predict`` — the final regressor's pose, the
quantity the robot uses — on a 1×3×size×size input, then ``geoloss.evaluate.peak_memory``
(CPU: the rise of the peak resident set during a forward pass, first and warm). The target is
≥ 30 frames/s for Lite0 on 2 cores. The GoogLeNet backbone is randomly initialised (no weights
ship), which does not change its speed.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys

MODELS = {"posenet-efficientnet": "EfficientNet-Lite0 PoseNet",
          "posenet-googlenet": "GoogLeNet PoseNet"}


def measure(name: str, size: int, runs: int, warmup: int, threads: int | None) -> dict:
    import torch

    from geoloss import evaluate as ev
    from geoloss import models

    if threads:
        torch.set_num_threads(threads)
    torch.manual_seed(0)
    model = models.build(name).eval()
    shape = (1, 3, size, size)
    out = ev.latency(model, shape, n_warmup=warmup, n_runs=runs)
    mem = ev.peak_memory(model, shape, n_runs=3)
    out.update(peak_mib=mem["peak_bytes"] / 2**20,
               peak_warm_mib=(mem["peak_warm_bytes"] or 0) / 2**20,
               param_mib=mem["param_bytes"] / 2**20, memory_method=mem["method"],
               n_params=sum(p.numel() for p in model.parameters()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=224, help="input side (px)")
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--threads", type=int, default=None, help="torch threads (default: torch's)")
    ap.add_argument("--one", default=None, help=argparse.SUPPRESS)  # the subprocess' model
    args = ap.parse_args()
    if args.one:
        print(json.dumps(measure(args.one, args.size, args.runs, args.warmup, args.threads)))
        return
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, "
          f"python {platform.python_version()}; batch 1, {args.size}x{args.size}, "
          f"{args.runs} timed runs after {args.warmup} warm-up")
    header = (f"{'model':<28}{'threads':>8}{'ms/frame':>10}{'p90 ms':>9}{'frames/s':>10}"
              f"{'peak MiB':>10}{'warm MiB':>10}{'params MiB':>12}")
    print(header)
    for name, label in MODELS.items():
        cmd = [sys.executable, __file__, "--one", name, "--size", str(args.size),
               "--runs", str(args.runs), "--warmup", str(args.warmup)]
        if args.threads:
            cmd += ["--threads", str(args.threads)]
        res = json.loads(subprocess.run(cmd, check=True, capture_output=True,
                                        text=True).stdout.strip().splitlines()[-1])
        print(f"{label:<28}{res['threads']:>8}{res['ms_per_frame_median']:>10.1f}"
              f"{res['ms_per_frame_p90']:>9.1f}{res['frames_per_s']:>10.1f}"
              f"{res['peak_mib']:>10.1f}{res['peak_warm_mib']:>10.1f}{res['param_mib']:>12.1f}")
    print(f"memory: {res['memory_method']}; Lite0 target: >= 30 frames/s")


if __name__ == "__main__":
    main()
