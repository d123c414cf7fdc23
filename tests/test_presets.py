"""The named training regimes (``geoloss.config.PRESETS``): one definition that the chapters, the
profiles and the CLI refer to by name, and the β scale they carry."""

from __future__ import annotations

import argparse
import inspect
from pathlib import Path

import pytest
import torch
import yaml

from geoloss import losses
from geoloss.argtypes import add_regime_flags, regime_fields
from geoloss.config import BETA_FREE, PRESETS, RunConfig, preset

ROOT = Path(__file__).resolve().parents[1]
#: the fields a regime fixes; a notebook or profile that typed one of them would be a second copy
REGIME_FIELDS = ("regime", "backbone", "head", "lr", "lr_schedule", "weight_decay", "start_at_mean",
                 "batch_size", "beta_scale")


def test_every_preset_is_a_valid_config_and_fixes_every_regime_field():
    for name, fields in PRESETS.items():
        config = RunConfig.preset(name)
        assert set(REGIME_FIELDS) <= set(fields), name
        assert all(getattr(config, k) == v for k, v in fields.items()), name
    assert RunConfig.preset("cpu-shared", iterations=7).iterations == 7  # overrides win
    with pytest.raises(ValueError, match="unknown training preset 'gpu'; known: cpu-shared, cpu, thesis"):
        preset("gpu")


def test_the_book_preset_is_the_shared_trunk_and_the_thesis_preset_the_thesis_setting():
    shared, thesis = RunConfig.preset("cpu-shared"), RunConfig.preset("thesis")
    assert shared.head == "shared" and shared.regime == "heads" and shared.beta_scale < 1
    assert RunConfig.preset("cpu").head == "spatial"
    assert (thesis.regime, thesis.backbone, thesis.head, thesis.lr, thesis.lr_schedule,
            thesis.weight_decay, thesis.iterations) == ("finetune", "googlenet", "posenet", 1e-4,
                                                        "constant", 0.0, 30_000)


def test_beta_scale_is_kept_only_for_losses_with_beta_terms():
    for loss_id, function in losses.formulations._FUNCTIONS.items():
        takes_beta = "beta" in inspect.signature(function).parameters
        assert takes_beta == (loss_id not in BETA_FREE), loss_id
    base = RunConfig.preset("cpu-shared")
    assert base.for_loss("0").beta_scale == base.beta_scale
    assert base.for_loss("9").beta_scale == 1.0  # one run per seed, whatever the preset's β
    assert base.for_loss("learned").beta_scale == 1.0
    assert base.for_loss("0").label() == "ID 0"  # a study's cell: the regime is the study's
    assert base.for_loss("0").key() != base.for_loss("0", beta_scale=1.0).key()
    with pytest.raises(ValueError, match="beta_scale must be > 0"):
        RunConfig(beta_scale=0)


def test_the_beta_scale_scales_exactly_the_rotation_terms():
    torch.manual_seed(0)
    p, q = torch.randn(8, 3), torch.randn(8, 4)
    p_hat, q_hat = [torch.randn(8, 3) for _ in range(3)], [torch.randn(8, 4) for _ in range(3)]
    for loss_id in ("0", "6"):
        _, plain = losses.build(loss_id)(p_hat, q_hat, p, q)
        _, scaled = losses.build(loss_id, 0.01)(p_hat, q_hat, p, q)
        for name, value in plain.items():
            factor = 0.01 if name.startswith("rotation") else 1.0
            assert torch.allclose(scaled[name], factor * value), (loss_id, name)
    with pytest.raises(ValueError, match="has no β terms to scale"):
        losses.build("9", 0.5)


def _cli(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser()
    add_regime_flags(p)
    return p.parse_args(list(argv))


def test_the_cli_starts_from_the_preset_and_each_flag_overrides_one_field():
    assert regime_fields(_cli()) == preset("cpu-shared")
    fields = regime_fields(_cli("--preset", "thesis", "--lr", "3e-4", "--no-start-at-mean"))
    assert fields == {**preset("thesis"), "lr": 3e-4, "start_at_mean": False}
    assert regime_fields(_cli("--beta-scale", "1"))["beta_scale"] == 1.0


def test_geoloss_train_scales_the_presets_budget_for_id_6_star(tmp_path):
    from geoloss.cli import build_parser
    from geoloss.training_cli import run_config

    args = build_parser().parse_args(["train", str(tmp_path), "--loss", "6*", "--preset", "thesis"])
    config = run_config(args)
    assert (config.regime, config.iterations, config.loss_id) == ("finetune", 45_000, "6*")


def test_no_chapter_or_profile_types_a_regime_field_and_every_name_is_a_preset():
    from geoloss.chapter_params import declared

    trains = 0
    for path in sorted((ROOT / "notebooks").glob("*.ipynb")):
        params = declared(path)
        typed = [f for f in REGIME_FIELDS if f in params]
        assert not typed, f"{path.name} types {typed}: name a preset (training = ...) instead"
        if "training" in params:
            trains += 1
            assert params["training"].default in PRESETS, path.name
    assert trains >= 9  # every chapter that trains a network
    for profile in (ROOT / "book" / "params").glob("*.yaml"):
        for name, values in (yaml.safe_load(profile.read_text())["notebooks"] or {}).items():
            values = values or {}
            typed = [f for f in REGIME_FIELDS if f in values]
            assert not typed, f"{profile.name}: {name} types {typed}"
            if "training" in values:
                assert values["training"] in PRESETS, (profile.name, name)
