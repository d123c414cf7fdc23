"""``geoloss.parallel.side_by_side``: steps in spawned processes give what they give in one."""

from __future__ import annotations

import math
import os
from functools import partial

import pytest

from geoloss.parallel import default_workers, side_by_side


def test_steps_side_by_side_return_their_results_in_the_order_given():
    steps = [partial(math.pow, 2, k) for k in range(5)]
    assert side_by_side(*steps, workers=2) == [1.0, 2.0, 4.0, 8.0, 16.0]
    assert side_by_side(*steps, workers=1) == [1.0, 2.0, 4.0, 8.0, 16.0]
    assert side_by_side(workers=2) == []


def test_a_step_that_raises_raises_here_with_its_own_error():
    with pytest.raises(ValueError, match="invalid literal"):
        side_by_side(partial(int, "12"), partial(int, "twelve"), workers=2)


def test_the_workers_come_from_the_environment(monkeypatch):
    monkeypatch.setenv("GEOLOSS_WORKERS", "1")
    assert default_workers() == 1
    monkeypatch.setenv("GEOLOSS_WORKERS", "0")
    with pytest.raises(ValueError, match="GEOLOSS_WORKERS='0'"):
        default_workers()
    monkeypatch.delenv("GEOLOSS_WORKERS")
    assert default_workers() == (os.cpu_count() or 1)
