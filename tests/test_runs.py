"""The grid of runs: failures reported per run, local processes and a Dask cluster alike."""

import os
import signal
import threading
import time

import pandas as pd
import pytest

from geoloss.config import RunConfig
from geoloss.errors import GeolossError
from geoloss.experiments import regression as ex
from geoloss.experiments import runs

from conftest import write_tiny_scene

METRICS = ["median_position_m", "median_rotation_deg"]


def tiny(tmp_path, monkeypatch, cache="cache"):
    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / cache))
    root = tmp_path / "scene"
    if not root.exists():
        write_tiny_scene(root, 4, (64, 48), seed=0)
    return RunConfig(dataset=str(root), iterations=3, batch_size=4, short_side=40, crop=32)


def test_a_failed_run_is_reported_and_the_others_finish(tmp_path, monkeypatch):
    base = tiny(tmp_path, monkeypatch)
    # ID 0 has no θ: the run raises when its loss is built, the other two train
    configs = [base.for_loss("0", 0), base.for_loss("0", 1, theta="view"), base.for_loss("6", 0)]
    done, failed = runs.run_grid(configs, workers=1, progress=False)
    assert list(done["cell"]) == ["ID 0", "ID 6"] and list(done["seed"]) == [0, 0]
    assert failed.to_dict("records")[0]["cell"] == "ID 0 (theta=view)"
    assert failed["scene"].tolist() == ["scene"] and "has no option theta" in failed["error"][0]
    # a chapter needs every run: run_study names the failed ones in one line
    with pytest.raises(GeolossError, match=r"1 run\(s\) failed: scene ID 0 \(theta=view\) seed 1"):
        ex.run_study(configs, progress=False)


def test_runs_of_every_seed_share_one_cache_of_random_training_crops(tmp_path, monkeypatch):
    """With ``n_crops`` > 1 the crops are drawn once for the dataset (``regimes.CROP_SEED``), so
    the three seeds of a study read one feature entry: drawn per run seed, each run extracted its
    own crops on one core inside its worker (a book build lost 5 minutes to it in chapter 2.1)."""
    from dataclasses import replace

    base = replace(tiny(tmp_path, monkeypatch), n_crops=2)
    done, failed = runs.run_grid([base.for_loss("0", s) for s in (0, 1, 2)], workers=1, progress=False)
    assert len(done) == 3 and failed.empty
    entries = [p.name for p in (tmp_path / "cache" / "features").iterdir() if "-train-" in p.name]
    assert len(entries) == 1, entries
    # and the cache key of such a run says so (a run of the per-seed crops is not reused)
    key, _ = runs.run_key(base.for_loss("0", 1), runs.read_table(base.dataset))
    assert key["crop_seed"] == 0 and "crop_seed" not in runs.run_key(replace(base, n_crops=1), runs.read_table(base.dataset))[0]


def test_a_dask_task_key_names_the_run_and_differs_per_config(tmp_path, monkeypatch):
    base = tiny(tmp_path, monkeypatch)
    a, b = base.for_loss("6", 0), base.for_loss("6", 0, theta="position")
    assert runs.task_key(a).startswith("run-scene-6-seed0-") and runs.task_key(a) != runs.task_key(b)
    assert runs.task_key(a) == runs.task_key(base.for_loss("6", 0))


@pytest.mark.slow
def test_a_grid_on_a_dask_cluster_survives_a_killed_worker(tmp_path, monkeypatch):
    """A LocalCluster of two worker processes; the worker training the long run is SIGKILLed
    mid-run. Its task is rescheduled, and every run ends with the numbers of a serial grid
    (runs are seeded and their cache entries written atomically)."""
    distributed = pytest.importorskip("distributed")
    base = tiny(tmp_path, monkeypatch, cache="serial")
    configs = [base.for_loss("0", 0, iterations=150), base.for_loss("6", 0), base.for_loss("0", 1)]
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # as a Dask task computes: then the numbers can be compared exactly
    try:
        serial, _ = runs.run_grid(configs, workers=1, progress=False)
    finally:
        torch.set_num_threads(threads)

    monkeypatch.setenv("GEOLOSS_CACHE", str(tmp_path / "dask"))
    # as run_grid does: the workers then only train. On one thread, as the serial grid extracted
    # its features: a convolution's float sums depend on the thread count (rounding-level), and
    # the claim here is about rescheduling, not about threads
    torch.set_num_threads(1)
    try:
        runs.prepare_features(base)
    finally:
        torch.set_num_threads(threads)
    killed = []
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None, silence_logs=50) as cluster, \
            distributed.Client(cluster) as client:
        long_key = runs.task_key(configs[0])

        def kill_the_long_run():
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not killed:
                for address, keys in client.processing().items():
                    if long_key in keys:
                        time.sleep(0.5)  # well inside its training
                        pid = client.run(os.getpid, workers=[address])[address]
                        os.kill(pid, signal.SIGKILL)
                        killed.append(address)
                        return
                time.sleep(0.05)

        killer = threading.Thread(target=kill_the_long_run, daemon=True)
        killer.start()
        done, failed = runs.run_grid(configs, scheduler=client, progress=False)
        killer.join(timeout=5)
    assert killed, "the long run finished before its worker could be killed"
    assert failed.empty
    pd.testing.assert_frame_equal(done[METRICS], serial[METRICS])


def test_the_benchmark_grid_trains_every_method_and_names_failures(tmp_path, monkeypatch, capsys):
    from geoloss import cli
    from geoloss.benchmark_cli import _METHODS, _STRUCTURE
    from geoloss.experiments import benchmark

    assert set(_METHODS) == set(benchmark.METHODS)  # the CLI's choices, without importing torch
    assert _STRUCTURE == benchmark.STRUCTURE
    base = tiny(tmp_path, monkeypatch)
    grid = benchmark.benchmark_grid({"tiny": base.dataset}, ["posenet", "geometric", "lstm"], [0, 1], base)
    assert [(m, c.loss_id, c.head, c.seed) for _, m, c in grid[:3]] == [
        ("posenet", "0", "posenet", 0), ("posenet", "0", "posenet", 1), ("geometric", "learned", "posenet", 0)]
    assert grid[-1][2].head == "lstm"
    with pytest.raises(ValueError, match="unknown method resnet; known: posenet"):
        benchmark.benchmark_grid({"tiny": base.dataset}, ["resnet"], [0], base)
    runs_, failed = benchmark.run_benchmark({"tiny": base.dataset}, ["posenet", "geometric"], [0],
                                            base, progress=False)
    assert failed.empty and list(runs_["method"]) == ["posenet", "geometric"]
    table = benchmark.median_table(runs_)
    assert table.loc[("tiny", "geometric"), "seeds"] == 1
    cost = benchmark.cost_table(runs_, base, batch_sizes=(1, 2), n_runs=2)
    assert list(cost.index) == ["posenet", "geometric"]
    assert (cost["inference ms/frame (batch 1)"] > 0).all() and (cost["model MB"] > 1).all()
    assert cost.loc["posenet", "training s (mean)"] == pytest.approx(runs_["train_seconds"][0])
    # the two losses train one network: measured once, the same figures on both rows
    assert cost.loc["posenet", "network"] == cost.loc["geometric", "network"]
    for column in ("inference ms/frame (batch 1)", "training MiB (batch 32)", "model MB"):
        assert cost.loc["posenet", column] == cost.loc["geometric", column]
    # the cost of a chapter trained on several crops a frame (the book's 2.3): the full model it
    # times is built for the finetune regime, which has no crops in a cache (it once raised)
    from dataclasses import replace

    crops = benchmark.cost_table(runs_.iloc[:1], replace(base, n_crops=3), methods=["posenet"],
                                 batch_sizes=(1,), n_runs=1)
    assert list(crops.index) == ["posenet"] and crops.loc["posenet", "model MB"] > 1
    # the CLI: the same grid (cached now), printed per scene and method; --csv keeps the runs
    # (the cpu preset, PoseNet's β, each of its other fields overridden by a flag)
    code = cli.main(["benchmark", base.dataset, "--methods", "posenet", "geometric", "--seeds", "0",
                     "--preset", "cpu", "--iterations", "3", "--batch-size", "4", "--head", "posenet",
                     "--no-start-at-mean", "--lr", "1e-4", "--lr-schedule", "constant",
                     "--weight-decay", "0", "--short-side", "40", "--crop", "32", "--quiet",
                     "--csv", str(tmp_path / "runs.csv")])
    out = capsys.readouterr().out
    assert code == 0 and "geometric" in out and "median position m" in out
    printed = pd.read_csv(tmp_path / "runs.csv")
    assert list(printed["median_position_m"]) == list(runs_["median_position_m"])  # the cached runs
