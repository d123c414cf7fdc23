"""The trainer: it learns, logs every term, and resumes bit-exactly after SIGKILL."""

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace

import numpy as np
import pytest
import torch

from geoloss import train as tr
from geoloss.config import RunConfig
from geoloss.errors import GeolossError

# A tiny three-regressor model with dropout (so the resume must restore torch's RNG) and a
# fixed feature set; shared verbatim by the test process and the subprocess that gets killed.
SETUP = """
import time
import torch
from torch import nn
from geoloss import train as tr
from geoloss.config import RunConfig

torch.set_num_threads(1)

class TinyPoseNet(nn.Module):
    def __init__(self):
        super().__init__()
        gen = torch.Generator().manual_seed(0)
        self.body = nn.Sequential(nn.Linear(16, 32), nn.ReLU(), nn.Dropout(0.3))
        self.heads = nn.ModuleList(nn.Linear(32, 7) for _ in range(3))
        for prm in self.parameters():
            with torch.no_grad():
                prm.copy_(torch.randn(prm.shape, generator=gen) * 0.1)

    def forward(self, x):
        h = self.body(x)
        outs = [head(h) for head in self.heads]
        return [o[:, :3] for o in outs], [o[:, 3:] for o in outs]

def make_data():
    gen = torch.Generator().manual_seed(1)
    features = torch.randn(60, 16, generator=gen)
    p = features[:, :3] * 2.0
    # a rotation that the features determine (w > 0), so the model can learn it
    q = torch.nn.functional.normalize(torch.cat([torch.full((60, 1), 2.0), features[:, 3:6]], 1), dim=1)
    return tr.FeatureSet(features, p, q)

class SlowData:
    def __init__(self, data, delay):
        self.data, self.delay = data, delay
    def __len__(self):
        return len(self.data)
    def batch(self, indices, epoch):
        time.sleep(self.delay)
        return self.data.batch(indices, epoch)

CONFIG = RunConfig(loss_id=0, iterations=300, batch_size=16, checkpoint_every=20, seed=3, lr=3e-3,
                   device="cpu")
"""


@pytest.fixture
def setup_ns():
    threads = torch.get_num_threads()
    ns: dict = {}
    exec(SETUP, ns)
    yield ns
    torch.set_num_threads(threads)


def test_batches_cover_each_epoch_once():
    seen = np.concatenate([tr.batch_indices(10, 5, step, seed=0)[0] for step in range(2)])
    assert sorted(seen) == list(range(10))
    assert tr.batch_indices(10, 5, 2, seed=0)[1] == 1
    a, _ = tr.batch_indices(10, 5, 2, seed=0)
    b, _ = tr.batch_indices(10, 5, 0, seed=0)
    assert not np.array_equal(a, b)  # a new permutation each epoch


def test_training_reduces_the_loss_and_logs_every_term(setup_ns, tmp_path):
    cfg = setup_ns["CONFIG"]
    ckpt = tr.train(setup_ns["TinyPoseNet"](), setup_ns["make_data"](), cfg, tmp_path,
                    progress=False)
    log = tr.read_log(tmp_path)
    assert len(log) == cfg.iterations and list(log.step) == list(range(cfg.iterations))
    assert {"loss", "epoch"} <= set(log.columns) and len(log.columns) > 4  # the loss' own terms
    assert log.loss.iloc[-20:].mean() < 0.5 * log.loss.iloc[:20].mean()
    state = tr.load_checkpoint(ckpt)
    assert state["step"] == cfg.iterations


@pytest.mark.slow
def test_resume_after_sigkill_is_bit_exact(setup_ns, tmp_path):
    killed_dir, clean_dir = tmp_path / "killed", tmp_path / "clean"
    script = SETUP + (
        f"\ntr.train(TinyPoseNet(), SlowData(make_data(), 0.01), CONFIG, {str(killed_dir)!r}, "
        "progress=False)\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", script])
    ckpt = killed_dir / tr.CHECKPOINT
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if ckpt.exists() and tr.load_checkpoint(ckpt)["step"] >= 60:
                break
            time.sleep(0.02)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    killed_at = tr.load_checkpoint(ckpt)["step"]
    assert 60 <= killed_at < setup_ns["CONFIG"].iterations, "the run was not killed midway"

    cfg = setup_ns["CONFIG"]
    tr.train(setup_ns["TinyPoseNet"](), setup_ns["make_data"](), cfg, killed_dir, resume=True,
             progress=False)
    tr.train(setup_ns["TinyPoseNet"](), setup_ns["make_data"](), cfg, clean_dir, progress=False)
    resumed = tr.load_checkpoint(killed_dir / tr.CHECKPOINT)["model"]
    clean = tr.load_checkpoint(clean_dir / tr.CHECKPOINT)["model"]
    assert resumed.keys() == clean.keys()
    for key in clean:
        assert torch.equal(resumed[key], clean[key]), key
    lines_resumed = (killed_dir / tr.LOG).read_text().splitlines()
    lines_clean = (clean_dir / tr.LOG).read_text().splitlines()
    assert [json.loads(a) for a in lines_resumed] == [json.loads(b) for b in lines_clean]


def test_resume_refuses_another_config(setup_ns, tmp_path):
    cfg = RunConfig(loss_id=0, iterations=5, batch_size=8, checkpoint_every=5, device="cpu")
    tr.train(setup_ns["TinyPoseNet"](), setup_ns["make_data"](), cfg, tmp_path, progress=False)
    other = RunConfig(loss_id=6, iterations=10, batch_size=8, checkpoint_every=5, device="cpu")
    with pytest.raises(GeolossError, match="another config"):
        tr.train(setup_ns["TinyPoseNet"](), setup_ns["make_data"](), other, tmp_path,
                 resume=True, progress=False)


def test_corrupt_checkpoint_is_a_one_line_error(tmp_path):
    bad = tmp_path / "checkpoint.pt"
    bad.write_bytes(b"\x80\x02 not a checkpoint")
    with pytest.raises(GeolossError, match="checkpoint.pt: not a readable checkpoint"):
        tr.load_checkpoint(bad)


def _interrupted_after(data, steps):
    """``data`` that raises KeyboardInterrupt at batch ``steps + 1`` (a run stopped mid-way: the
    last checkpoint before it is what survives)."""

    class Interrupted:
        calls = 0

        def __len__(self):
            return len(data)

        def batch(self, indices, epoch):
            Interrupted.calls += 1
            if Interrupted.calls > steps:
                raise KeyboardInterrupt
            return data.batch(indices, epoch)

    return Interrupted()


def test_cosine_schedule_decays_to_zero_and_is_a_function_of_the_step():
    config = RunConfig(iterations=100, lr=1e-3, lr_schedule="cosine")
    assert config.lr_at(0) == pytest.approx(1e-3)
    assert config.lr_at(50) == pytest.approx(5e-4)
    assert config.lr_at(100) == pytest.approx(0.0, abs=1e-12)
    assert RunConfig(lr=1e-3).lr_at(99) == 1e-3  # constant: the thesis
    with pytest.raises(ValueError, match="lr_schedule"):
        RunConfig(lr_schedule="step")
    with pytest.raises(ValueError, match="weight_decay"):
        RunConfig(weight_decay=-1.0)


def test_resume_is_bit_exact_under_the_cosine_schedule(setup_ns, tmp_path):


    config = replace(setup_ns["CONFIG"], iterations=60, lr_schedule="cosine", weight_decay=1e-3)
    data = setup_ns["make_data"]()


    with pytest.raises(KeyboardInterrupt):
        tr.train(setup_ns["TinyPoseNet"](), _interrupted_after(data, 45), config, tmp_path / "resumed", progress=False)
    assert tr.load_checkpoint(tmp_path / "resumed" / tr.CHECKPOINT)["step"] == 40
    tr.train(setup_ns["TinyPoseNet"](), data, config, tmp_path / "resumed", resume=True, progress=False)
    tr.train(setup_ns["TinyPoseNet"](), data, config, tmp_path / "clean", progress=False)
    a = tr.load_checkpoint(tmp_path / "resumed" / tr.CHECKPOINT)["model"]
    b = tr.load_checkpoint(tmp_path / "clean" / tr.CHECKPOINT)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_learned_weighting_is_saved_and_resumed_bit_exactly(setup_ns, tmp_path):
    # Geometric PoseNet's s_x, s_q are trained with the model: a resumed run must restore them


    config = replace(setup_ns["CONFIG"], iterations=60, loss_id="learned")
    data = setup_ns["make_data"]()

    with pytest.raises(KeyboardInterrupt):
        tr.train(setup_ns["TinyPoseNet"](), _interrupted_after(data, 45), config, tmp_path / "resumed",
                 progress=False)
    assert tr.load_checkpoint(tmp_path / "resumed" / tr.CHECKPOINT)["loss"]["s_q"] != -3.0
    tr.train(setup_ns["TinyPoseNet"](), data, config, tmp_path / "resumed", resume=True, progress=False)
    tr.train(setup_ns["TinyPoseNet"](), data, config, tmp_path / "clean", progress=False)
    saved = tr.load_checkpoint(tmp_path / "clean" / tr.CHECKPOINT)["loss"]
    resumed = tr.load_checkpoint(tmp_path / "resumed" / tr.CHECKPOINT)["loss"]
    assert set(saved) == {"s_x", "s_q"} and float(saved["s_q"]) != -3.0  # it learned
    for name, value in saved.items():
        assert torch.equal(resumed[name], value), name
    a = tr.load_checkpoint(tmp_path / "resumed" / tr.CHECKPOINT)["model"]
    b = tr.load_checkpoint(tmp_path / "clean" / tr.CHECKPOINT)["model"]
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_on_a_frozen_backbone_the_final_regressor_trains_the_same_without_the_auxiliary_ones(tmp_path):
    """Every formulation is a sum of per-regressor terms and terms of the final regressor, so on
    cached taps (no shared parameter) the final regressor's training does not depend on the
    auxiliary ones: with dropout off, its weights after training alone equal those after
    training with all three, bit for bit (why the heads regime trains the final one alone)."""
    from geoloss import models
    from geoloss.features import HeadModel

    gen = torch.Generator().manual_seed(0)
    n = 40
    taps = (torch.randn(n, 80, 4, 4, generator=gen), torch.randn(n, 112, 4, 4, generator=gen),
            torch.randn(n, 1280, 7, 7, generator=gen))
    p = torch.randn(n, 3, generator=gen)
    q = torch.nn.functional.normalize(torch.randn(n, 4, generator=gen), dim=1)
    data = tr.FeatureSet(taps, p, q)
    config = RunConfig(loss_id="6", loss_options={"beta": (100.0, 100.0, 400.0)}, iterations=12,
                       batch_size=8, lr=1e-3, device="cpu", lr_schedule="cosine", weight_decay=1e-4)
    finals = []
    for final_only in (False, True):
        model = models.build("efficientnet-lite0", head="spatial", seed=0, freeze_backbone=True,
                             pretrained=False, dropout=0.0, aux_dropout=0.0)
        model.heads.final.position.input_dropout.p = model.heads.final.position.dropout.p = 0.0
        model.heads.final.rotation.input_dropout.p = model.heads.final.rotation.dropout.p = 0.0
        out = tmp_path / str(final_only)
        tr.train(HeadModel(model, final_only=final_only), data, config, out, progress=False,
                 final_regressor_only=final_only)
        finals.append(model.heads.final.state_dict())
        log = tr.read_log(out)
        assert "rotation_3" in log and ("rotation_1" in log) != final_only
    assert all(torch.equal(finals[0][k], finals[1][k]) for k in finals[0])
    with pytest.raises(ValueError, match="couples the regressors"):
        tr.train(HeadModel(model, final_only=True), data, replace(config, loss_id="learned", loss_options={}),
                 tmp_path / "learned", progress=False, final_regressor_only=True)
