"""Our dataset-size table beside the thesis' tab:datasetsizes."""

import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from geoloss import datasets, tables, thesis


def test_thesis_table_matches_the_thesis_averages():
    sizes = thesis.dataset_sizes()
    assert len(sizes) == 19
    seven = sizes[sizes.dataset == "7scenes"]
    # the thesis prints the 7Scenes averages as 3714 train / 2429 test
    assert seven.n_train.mean() == pytest.approx(3714, abs=1)
    assert seven.n_test.mean() == pytest.approx(2429, abs=1)


@pytest.mark.parametrize(("dataset", "scene", "expected"), [
    ("7scenes", "chess", ("7scenes", "chess")),
    ("cambridge", "kings_college", ("cambridge", "KingsCollege")),
    ("synthetic", "chess", ("7scenes", "chess")),
    ("synthetic", "university-office", ("university", "office")),
    ("synthetic", "uwa-lab-rich", ("uwa", "uwa-lab")),
    ("synthetic", "uni_office", ("university", "office")),
    ("synthetic", "uwa_lab_plain", ("uwa", "uwa-lab")),
    ("synthetic", "kingscollege", ("cambridge", "KingsCollege")),
    ("synthetic", "office", ("7scenes", "office")),
    ("synthetic", "uni_coffee", ("university", "coffeeroom")),  # the thesis: "Coffee Room"
    ("synthetic", "uni", None),
    ("mine", "kitchen", None),
])
def test_thesis_scene_for(dataset, scene, expected):
    assert tables.thesis_scene_for(dataset, scene) == expected


def test_dataset_sizes_puts_ours_beside_the_thesis(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "synthetic" / "chess"
    positions = {1: [[0, 0, 0], [1, 0.5, 2]], 2: [[0.2, 0.1, 0.3]]}
    for seq, ps in positions.items():
        for i, p in enumerate(ps):
            rgb = rng.integers(0, 255, (12, 16, 3), dtype=np.uint8)
            datasets.write_7scenes_frame(root, seq, i, rgb, np.array(p, float), np.array([1.0, 0, 0, 0]))
    datasets.write_7scenes_splits(root, [1], [2])
    table = tables.dataset_sizes(tmp_path)
    chess = table[(table.dataset == "7scenes") & (table.scene == "chess")].iloc[0]
    assert chess.source == "synthetic/chess"
    assert (chess.n_train, chess.n_test) == (2, 1)
    assert chess.extents_m == "1×0.5×2"
    assert chess.thesis_n_train == 4000
    assert table.n_train.notna().sum() == 1
    assert len(table) == 19


_THESIS = sorted((Path(__file__).resolve().parents[2] / "shared" / "thesis").glob("*.txt"))


@pytest.mark.skipif(not _THESIS, reason="the thesis text (../shared/thesis) is not beside this checkout")
def test_thesis_line_citations_hold_the_cited_numbers():
    from geoloss import thesis

    lines = _THESIS[0].read_text().splitlines()
    for row in thesis.THESIS_SFM_RESULTS:
        assert f"${row['registered']}$" in lines[row["line"] - 1], row
    for row in thesis.THESIS_FEATURE_RICH:
        assert f"${row['position_m']:.2f}$m" in lines[row["line"] - 1], row
    for row in thesis.benchmark_results().itertuples():
        cell = (f"{row.position_m:{f}}m, " for f in (".2f", ".1f"))
        line = lines[row.line - 1].replace("$", "").replace("\\bm{", "").replace("}", "")
        assert any(c in line for c in cell), row
    for avg in thesis.THESIS_BENCHMARK_AVERAGES.values():
        assert lines[avg["line"] - 1].strip().startswith("Average"), avg
    claim = thesis.THESIS_BENCHMARK_CLAIM
    for value in (claim["position_pct"], claim["rotation_pct"]):
        assert f"${-value:.2f}$\\%" in lines[claim["line"] - 1]
    cost = thesis.THESIS_BENCHMARK_COST
    text = " ".join(lines[n - 1] for n in cost["lines"])
    for figure in ("10:21:31", "10:23:33", "16.8", "8015", "10947", "200"):
        assert figure in text, figure
    assert cost["training_s"]["posenet"] == 10 * 3600 + 21 * 60 + 31


def test_thesis_benchmark_rows_give_the_averages_the_thesis_prints():
    # the printed averages are the means of the printed cells: a typo in a cell shows up here
    # (tolerance: the cells' and the average's rounding, 0.005 m / 0.05° each)
    rows = thesis.benchmark_results()
    assert len(rows) == 80 and set(rows.method) == set(thesis.THESIS_METHODS)
    for dataset, avg in thesis.THESIS_BENCHMARK_AVERAGES.items():
        group = rows[(rows.dataset == dataset) & rows.scene.isin(avg["scenes"])]
        for method, (m, deg) in ((k, v) for k, v in avg.items() if k in thesis.THESIS_METHODS):
            cells = group[group.method == method]
            assert len(cells) == len(avg["scenes"]), (dataset, method)
            assert cells.position_m.mean() == pytest.approx(m, abs=0.011), (dataset, method)
            assert cells.rotation_deg.mean() == pytest.approx(deg, abs=0.11), (dataset, method)


def test_styled_keeps_row_labels_and_hides_a_counting_index():
    """2.1's and 2.2's baseline tables are indexed by method: a reader must see which row is the
    mean pose (the index was hidden for every table once, leaving numbers without labels)."""
    labelled = pd.DataFrame({"median position m": [0.2, 0.9]}, index=pd.Index(["ID 0", "mean training pose"],
                                                                               name="method"))
    html = tables.styled(labelled).to_html()
    assert re.search(r"<th[^>]*>ID 0</th>", html) and re.search(r"<th[^>]*>mean training pose</th>", html)
    counted = tables.styled(labelled.reset_index()).to_html()
    assert not re.search(r"<th[^>]*>0</th>", counted)  # 0 … n − 1 counts rows: hidden
    assert re.search(r"<td[^>]*>ID 0</td>", counted)
