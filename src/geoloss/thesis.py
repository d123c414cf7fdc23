"""The thesis' published numbers, typed in from its LaTeX source, to print beside ours.

Each table names its label in the thesis (``../shared/thesis``) so a reader can check it.
"""

from __future__ import annotations

from typing import Any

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


#: The thesis' ``tab:sfmresults`` (thesis lines 729-764): SfM statistics "extracted directly from
#: SQL databases produced by COLMAP". Matched pairs of row 3 (5.21e6) are ~all 5.40e6 pairs of
#: 3288 images, so the thesis probably counted every pair with any raw match.
THESIS_SFM_RESULTS: tuple[dict[str, Any], ...] = (
    {"id": "0", "scene": "WW, full", "registered": 998, "avg_sift": 3149, "matched_pairs": 1.81e4,
     "avg_matches": 63.06, "points": 1.83e6, "line": 740},
    {"id": "1a", "scene": "WW, lobby", "registered": 202, "avg_sift": 1925, "matched_pairs": 2.03e4,
     "avg_matches": 18.91, "points": 1.64e6, "line": 744},
    {"id": "1b", "scene": "WW, hallway", "registered": 201, "avg_sift": 1459, "matched_pairs": 2.01e4,
     "avg_matches": 12.60, "points": 2.86e6, "line": 745},
    {"id": "1c", "scene": "WW, lab", "registered": 283, "avg_sift": 4019, "matched_pairs": 3.99e4,
     "avg_matches": 16.82, "points": 5.18e6, "line": 746},
    {"id": "2", "scene": "UWA-lab (plain)", "registered": 3042, "avg_sift": 4524,
     "matched_pairs": 5.01e6, "avg_matches": 11.27, "points": 3.31e7, "line": 750},
    {"id": "3", "scene": "UWA-lab (rich)", "registered": 3228, "avg_sift": 1339,
     "matched_pairs": 5.21e6, "avg_matches": 8.85, "points": 4.51e7, "line": 754},
)

#: The thesis' ``tab:featurerichcomp`` (thesis lines 770-795): median errors of networks trained
#: on the SfM labels of the plain and the rich room.
THESIS_FEATURE_RICH: tuple[dict[str, Any], ...] = (
    {"scene": "UWA-lab (plain)", "network": "PoseNet (default)", "loss_id": "0",
     "position_m": 1.27, "rotation_deg": 7.87, "line": 780},
    {"scene": "UWA-lab (plain)", "network": "Proposed", "loss_id": "6",
     "position_m": 1.14, "rotation_deg": 7.90, "line": 781},
    {"scene": "UWA-lab (rich)", "network": "PoseNet (default)", "loss_id": "0",
     "position_m": 0.15, "rotation_deg": 1.17, "line": 785},
    {"scene": "UWA-lab (rich)", "network": "Proposed", "loss_id": "6",
     "position_m": 0.11, "rotation_deg": 0.89, "line": 786},
)
