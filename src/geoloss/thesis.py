"""The thesis' published numbers, typed in from its LaTeX source, to print beside ours.

Each table names its label in the thesis (``../shared/thesis``) so a reader can check it.
"""

from __future__ import annotations

import pandas as pd

# tab:datasetsizes — extents in metres (x × y × z, or x × z where no height is given),
# number of training and test images.
_DATASET_SIZES = [
    # dataset, scene, extents, n_train, n_test
    ("7scenes", "chess", (3, 2, 1), 4000, 2000),
    ("7scenes", "fire", (2.5, 1, 1), 2000, 2000),
    ("7scenes", "heads", (2, 0.5, 1), 1000, 1000),
    ("7scenes", "office", (2.5, 2, 1.5), 6000, 4000),
    ("7scenes", "pumpkin", (2.5, 2, 1), 4000, 2000),
    ("7scenes", "redkitchen", (4, 3, 1.5), 7000, 5000),
    ("7scenes", "stairs", (2.5, 2, 1.5), 2000, 1000),
    ("university", "office", (7, 4.5), 2196, 1099),
    ("university", "meeting", (6.5, 2), 1701, 945),
    ("university", "kitchen", (6, 7), 2076, 990),
    ("university", "conference", (5.5, 7.5), 1838, 949),
    ("university", "coffeeroom", (6, 9), 2071, 959),
    ("cambridge", "GreatCourt", (95, 80), 1532, 760),
    ("cambridge", "KingsCollege", (140, 40), 1220, 343),
    ("cambridge", "OldHospital", (50, 40), 895, 182),
    ("cambridge", "ShopFacade", (35, 25), 231, 103),
    ("cambridge", "StMarysChurch", (80, 60), 1487, 530),
    ("cambridge", "Street", (500, 100), 3015, 2923),
    ("uwa", "uwa-lab", (3.3, 2.7, 4.6), 2288, 1000),
]


def format_extents(extents: tuple[float, ...]) -> str:
    """``(3, 2, 1)`` → ``'3×2×1'``."""
    return "×".join(f"{v:g}" for v in extents)


def dataset_sizes() -> pd.DataFrame:
    """``tab:datasetsizes``: columns dataset, scene, extents_m (text), n_train, n_test."""
    return pd.DataFrame(
        [(d, s, format_extents(e), n_tr, n_te) for d, s, e, n_tr, n_te in _DATASET_SIZES],
        columns=["dataset", "scene", "extents_m", "n_train", "n_test"],
    )
