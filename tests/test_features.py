"""The feature cache, the heads regime and the `geoloss train` / `geoloss evaluate` commands."""

import json
import os
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
import torch

from geoloss import cli, models
from geoloss import datasets as ds
from geoloss import evaluate as ev
from geoloss import features as ft
from geoloss import regimes as rg
from geoloss import train as tr
from geoloss.config import RunConfig, preprocessing
from geoloss.errors import GeolossError
from geoloss.models import Taps, efficientnet

from conftest import write_tiny_scene

torch.set_num_threads(1)

W, H, N_FRAMES = 64, 48, 4  # frames per sequence; sequence 1 trains, 2 tests
SHORT, CROP = 48, 32  # frames resized to 64×48, 32×32 crops: the backbones accept them


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("data") / "chess"
    write_tiny_scene(root, N_FRAMES, (W, H))
    return root


@pytest.fixture
def cache(isolated_cache):
    return isolated_cache


@pytest.fixture
def lite0(lite0_regressor):
    return lite0_regressor


def test_lite0_input_is_its_own_preprocessing(scene, tmp_path):
    table = ds.read_dataset(scene)
    raw = ds.PoseDataset.from_table(table, False, SHORT, CROP, mean=None, cache_dir=tmp_path)
    lite = ft.pose_dataset(table, "efficientnet-lite0", False, SHORT, CROP, cache_dir=tmp_path)
    x_raw, x = raw[1][0], lite[1][0]
    assert float(x_raw.max()) > 200  # raw 0..255 RGB
    torch.testing.assert_close(x, efficientnet.preprocess(x_raw), rtol=0, atol=1e-6)
    # GoogLeNet: PoseNet's input, the training frames' mean image subtracted.
    goog = ft.pose_dataset(table, "googlenet", True, SHORT, CROP, cache_dir=tmp_path)
    assert goog.mean_3HW is not None and goog.mean_3HW.shape == (3, SHORT, W)
    with pytest.raises(ValueError, match="unknown backbone"):
        preprocessing("resnet")


def test_build_model_is_seeded_and_fingerprinted():
    a, b, c = (models.build("googlenet", seed=s) for s in (3, 3, 4))
    assert ft.weights_fingerprint(a) == ft.weights_fingerprint(b)
    assert ft.weights_fingerprint(a.backbone) != ft.weights_fingerprint(c.backbone)
    with torch.no_grad():
        a.heads.final.fc.bias[0] += 1e-3
    assert ft.weights_fingerprint(a) != ft.weights_fingerprint(b)
    assert ft.weights_fingerprint(a.backbone) == ft.weights_fingerprint(b.backbone)


def test_extract_features_caches_on_disk(scene, cache, lite0, monkeypatch):
    table = ds.read_dataset(scene)
    calls = []
    real = type(lite0).features

    def counting(self, x):
        calls.append(len(x))
        return real(self, x)

    monkeypatch.setattr(type(lite0), "features", counting)
    lite0.train()
    f = ft.extract_features(lite0, table, "test", SHORT, CROP, batch_size=3, progress=False)
    assert calls == [3, 1] and lite0.training and not lite0.backbone.training  # mode restored
    assert [tuple(t.shape) for t in f.taps] == [(4, 80, 4, 4), (4, 112, 4, 4), (4, 1280)]
    np.testing.assert_array_equal(f.rows_N, [4, 5, 6, 7])
    p, q = ds.poses_of(table)
    np.testing.assert_allclose(f.p_N3.numpy(), p[4:], rtol=1e-6)
    np.testing.assert_allclose(f.q_N4.numpy(), q[4:], rtol=1e-6)
    # The cached taps are the eval-mode backbone's on the centre crops (batches of 3 + 1 here,
    # of 4 below: float sums differ in the last bits).
    images = ft.pose_dataset(table, "efficientnet-lite0", False, SHORT, CROP, split="test",
                             cache_dir=cache / "frames")
    lite0.eval()
    with torch.no_grad():
        direct = real(lite0, torch.stack([images[i][0] for i in range(4)]))
    for a, b in zip(f.taps, direct, strict=True):
        torch.testing.assert_close(a, b, rtol=1e-3, atol=1e-4)
    # Second call: from disk, the backbone is not run.
    calls.clear()
    again = ft.extract_features(lite0, table, "test", SHORT, CROP, progress=False)
    assert calls == [] and again.path == f.path
    for a, b in zip(again.taps, f.taps, strict=True):
        assert torch.equal(a, b)
    # Another crop size, or a touched image, is another entry.
    ft.extract_features(lite0, table, "test", SHORT, CROP - 8, progress=False)
    assert calls == [4]
    img = table["image"].iloc[5]
    st = os.stat(img)
    os.utime(img, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))
    changed = ft.extract_features(lite0, table, "test", SHORT, CROP, progress=False)
    assert calls == [4, 4] and changed.path != f.path


def test_random_crops_augment_training_frames(scene, cache, lite0):
    table = ds.read_dataset(scene)
    centre = ft.extract_features(lite0, table, "train", SHORT, CROP, progress=False)
    f = ft.extract_features(lite0, table, "train", SHORT, CROP, progress=False, n_crops=3,
                            seed=5)
    assert len(f.p_N3) == 12
    np.testing.assert_array_equal(f.rows_N, np.tile([0, 1, 2, 3], 3))
    assert torch.equal(f.p_N3[8:], centre.p_N3)
    torch.testing.assert_close(f.taps.features_NC[:4], centre.taps.features_NC)  # crop 0: centre
    assert not torch.allclose(f.taps.features_NC[4:8], centre.taps.features_NC)
    assert not torch.allclose(f.taps.features_NC[4:8], f.taps.features_NC[8:])
    same = ft.extract_features(lite0, table, "train", SHORT, CROP, progress=False, n_crops=3,
                               seed=5)
    assert same.path == f.path
    with pytest.raises(ValueError, match="centre crop only"):
        ft.extract_features(lite0, table, "test", SHORT, CROP, progress=False, n_crops=2)


def test_head_model_shares_the_heads(lite0):
    taps = Taps(torch.randn(2, 80, 4, 4), torch.randn(2, 112, 4, 4), torch.randn(2, 1280))
    head_model = ft.HeadModel(lite0)
    assert head_model.heads is lite0.heads
    assert set(head_model.state_dict()) == {k for k in lite0.state_dict()
                                            if k.startswith("heads.")}
    head_model.eval()
    lite0.eval()
    with torch.no_grad():
        p_hat, q_hat = head_model(tuple(taps))
        ref_p, ref_q = lite0.heads(taps)
        p, q = head_model.predict(taps)
    for a, b in zip(p_hat + q_hat, ref_p + ref_q, strict=True):
        assert torch.equal(a, b)
    assert torch.equal(p, ref_p[-1])
    torch.testing.assert_close(q.norm(dim=1), torch.ones(2))


def test_train_heads_then_full_model_agrees_with_cached_path(scene, cache, tmp_path):
    table = ds.read_dataset(scene)
    config = RunConfig(loss_id=6, iterations=25, batch_size=4, lr=1e-3, seed=1, device="cpu",
                       short_side=SHORT, crop=CROP)
    out = tmp_path / "run"
    ckpt = rg.train_heads(config, table, out, progress=False)
    log = tr.read_log(out)
    assert len(log) == 25 and log["loss"].iloc[-5:].mean() < log["loss"].iloc[:5].mean()
    info = json.loads((out / rg.RUN_INFO).read_text())
    assert info["regime"] == "heads" and info["model_seed"] == 1 and info["crop"] == CROP
    assert rg.run_config(info) == replace(config, dataset=str(scene))  # run.json is the config
    model, info2 = rg.load_run(ckpt)
    assert info2 == info and not model.training
    state = tr.load_checkpoint(ckpt)["model"]
    assert torch.equal(model.state_dict()["heads.final.fc.weight"], state["heads.final.fc.weight"])
    # The full model on the images and its heads on the cached taps give the same poses.
    images = ft.pose_dataset(table, "efficientnet-lite0", False, SHORT, CROP, split="test",
                             cache_dir=cache / "frames")
    on_images = ev.predict(model, images)
    on_taps = ev.predict(model, ft.extract_features(model, table, "test", SHORT, CROP,
                                                    progress=False))
    cols = ["px_hat", "py_hat", "pz_hat", "qw_hat", "qx_hat", "qy_hat", "qz_hat",
            "position_error_m", "rotation_error_deg"]
    np.testing.assert_allclose(on_images[cols].to_numpy(), on_taps[cols].to_numpy(),
                               rtol=1e-4, atol=1e-5)
    # A tampered backbone is refused.
    bad = json.loads((out / rg.RUN_INFO).read_text())
    bad["weights"] = "0" * 16
    (out / rg.RUN_INFO).write_text(json.dumps(bad))
    with pytest.raises(GeolossError, match="backbone differs"):
        rg.load_run(out)


def test_spatial_head_on_a_float16_map_agrees_with_the_full_model(scene, cache, tmp_path):
    table = ds.read_dataset(scene)
    config = RunConfig(iterations=15, batch_size=4, lr=1e-3, seed=2, device="cpu",
                       lr_schedule="cosine", weight_decay=1e-4, short_side=SHORT, crop=CROP,
                       head="spatial", start_at_mean=True)
    ckpt = rg.train_heads(config, table, tmp_path / "run", progress=False)
    model, info = rg.load_run(ckpt)
    assert info["head"] == "spatial" and info["start_at_mean"] is True
    taps = ft.extract_features(model, table, "test", SHORT, CROP, progress=False)
    # the final tap is the unpooled map, cached in float16; the pooled taps stay float32
    assert taps.taps.features_NC.dtype == torch.float16 and taps.taps.features_NC.ndim == 4
    assert taps.taps.aux1_NC44.dtype == torch.float32
    images = ft.pose_dataset(table, "efficientnet-lite0", False, SHORT, CROP, split="test",
                             cache_dir=cache / "frames")
    on_images = ev.predict(model, images)
    on_taps = ev.predict(model, taps)
    # float16 keeps ~3 significant digits of the map, so the two paths agree to ~1e-3 m
    np.testing.assert_allclose(on_images[["px_hat", "py_hat", "pz_hat"]].to_numpy(),
                               on_taps[["px_hat", "py_hat", "pz_hat"]].to_numpy(), atol=5e-3)


def test_start_at_mean_sets_every_regressor_to_the_mean_training_pose(lite0):
    p, q = torch.tensor([1.0, 2.0, 3.0]), torch.tensor([0.0, 1.0, 0.0, 0.0])
    lite0.heads.start_at(p, q)
    for head in (lite0.heads.aux1, lite0.heads.aux2, lite0.heads.final):
        assert torch.equal(head.fc_xyz.bias, p) and torch.equal(head.fc_wpqr.bias, q)


# --- the command line ----------------------------------------------------------------------------


@pytest.fixture
def geoloss():
    return cli.main


def train_args(scene, out, *extra):
    return ["train", str(scene), "--loss", "6", "--iterations", "6", "--batch-size", "3",
            "--short-side", str(SHORT), "--crop", str(CROP), "--checkpoint-every", "2",
            "--seed", "2", "--out", str(out), "--quiet", *extra]


def test_cli_trains_the_book_regime_and_its_choices_match_the_registry(scene, cache, tmp_path, geoloss,
                                                                         capsys):
    from geoloss import config
    from geoloss.models.regressor import BACKBONES, HEADS

    assert set(config.HEADS) == set(HEADS) and set(config.BACKBONES) == set(BACKBONES)
    args = train_args(scene, tmp_path / "run", "--lr", "1e-3", "--head", "spatial", "--lr-schedule",
                      "cosine", "--weight-decay", "1e-4", "--start-at-mean")
    assert geoloss(args) == 0
    info = json.loads((tmp_path / "run" / rg.RUN_INFO).read_text())
    assert info["head"] == "spatial" and info["start_at_mean"] is True
    trained = json.loads((tmp_path / "run" / "config.json").read_text())
    assert trained["lr_schedule"] == "cosine" and trained["weight_decay"] == 1e-4
    assert rg.run_config(info) == RunConfig.from_dict(trained)  # one description, two files
    capsys.readouterr()
    assert geoloss(["evaluate", str(tmp_path / "run"), "--quiet"]) == 0
    assert "median_position_m" in capsys.readouterr().out


@pytest.mark.slow
def test_cli_train_resume_evaluate(scene, cache, tmp_path, geoloss, monkeypatch, capsys):
    assert geoloss(train_args(scene, tmp_path / "full", "--lr", "1e-3")) == 0
    assert "checkpoint.pt (loss 6, cpu-shared: heads, efficientnet-lite0, shared head, 6 iterations" in \
        capsys.readouterr().out
    full = tr.load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    assert full["step"] == 6

    # Interrupted at step 5 (after the checkpoint of step 4), then resumed through the CLI.
    real_batch = tr.FeatureSet.batch
    calls = []

    def interrupted(self, indices, epoch):
        calls.append(1)
        if len(calls) == 6:
            raise KeyboardInterrupt
        return real_batch(self, indices, epoch)

    monkeypatch.setattr(tr.FeatureSet, "batch", interrupted)
    part = tmp_path / "part"
    assert geoloss(train_args(scene, part, "--lr", "1e-3")) == 130
    assert tr.load_checkpoint(part / "checkpoint.pt")["step"] == 4
    monkeypatch.setattr(tr.FeatureSet, "batch", real_batch)
    assert geoloss(train_args(scene, part, "--lr", "1e-3", "--resume")) == 0
    resumed = tr.load_checkpoint(part / "checkpoint.pt")
    assert resumed["step"] == 6
    for k, v in full["model"].items():
        assert torch.equal(v, resumed["model"][k]), k
    assert tr.read_log(part)["step"].tolist() == list(range(6))
    # Resuming with other settings is a one-line error.
    assert geoloss(train_args(scene, part, "--lr", "1e-3", "--resume", "--crops", "2")) == 2
    assert "other settings (n_crops)" in capsys.readouterr().err

    csv = tmp_path / "frames.csv"
    assert geoloss(["evaluate", str(part / "checkpoint.pt"), "--csv", str(csv), "--quiet"]) == 0
    printed = capsys.readouterr().out
    assert "part: heads, efficientnet-lite0, split test" in printed
    assert "median_position_m" in printed and "within_10cm_5deg" in printed
    frames = pd.read_csv(csv)
    assert len(frames) == N_FRAMES and frames["image"].str.contains("seq-02").all()
    model, _ = rg.load_run(part)
    expected = ev.summary(ev.predict(model, ft.extract_features(model, ds.read_dataset(scene),
                                                                "test", SHORT, CROP,
                                                                progress=False)))
    assert f"{expected['median_position_m']:.3f}" in printed


def test_cli_errors_are_one_line(scene, cache, tmp_path, geoloss, capsys):
    assert geoloss(["train", str(scene), "--loss", "0", "--theta", "view", "--out",
                    str(tmp_path / "r"), "--quiet"]) == 2
    assert "loss ID 0 has no option theta" in capsys.readouterr().err
    assert geoloss(["train", str(scene), "--loss", "12", "--quiet"]) == 2
    assert "unknown loss ID" in capsys.readouterr().err
    assert geoloss(["train", str(scene), "--loss", "6", "--regime", "finetune", "--crops", "3",
                    "--quiet"]) == 2
    assert "--crops applies to the heads regime" in capsys.readouterr().err
    assert geoloss(["evaluate", str(tmp_path / "nothing")]) == 2
    assert f"{tmp_path / 'nothing'}: no such checkpoint" in capsys.readouterr().err


def test_cli_finetune_regime(scene, cache, tmp_path, geoloss, capsys, monkeypatch):
    out = tmp_path / "ft"
    args = train_args(scene, out, "--regime", "finetune", "--backbone", "googlenet")
    args[args.index("--iterations") + 1] = "2"
    # no GoogLeNet weights ship: training one from random weights is refused unless asked for
    monkeypatch.delenv("GEOLOSS_GOOGLENET_WEIGHTS", raising=False)
    assert geoloss(args) == 2 and not out.exists()
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "GEOLOSS_GOOGLENET_WEIGHTS" in err, err
    monkeypatch.setenv("GEOLOSS_GOOGLENET_WEIGHTS", str(tmp_path / "missing.pth"))
    assert geoloss(args) == 2 and "missing.pth: no such file" in capsys.readouterr().err
    monkeypatch.setenv("GEOLOSS_GOOGLENET_WEIGHTS", rg.RANDOM_INIT)
    assert geoloss(args) == 0
    info = json.loads((out / rg.RUN_INFO).read_text())
    assert info["regime"] == "finetune" and info["backbone"] == "googlenet"
    state = tr.load_checkpoint(out / "checkpoint.pt")["model"]
    untrained = models.build("googlenet", freeze_backbone=False, seed=2).state_dict()
    assert not torch.equal(state["backbone.conv1.conv.weight"], untrained["backbone.conv1.conv.weight"])
    capsys.readouterr()
    assert geoloss(["evaluate", str(out), "--quiet"]) == 0
    assert "ft: finetune, googlenet, split test" in capsys.readouterr().out


def test_lite0_runs_channels_last_with_the_values_of_the_plain_layout():
    """The backbone keeps its weights and inputs channels-last (about 1.5× faster on the CPU):
    the features must be those of the plain (NCHW) layout, up to the order of float sums."""
    import copy

    from geoloss.models.efficientnet import EfficientNetLite0

    net = EfficientNetLite0(pretrained=True, num_classes=None).eval()
    assert net.stem.conv.weight.is_contiguous(memory_format=torch.channels_last)
    plain = copy.deepcopy(net).to(memory_format=torch.contiguous_format)
    x = torch.randn(2, 3, 224, 224, generator=torch.Generator().manual_seed(0))
    with torch.inference_mode():
        fast = net.taps(x, pool=False)[2]
        # the plain layout's forward, block by block, without the channels-last conversion
        y = plain.stem(x)
        for block in plain.blocks:
            y = block(y)
        slow = plain.head(y)
    assert fast.is_contiguous(memory_format=torch.channels_last)
    torch.testing.assert_close(fast, slow, rtol=1e-4, atol=1e-4)
