"""The loss formulations of tab:lossforms: hand-computed values, readings, reductions, gradients."""

import math

import numpy as np
import pytest
import torch

from geoloss import geometry, losses

# --- a hand-made sample -------------------------------------------------------------------------
# Ground truth: p = (12, 0, 0), q = identity, so the camera looks along v = R(q) e_z = (0, 0, 1).
# Final regressor: p̂_3 = (12, 3, 4) → d = (0, 3, 4), ‖d‖ = 5, ‖d‖² = 25;
#   θ_view = ∠(d, v):  cos = 4/5   → 1 − cos = 0.2 → ‖d‖²(1 − cos θ) = 5
#   θ_pos  = ∠(d, p):  cos = 0     → 1 − cos = 1   → ‖d‖²(1 − cos θ) = 25
#   q̂_3 = (1, 0, 1, 0) (not unit; 90° about y): v̂_3 = (1, 0, 0), ‖q̂_3 − q‖ = 1
#   α_view = ∠(v, v̂_3): cos = 0 → ‖d‖²(1 − cos α) = 25
#   α_pos  = ∠(p, p̂_3): cos = 12/13 (‖p̂_3‖ = 13) → ‖d‖²(1 − cos α) = 25/13
# Auxiliary regressors: ‖p̂_1 − p‖ = 1, ‖q̂_1 − q‖ = 2; ‖p̂_2 − p‖ = 2, ‖q̂_2 − q‖ = 3.
# L_default = 0.3·1 + 0.3·2 + 1·5 + 150·2 + 150·3 + 500·1 = 5.9 + 1250 = 1255.9
ROTATION_SUM = 1250.0  # Σ β_i‖q̂_i − q‖
L_DEFAULT = 1255.9


def sample_a(dtype=torch.float64):
    t = lambda *rows: torch.tensor(rows, dtype=dtype)  # noqa: E731
    p = t([12.0, 0, 0])
    q = t([1.0, 0, 0, 0])
    p_hat = [t([12.0, 0, 1]), t([10.0, 0, 0]), t([12.0, 3, 4])]
    q_hat = [t([1.0, 0, 0, 2]), t([1.0, 0, 0, 3]), t([1.0, 0, 1, 0])]
    return p_hat, q_hat, p, q


# For one sample both reductions agree: (view, position) values of every ID.
EXPECTED_A = {
    0: (L_DEFAULT, L_DEFAULT),
    1: (L_DEFAULT + 512 * 0.2, L_DEFAULT + 512 * 1.0),  # 1358.3, 1767.9
    2: (L_DEFAULT + 5, L_DEFAULT + 25),
    3: (L_DEFAULT + 5 + 5, L_DEFAULT + 5 + 25),
    4: (L_DEFAULT + 5 + 5 + 102.4, L_DEFAULT + 5 + 25 + 512),
    5: (ROTATION_SUM + 5 + 5, ROTATION_SUM + 25 + 5),  # no ω_i‖p̂_i − p‖ terms
    6: (1.5 * ROTATION_SUM + 10, 1.5 * ROTATION_SUM + 30),  # 1885, 1905
    "6*": (1.5 * ROTATION_SUM + 10, 1.5 * ROTATION_SUM + 30),
    7: (1.2 * ROTATION_SUM + 10, 1.2 * ROTATION_SUM + 30),
    8: (1.8 * ROTATION_SUM + 10, 1.8 * ROTATION_SUM + 30),
    9: (25 + 5 + 5, 25 / 13 + 25 + 5),  # α term + θ term + ‖d‖
}


@pytest.mark.parametrize("reduction", ["batch_norm", "mean"])
@pytest.mark.parametrize("loss_id", list(EXPECTED_A))
def test_hand_computed_single_sample(loss_id, reduction):
    p_hat, q_hat, p, q = sample_a()
    for theta, expected in zip(["view", "position"], EXPECTED_A[loss_id], strict=True):
        options = {"reduction": reduction}
        if loss_id != 0:
            options["theta"] = theta
        total, terms = losses.get(loss_id, **options)(p_hat, q_hat, p, q)
        assert total.item() == pytest.approx(expected, rel=1e-12), (loss_id, theta)
        assert total.item() == pytest.approx(sum(t.item() for t in terms.values()), rel=1e-12)


def test_terms_are_named_contributions():
    p_hat, q_hat, p, q = sample_a()
    _, terms = losses.get(4)(p_hat, q_hat, p, q)
    assert terms["position_3"].item() == pytest.approx(5.0)
    assert terms["rotation_1"].item() == pytest.approx(300.0)  # 150 · 2
    assert terms["angle"].item() == pytest.approx(102.4)  # 512 · (1 − 4/5)
    assert terms["d2_theta"].item() == pytest.approx(5.0)
    assert terms["d"].item() == pytest.approx(5.0)
    _, terms6 = losses.get(6)(p_hat, q_hat, p, q)
    assert not any(k.startswith("position") for k in terms6)
    assert terms6["rotation_3"].item() == pytest.approx(750.0)  # 1.5 · 500 · 1
    _, terms9 = losses.get(9)(p_hat, q_hat, p, q)
    assert set(terms9) == {"d2_alpha", "d2_theta", "d"}


# --- a two-sample batch: the reductions ----------------------------------------------------------
# Sample B: p = (0, 0, 5), q = identity, every regressor exact except p̂_3 = (12, 0, 5):
# d_B = (12, 0, 0), ‖d_B‖ = 12, θ = 90° in both readings → ‖d‖²(1 − cos θ) = 144, 1 − cos θ = 1.
def batch_ab():
    p_hat, q_hat, p, q = sample_a()
    p_b = torch.tensor([0.0, 0, 5], dtype=torch.float64)
    q_b = torch.tensor([1.0, 0, 0, 0], dtype=torch.float64)
    p_hat_b = [p_b, p_b, torch.tensor([12.0, 0, 5], dtype=torch.float64)]
    stack = lambda a, b: torch.cat([a, b[None]])  # noqa: E731
    return ([stack(a, b) for a, b in zip(p_hat, p_hat_b, strict=True)],
            [stack(a, q_b) for a in q_hat], stack(p, p_b), stack(q, q_b))


# batch_norm: position norms √(1 + 0), √(4 + 0), √(25 + 144) = 13; rotations only from A.
#   ID 0 = 0.3 + 0.6 + 13 + 1250 = 1263.9
#   ID 6 = 1.5·1250 + (5 + 144) + 13 = 2037      (Σ_n ‖d_n‖²(1 − cos θ_n), ‖D‖ = 13)
#   ID 1 = 1263.9 + 512 · mean(0.2, 1) = 1263.9 + 307.2 = 1571.1
# mean: means of the per-sample norms.
#   ID 0 = 0.3·0.5 + 0.3·1 + 8.5 + 1250/2 = 633.95
#   ID 6 = 1.5·625 + mean(5, 144) + mean(5, 12) = 937.5 + 74.5 + 8.5 = 1020.5
#   ID 1 = 633.95 + 307.2 = 941.15
@pytest.mark.parametrize("loss_id, reduction, expected", [
    (0, "batch_norm", 1263.9), (6, "batch_norm", 2037.0), (1, "batch_norm", 1571.1),
    (0, "mean", 633.95), (6, "mean", 1020.5), (1, "mean", 941.15),
])
def test_reductions_two_samples(loss_id, reduction, expected):
    total, _ = losses.get(loss_id, reduction=reduction)(*batch_ab())
    assert total.item() == pytest.approx(expected, rel=1e-12)


def test_batch_norm_matches_tf_formula():
    # The TF code: sqrt(sum(square(pred − gt))) over the whole batch.
    g = torch.Generator().manual_seed(0)
    p_hat = [torch.randn(5, 3, generator=g, dtype=torch.float64) for _ in range(3)]
    q_hat = [torch.randn(5, 4, generator=g, dtype=torch.float64) for _ in range(3)]
    p = torch.randn(5, 3, generator=g, dtype=torch.float64)
    q = torch.randn(5, 4, generator=g, dtype=torch.float64)
    tf = sum(w * torch.sqrt(((ph - p) ** 2).sum()) + b * torch.sqrt(((qh - q) ** 2).sum())
             for w, b, ph, qh in zip(losses.OMEGA, losses.BETA, p_hat, q_hat, strict=True))
    total, _ = losses.get(0)(p_hat, q_hat, p, q)
    assert total.item() == pytest.approx(tf.item(), rel=1e-12)


# --- options ------------------------------------------------------------------------------------


def test_options_and_errors():
    p_hat, q_hat, p, q = sample_a()
    # rotation_factor rescales the rotation terms only: 1.3 · 1250 + 10.
    total, _ = losses.get(6, rotation_factor=1.3)(p_hat, q_hat, p, q)
    assert total.item() == pytest.approx(1.3 * ROTATION_SUM + 10)
    total, _ = losses.get(1, angle_weight=100.0)(p_hat, q_hat, p, q)
    assert total.item() == pytest.approx(L_DEFAULT + 100 * 0.2)
    total, _ = losses.get(0, omega=(0, 0, 2), beta=(0, 0, 10))(p_hat, q_hat, p, q)
    assert total.item() == pytest.approx(2 * 5 + 10 * 1)
    # A single regressor with matching weights.
    total, _ = losses.get(0, omega=(1.0,), beta=(500.0,))(p_hat[-1], q_hat[-1], p, q)
    assert total.item() == pytest.approx(5 + 500)
    with pytest.raises(ValueError, match="omega has 3 weights for 1 regressors"):
        losses.get(0)(p_hat[-1], q_hat[-1], p, q)
    with pytest.raises(ValueError, match="no option rotation_factor"):
        losses.get(0, rotation_factor=1.5)
    with pytest.raises(ValueError, match="unknown loss ID"):
        losses.get(10)
    with pytest.raises(ValueError, match="reduction"):
        losses.get(6, reduction="sum")
    with pytest.raises(ValueError, match="theta"):
        losses.get(6, theta="direction")
    with pytest.raises(ValueError, match="do not match"):
        losses.get(6)([p_hat[0][:, :2], *p_hat[1:]], q_hat, p, q)
    with pytest.raises(ValueError, match="p must be N×3"):
        losses.get(6)(p_hat, q_hat, p[:, :2], q)


def test_normalize_q_option():
    p_hat, q_hat, p, q = sample_a()
    q2 = 2 * q  # ‖q̂_3 − 2q‖ = ‖(−1, 0, 1, 0)‖ = √2 instead of 1
    _, raw = losses.get(0)(p_hat, q_hat, p, q2)
    _, normalized = losses.get(0, normalize_q=True)(p_hat, q_hat, p, q2)
    assert raw["rotation_3"].item() == pytest.approx(500 * math.sqrt(2))
    assert normalized["rotation_3"].item() == pytest.approx(500.0)


def test_ids_table():
    assert list(losses.IDS) == ["0", "1", "2", "3", "4", "5", "6", "6*", "7", "8", "9"]
    assert (losses.IDS["6"].chess_median_m, losses.IDS["6"].chess_median_deg) == (0.30, 7.04)
    assert losses.IDS["6*"].iterations == 45_000
    assert losses.get("6*").info.chess_median_deg == 7.25
    assert losses.IDS["0"].thesis_line == 830 and losses.IDS["9"].thesis_line == 840


# --- q ≡ −q -------------------------------------------------------------------------------------


def test_sign_of_quaternion():
    p_hat, q_hat, p, q = sample_a()
    # ‖q̂ − q‖ is not sign invariant: −q is the same rotation but a different loss.
    a, _ = losses.get(0)(p_hat, q_hat, p, q)
    b, _ = losses.get(0)(p_hat, q_hat, p, -q)
    assert b.item() > a.item()
    # The view-direction angles are: flip q and q̂_3 (same rotations), θ and α terms unchanged.
    flipped = q_hat[:2] + [-q_hat[2]]
    _, t1 = losses.get(9, theta="view")(p_hat, q_hat, p, q)
    _, t2 = losses.get(9, theta="view")(p_hat, flipped, p, -q)
    for name in t1:
        assert t2[name].item() == pytest.approx(t1[name].item(), rel=1e-12)


def test_view_direction_matches_geometry():
    g = torch.Generator().manual_seed(1)
    q = torch.randn(6, 4, generator=g, dtype=torch.float64)
    v = losses._view_direction(q)
    np.testing.assert_allclose(v.numpy(), geometry.view_direction(q.numpy()), atol=1e-12)


# --- gradients ----------------------------------------------------------------------------------


def random_batch(seed, n=3):
    g = torch.Generator().manual_seed(seed)
    r = lambda *s: torch.randn(*s, generator=g, dtype=torch.float64)  # noqa: E731
    return [r(n, 3) for _ in range(3)], [r(n, 4) for _ in range(3)], r(n, 3), r(n, 4)


@pytest.mark.parametrize("loss_id", [0, 1, 2, 3, 4, 5, 6, 7, 8, 9])
def test_gradcheck(loss_id):
    p_hat, q_hat, p, q = random_batch(loss_id)
    inputs = tuple(t.requires_grad_() for t in [*p_hat, *q_hat, p, q])
    for theta in ["view", "position"]:
        for reduction in ["batch_norm", "mean"]:
            options = {"reduction": reduction} | ({} if loss_id == 0 else {"theta": theta})
            loss = losses.get(loss_id, **options)

            def f(*x, loss=loss):
                return loss(list(x[0:3]), list(x[3:6]), x[6], x[7])[0]

            assert torch.autograd.gradcheck(f, inputs, eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("loss_id", [0, 1, 2, 3, 4, 5, 6, 9])
@pytest.mark.parametrize("reduction", ["batch_norm", "mean"])
def test_finite_gradient_when_d_is_zero(loss_id, reduction):
    p_hat, q_hat, p, q = random_batch(100 + loss_id)
    p_hat[2] = p.clone()  # d = 0 for every sample: θ undefined
    for theta in ["view", "position"]:
        leaves = [t.detach().clone().requires_grad_() for t in [*p_hat, *q_hat]]
        options = {"reduction": reduction} | ({} if loss_id == 0 else {"theta": theta})
        total, terms = losses.get(loss_id, **options)(leaves[:3], leaves[3:], p, q)
        total.backward()
        assert torch.isfinite(total)
        for leaf in leaves:  # aux positions get no gradient in IDs 5-9 (grad None)
            assert leaf.grad is None or torch.isfinite(leaf.grad).all()
        assert leaves[2].grad is not None
        for name in ("angle", "d2_theta", "d", "d2_alpha"):
            if name in terms:  # an undefined angle counts as aligned: the term is 0 at d = 0
                assert terms[name].item() == 0.0
        assert leaves[2].grad.abs().max() < 1e3  # no 1/eps blow-up from the angle


def test_mixed_batch_zero_and_nonzero_d():
    p_hat, q_hat, p, q = random_batch(7)
    p_hat[2] = p_hat[2].clone()
    p_hat[2][1] = p[1]  # only sample 1 has d = 0
    leaf = p_hat[2].clone().requires_grad_()
    total, _ = losses.get(4, theta="position")(p_hat[:2] + [leaf], q_hat, p, q)
    total.backward()
    assert torch.isfinite(leaf.grad).all()
    assert leaf.grad[0].abs().sum() > 0  # the other samples still get a gradient


def test_zero_ground_truth_position_reading():
    # θ_pos and α_pos are undefined for a camera at the world origin: the angle terms vanish.
    p_hat, q_hat, p, q = sample_a()
    zero = torch.zeros_like(p)
    _, terms = losses.get(9, theta="position")([*p_hat[:2], p_hat[2] - p], q_hat, zero, q)
    assert terms["d2_theta"].item() == 0.0 and terms["d2_alpha"].item() == 0.0
    assert terms["d"].item() == pytest.approx(5.0)


def test_float32_inputs():
    p_hat, q_hat, p, q = sample_a(torch.float32)
    total, _ = losses.get(6)(p_hat, q_hat, p, q)
    assert total.dtype == torch.float32
    assert total.item() == pytest.approx(1885.0, rel=1e-6)


# --- learned weighting --------------------------------------------------------------------------


def test_learned_weighting():
    p_hat, q_hat, p, q = sample_a()
    lw = losses.LearnedWeighting()
    # L_x = 0.3·1 + 0.3·2 + 5 = 5.9, L_q = 0.3·2 + 0.3·3 + 1 = 2.5, s_x = 0, s_q = −3:
    # L = 5.9·e⁰ + 0 + 2.5·e³ − 3
    total, terms = lw(p_hat, q_hat, p, q)
    assert total.item() == pytest.approx(5.9 + 2.5 * math.exp(3) - 3, rel=1e-6)
    assert terms["L_x"].item() == pytest.approx(5.9)
    assert {n for n, _ in lw.named_parameters()} == {"s_x", "s_q"}
    total.backward()
    # ∂L/∂s_x = 1 − L_x e^{−s_x} = −4.9; ∂L/∂s_q = 1 − L_q e^{3}
    assert lw.s_x.grad.item() == pytest.approx(1 - 5.9, rel=1e-6)
    assert lw.s_q.grad.item() == pytest.approx(1 - 2.5 * math.exp(3), rel=1e-5)


def test_gamma_weighs_the_geometric_terms_of_the_proposed_loss():
    import torch

    from geoloss import losses

    torch.manual_seed(0)
    p_hat = [torch.randn(4, 3, dtype=torch.float64) for _ in range(3)]
    q_hat = [torch.randn(4, 4, dtype=torch.float64) for _ in range(3)]
    p = torch.randn(4, 3, dtype=torch.float64)
    q = torch.nn.functional.normalize(torch.randn(4, 4, dtype=torch.float64), dim=1)
    _, base = losses.get(6)(p_hat, q_hat, p, q)
    total, terms = losses.get(6, gamma=(2.0, 0.5))(p_hat, q_hat, p, q)
    assert torch.allclose(terms["d2_theta"], 2.0 * base["d2_theta"])
    assert torch.allclose(terms["d"], 0.5 * base["d"])
    assert torch.allclose(terms["rotation_3"], base["rotation_3"])
    assert torch.allclose(total, sum(terms.values()))
