"""The models: shapes, torchvision/packaged weight loading, the cat test, MC dropout, determinism."""

import numpy as np
import pytest
import skimage.data
import skimage.transform
import torch

from geoloss import models
from geoloss.errors import DataError
from geoloss.models import efficientnet, heads
from geoloss.models.layers import MCDropout

torch.set_num_threads(2)


def images(n=2, h=224, w=224, seed=0):
    return torch.randn(n, 3, h, w, generator=torch.Generator().manual_seed(seed))


@pytest.fixture(scope="module")
def posenet():
    torch.manual_seed(0)
    return models.PoseNet()


@pytest.fixture
def lite0(lite0_backbone):
    return lite0_backbone


def check_outputs(p_hat, q_hat, n):
    assert len(p_hat) == len(q_hat) == 3
    assert all(p.shape == (n, 3) for p in p_hat) and all(q.shape == (n, 4) for q in q_hat)
    assert all(torch.isfinite(t).all() for t in [*p_hat, *q_hat])


# --- GoogLeNet / PoseNet -----------------------------------------------------------------------


def test_googlenet_matches_torchvision_size(posenet):
    # torchvision's googlenet(aux_logits=False) has 6 624 904 parameters, 1 025 000 of them in fc.
    assert sum(p.numel() for p in posenet.backbone.parameters()) == 6_624_904 - 1_025_000


def test_posenet_shapes_train_and_eval(posenet):
    x = images()
    posenet.train()
    check_outputs(*posenet(x), n=2)
    posenet.eval()
    with torch.no_grad():
        taps = posenet.features(x)
        p_hat, q_hat = posenet(x)
        p, q = posenet.predict(x)
    check_outputs(p_hat, q_hat, n=2)
    assert taps.aux1_NC44.shape == (2, 512, 4, 4) and taps.aux2_NC44.shape == (2, 528, 4, 4)
    assert taps.features_NC.shape == (2, 1024)
    # The heads alone on the cached features give the same outputs (eval: no dropout).
    p_cached, q_cached = posenet.heads(taps)
    for a, b in zip(p_hat + q_hat, p_cached + q_cached, strict=True):
        assert torch.equal(a, b)
    torch.testing.assert_close(p, p_hat[-1])
    torch.testing.assert_close(q.norm(dim=1), torch.ones(2))


def torchvision_state_dict(model, seed=0):
    """A state dict in torchvision googlenet's naming, shaped from our model's tensors."""
    g = torch.Generator().manual_seed(seed)
    own = model.state_dict()
    sd = {k.removeprefix("backbone."): v for k, v in own.items() if k.startswith("backbone.")}
    for aux in ("aux1", "aux2"):
        for k, v in own.items():
            if k.startswith((f"heads.{aux}.conv.", f"heads.{aux}.fc1.")):
                sd[k.removeprefix("heads.")] = v
        sd[f"{aux}.fc2.weight"], sd[f"{aux}.fc2.bias"] = torch.zeros(1000, 1024), torch.zeros(1000)
    sd["fc.weight"], sd["fc.bias"] = torch.zeros(1000, 1024), torch.zeros(1000)
    return {k: (torch.randn(v.shape, generator=g) if v.is_floating_point() else v + 7)
            for k, v in sd.items()}


def test_torchvision_state_dict_loads(tmp_path, posenet):
    sd = torchvision_state_dict(posenet)
    # torchvision's names and shapes (independent of ours): 59 BasicConv2d × 6 tensors,
    # aux fc1/fc2 and fc weights and biases = 364 keys; the "5×5" branch is 3×3.
    assert len(sd) == 364
    assert sd["inception4e.branch3.1.conv.weight"].shape == (128, 32, 3, 3)
    assert sd["inception5b.branch4.1.bn.running_var"].shape == (128,)
    assert sd["aux2.conv.conv.weight"].shape == (128, 528, 1, 1)
    assert sd["aux1.fc1.weight"].shape == (1024, 2048)
    path = tmp_path / "googlenet.pth"
    torch.save(sd, path)
    torch.manual_seed(1)
    model = models.PoseNet(weights=path)
    own = model.state_dict()
    assert torch.equal(own["backbone.conv1.conv.weight"], sd["conv1.conv.weight"])
    assert torch.equal(own["backbone.inception4e.branch3.1.bn.running_mean"],
                       sd["inception4e.branch3.1.bn.running_mean"])
    assert torch.equal(own["heads.aux2.fc1.weight"], sd["aux2.fc1.weight"])
    assert own["backbone.conv1.bn.num_batches_tracked"] == sd["conv1.bn.num_batches_tracked"]
    # A bare backbone loads the same file (auxiliary and classifier weights skipped).
    bare = models.GoogLeNet()
    models.load_googlenet_weights(bare, path)
    assert torch.equal(bare.state_dict()["inception5b.branch1.conv.weight"],
                       sd["inception5b.branch1.conv.weight"])


def test_mismatched_state_dict_is_one_line_error(tmp_path, posenet):
    sd = torchvision_state_dict(posenet)
    del sd["inception3a.branch2.1.conv.weight"]
    sd["inception9z.conv.weight"] = torch.zeros(1)
    path = tmp_path / "broken.pth"
    torch.save(sd, path)
    before = posenet.state_dict()["backbone.conv1.conv.weight"].clone()
    with pytest.raises(DataError) as info:
        models.load_googlenet_weights(posenet, path)
    message = str(info.value)
    assert "\n" not in message and "broken.pth" in message
    assert "1 missing (inception3a.branch2.1.conv.weight)" in message
    assert "1 unexpected (inception9z.conv.weight)" in message
    assert torch.equal(posenet.state_dict()["backbone.conv1.conv.weight"], before)  # untouched
    sd = torchvision_state_dict(posenet)
    sd["conv2.conv.weight"] = torch.zeros(64, 64, 3, 3)
    torch.save(sd, path)
    with pytest.raises(DataError, match="1 mis-shaped"):
        models.load_googlenet_weights(posenet, path)
    path.write_bytes(b"not a checkpoint")
    with pytest.raises(DataError, match="broken.pth"):
        models.load_googlenet_weights(posenet, path)


# --- EfficientNet-Lite0 ------------------------------------------------------------------------


def rgb_224(image):
    resized = skimage.transform.resize(image, (224, 224), anti_aliasing=True, preserve_range=True)
    return torch.from_numpy(resized.astype(np.float32)).permute(2, 0, 1)


def test_efficientnet_lite0_imagenet(lite0):
    x = torch.stack([rgb_224(skimage.data.chelsea()), rgb_224(skimage.data.coffee())])
    with torch.no_grad():
        logits = lite0.classify(efficientnet.preprocess(x))
        features = lite0.features(efficientnet.preprocess(x))
    assert logits.shape == (2, 1000) and features.shape == (2, 1280)
    top = logits.argmax(1).tolist()
    assert top[0] in {281, 282, 283, 284, 285}  # tiger cat, tabby, Egyptian cat, ...
    assert top[1] == 967  # espresso
    cat_probability = logits[0].softmax(0)[281:286].sum().item()
    assert cat_probability > 0.8


def test_efficientnet_weights_file_fully_mapped(tmp_path, lite0):
    source = torch.load(efficientnet.pretrained_weights_path(), weights_only=True)
    assert len(source) == 296 and len(lite0.state_dict()) == 296
    assert torch.equal(lite0.state_dict()["blocks.15.depthwise.bn.running_var"],
                       source["_blocks.15._bn1.running_var"])
    source["_blocks.3._se_reduce.weight"] = torch.zeros(1)  # an SE layer Lite0 does not have
    path = tmp_path / "b0.pth"
    torch.save(source, path)
    with pytest.raises(DataError, match="b0.pth.*1 unmapped"):
        efficientnet.EfficientNetLite0(pretrained=path)


def test_same_padding_is_asymmetric_at_stride_2():
    x = torch.zeros(1, 1, 224, 224)
    assert efficientnet._same_padding(x, 3, 2).shape[-2:] == (225, 225)  # (0, 1) per side
    padded = efficientnet._same_padding(torch.ones(1, 1, 4, 4), 5, 2)
    assert padded.shape[-2:] == (7, 7)
    assert padded[0, 0, 0].sum() == 0 and padded[0, 0, 1].sum() == 4  # 1 row on top, 2 below
    assert padded[0, 0, -2].sum() == 0


@pytest.mark.parametrize("size", [(224, 224), (96, 128)])
def test_efficientnet_regressor_shapes(size):
    torch.manual_seed(0)
    model = models.build("posenet-efficientnet").eval()
    with torch.no_grad():
        taps = model.features(images(2, *size))
        p_hat, q_hat = model.heads(taps)
    check_outputs(p_hat, q_hat, n=2)
    # Taps from the 80- and 112-channel stages, pooled to 4×4 whatever the input size.
    assert taps.aux1_NC44.shape == (2, 80, 4, 4) and taps.aux2_NC44.shape == (2, 112, 4, 4)
    assert taps.features_NC.shape == (2, 1280)
    assert model.backbone.classifier is None


def test_frozen_backbone():
    model = models.build("posenet-efficientnet", freeze_backbone=True)
    model.train()
    assert not model.backbone.training and model.heads.training
    assert not any(p.requires_grad for p in model.backbone.parameters())
    p_hat, q_hat = model(images(2, 64, 64))
    (p_hat[-1].sum() + q_hat[0].sum()).backward()
    assert model.heads.final.fc.weight.grad is not None
    assert all(p.grad is None for p in model.backbone.parameters())


# --- baselines ---------------------------------------------------------------------------------


def test_bayesian_posenet_mc_dropout():
    torch.manual_seed(0)
    model = models.build("bayesian-posenet", backbone="efficientnet-lite0").eval()
    x = images(2, 96, 96)
    with torch.no_grad():
        assert torch.equal(model(x)[0][-1], model(x)[0][-1])  # eval without MC: deterministic
    torch.manual_seed(5)
    mc = model.sample(x)
    assert mc.p_samples_SN3.shape == (40, 2, 3) and mc.q_samples_SN4.shape == (40, 2, 4)
    assert mc.p_samples_SN3.std(0).min() > 0  # the samples differ: dropout is on in eval
    assert torch.isfinite(mc.p_uncertainty_N).all() and (mc.p_uncertainty_N > 0).all()
    assert torch.isfinite(mc.q_uncertainty_N).all() and (mc.q_uncertainty_N > 0).all()
    torch.testing.assert_close(mc.p_N3, mc.p_samples_SN3.mean(0))
    torch.testing.assert_close(mc.q_N4.norm(dim=1), torch.ones(2))
    torch.testing.assert_close(mc.p_uncertainty_N, mc.p_samples_SN3.var(0).sum(1))
    torch.manual_seed(5)
    again = model.sample(x)
    assert torch.equal(again.p_samples_SN3, mc.p_samples_SN3)  # seeded: reproducible
    assert not any(m.always_on for m in model.modules() if isinstance(m, MCDropout))


def test_summarize_samples_aligns_quaternion_signs():
    q = torch.tensor([1.0, 0.1, 0.0, 0.0])
    samples_SN4 = torch.stack([q, -q, q, -q])[:, None]  # the same rotation, both signs
    p_SN3 = torch.tensor([[0.0, 0, 0], [2, 0, 0], [0, 0, 0], [2, 0, 0]])[:, None]
    mc = heads.summarize_samples(p_SN3, samples_SN4)
    torch.testing.assert_close(mc.q_N4[0], q / q.norm())
    assert mc.q_uncertainty_N.item() == pytest.approx(0.0, abs=1e-12)
    assert mc.p_uncertainty_N.item() == pytest.approx(4 / 3)  # var of (0, 2, 0, 2), unbiased


def test_lstm_posenet():
    torch.manual_seed(0)
    model = models.build("lstm-posenet", backbone="efficientnet-lite0", pretrained=False)
    assert model.heads.final.lstm_rows.hidden_size == 128
    check_outputs(*model(images(2, 64, 64)), n=2)
    head = heads.LSTMPoseHead(1024, hidden_size=16)
    p, q = head(torch.randn(3, 1024))
    assert p.shape == (3, 3) and q.shape == (3, 4) and head.fc_xyz.in_features == 64
    with pytest.raises(ValueError, match="grid"):
        heads.LSTMPoseHead(1024, grid=(32, 32))


def test_determinism_under_manual_seed():
    outputs = []
    for _ in range(2):
        torch.manual_seed(3)
        model = models.build("posenet-efficientnet", pretrained=False)  # random init and dropout
        model.train()
        outputs.append(model(images(2, 64, 64))[0][-1])
    assert torch.equal(outputs[0], outputs[1])


def test_build_errors():
    with pytest.raises(ValueError, match="unknown model"):
        models.build("posenet-resnet")
    with pytest.raises(ValueError, match="no GoogLeNet weights"):
        models.PoseRegressor("googlenet", pretrained=True)
    with pytest.raises(ValueError, match="unknown head"):
        models.PoseRegressor("efficientnet-lite0", "transformer", pretrained=False)


def test_losses_apply_to_model_outputs():
    from geoloss import losses

    torch.manual_seed(0)
    model = models.build("posenet-efficientnet", pretrained=False, freeze_backbone=True)
    p_hat, q_hat = model(images(2, 64, 64))
    p = torch.tensor([[1.0, 0, 2], [0, 1, 3]])
    q = torch.tensor([[1.0, 0, 0, 0], [0.6, 0.8, 0, 0]])
    total, terms = losses.get(6)(p_hat, q_hat, p, q)
    total.backward()
    assert total.item() > 0 and set(terms) >= {"rotation_1", "d2_theta", "d"}
    assert torch.isfinite(model.heads.final.fc_xyz.weight.grad).all()
    assert model.heads.final.fc_xyz.weight.grad.abs().sum() > 0
    assert model.heads.aux1.fc_xyz.weight.grad is None  # ID 6: p̂_1 gets no loss
