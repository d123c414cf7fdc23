"""The thesis' loss formulations (table ``tab:lossforms``, IDs 0-9 and 6*), learned weighting and
Kendall & Cipolla's geometric reprojection loss (:class:`ReprojectionLoss`, the thesis' "Geometric
PoseNet" column).

Every loss is called as ``loss(p_hat, q_hat, p, q) -> (total, terms)`` (the reprojection loss
also takes the images' scene points, ``points=(X_NM3, valid_NM)``):

* ``p_hat``, ``q_hat``: sequences of the regressors' outputs, ``p_hat[i]`` N×3 (metres) and
  ``q_hat[i]`` N×4 (quaternion ``(w, x, y, z)``, not necessarily unit), in the order of the
  thesis' ``i = 1, 2, 3`` (the last one, ``p_hat[-1]``, is the thesis' final regressor p̂_3);
* ``p``, ``q``: ground-truth camera centres N×3 and camera-to-world quaternions N×4
  (:mod:`geoloss.geometry`'s convention);
* ``total``: a 0-d tensor, the sum of ``terms``; ``terms``: the weighted contributions by name
  (``position_1``, ``rotation_1``, …, ``angle``, ``d2_theta``, ``d``, ``d2_alpha``).

Symbols are the thesis' (its list under ``tab:lossforms``):

* ω_i, β_i: weights of the i-th regressor's position and rotation errors, ω = (0.3, 0.3, 1),
  β = (150, 150, 500); β already contains the ω factor (Kendall's Caffe files: 150 = "Beta*0.3").
* d = p̂_3 − p, the displacement of the final prediction.
* θ = ∠(d, **p**) and α = ∠(**p**, p̂_3), where the thesis' **p** has two readings, chosen with
  ``theta=``:

  - ``"view"`` (default; the text, eq. ``ztopose`` and figure ``fig:geolossdiag``): **p** is the
    ground-truth camera's viewing direction v = R(q) e_z (our OpenCV camera looks along +z; the
    thesis' ``[R|t]^-1 [0 0 -1]^T`` of its OpenGL camera), so θ = ∠(d, v) ("when θ is small, p̂
    lies in the direction p is facing") and α = ∠(v, v̂_3) with v̂_3 = R(q̂_3) e_z ("α is analogous
    to the rotational error").
  - ``"position"`` (the symbol list: "p, the ground truth position"): θ = ∠(d, p),
    α = ∠(p, p̂_3), both vectors from the world origin.

Reductions over the batch (``reduction=``):

* ``"batch_norm"`` (default; the TF code the thesis adapted): every norm is the norm of the whole
  batch, ‖x‖ → √(Σ_n ‖x_n‖²); a squared norm times an angle factor is summed per sample,
  ‖d‖²(1 − cos θ) → Σ_n ‖d_n‖²(1 − cos θ_n) (so it equals the batch norm squared when all θ_n are
  equal); a bare angle factor is averaged, 512(1 − cos θ) → 512 · mean_n(1 − cos θ_n).
  How the thesis reduced its geometric terms is not stated: this is our choice.
* ``"mean"``: every term per sample, then the mean over the batch.

For one sample both reductions agree.

Numerics and conventions (our choices, also in each docstring):

* The ground-truth q is **not** normalised before ‖q̂_i − q‖ (as in the TF code); pass
  ``normalize_q=True`` to normalise it. Predicted q̂_i are never normalised in ‖q̂_i − q‖
  (PoseNet). Directions R(q) e_z are computed from the normalised quaternions.
* ‖q̂ − q‖ is **not** invariant to q → −q: keep the ground truth on one hemisphere
  (:func:`geoloss.geometry.canonical_quat`, w ≥ 0). The θ and α terms of the ``"view"``
  reading are invariant (R(q) = R(−q)).
* θ is undefined at d = 0 (and α, θ at a zero vector): a cosine of an angle with a vector
  shorter than :data:`ANGLE_EPS` is taken as 1 (the angle term vanishes) with zero gradient, and
  norms have the subgradient 0 at 0, so gradients stay finite when p̂_3 = p.
"""

from __future__ import annotations

import inspect
from typing import Any

from geoloss.losses import formulations as _formulations
from geoloss.losses import kendall as _kendall
from geoloss.losses.formulations import *  # noqa: F403 - the package's public names
from geoloss.losses.formulations import _FUNCTIONS, BETA, IDS, Loss, _view_direction, get  # noqa: F401
from geoloss.losses.kendall import *  # noqa: F403
from geoloss.losses.kendall import REPROJECTION, LearnedWeighting, ReprojectionLoss

__all__ = [*_formulations.__all__, *_kendall.__all__, "build", "formulation_table"]


def build(loss_id: int | str, beta_scale: float = 1.0,
          **options: Any) -> Loss | LearnedWeighting | ReprojectionLoss:
    """The loss a :class:`~geoloss.config.RunConfig` names: an ID of ``tab:lossforms``
    (:func:`get`), ``"learned"`` (:class:`LearnedWeighting`, options its arguments) or
    ``"reprojection"`` (:class:`ReprojectionLoss`: ``omega``, ``n_points``, ``min_depth``,
    ``max_error``). ``beta_scale`` k: β_i → k·β_i (the option's β, else PoseNet's
    :data:`BETA`); a loss without β terms takes only 1."""
    from geoloss.config import LEARNED

    if beta_scale != 1:
        takes_beta = (str(loss_id) in _FUNCTIONS
                      and "beta" in inspect.signature(_FUNCTIONS[str(loss_id)]).parameters)
        if not takes_beta:
            raise ValueError(f"loss {loss_id!r} has no β terms to scale (beta_scale={beta_scale:g})")
        options = {**options, "beta": tuple(beta_scale * b for b in options.get("beta", BETA))}

    for name, cls in ((LEARNED, LearnedWeighting), (REPROJECTION, ReprojectionLoss)):
        if str(loss_id) == name:
            accepted = [n for n in inspect.signature(cls).parameters if n != "n_full"]
            unknown = sorted(set(options) - set(accepted))
            if unknown:
                what = "learned weighting" if name == LEARNED else "the reprojection loss"
                raise ValueError(f"{what} has no option {', '.join(unknown)}; its "
                                 f"options: {', '.join(accepted)}")
            return cls(**options)
    return get(loss_id, **options)


def formulation_table():
    """``tab:lossforms`` as a DataFrame: ID, formula, what it adds, the thesis' Chess medians."""
    import pandas as pd

    return pd.DataFrame([
        {"ID": i.loss_id, "formula": i.formula, "description": i.description,
         "thesis_position_m": i.chess_median_m, "thesis_rotation_deg": i.chess_median_deg,
         "iterations": i.iterations}
        for i in IDS.values()
    ])
