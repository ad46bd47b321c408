"""Metrics on hand-made cases with known answers."""

from __future__ import annotations

import numpy as np
import pytest

from swarm_cover_env.core import metrics
from swarm_cover_env.core.zones import Disc


def test_convergence_with_margin_counts_cooperative_only():
    zone = Disc([0.0, 0.0], 10.0)
    pos = np.array([[0, 0, 10], [10.5, 0, 10], [11.5, 0, 10], [50, 0, 10]], float)
    inside = metrics.converged(pos, zone)
    assert inside.tolist() == [True, True, False, False]  # 10.5 < 11 = 10 * 1.1
    assert metrics.converged(pos, zone, margin=0.0).tolist() == [True, False, False, False]
    rate = metrics.convergence_rate(pos, zone, [0, 1, 2])  # agent 3 uncooperative
    assert rate == pytest.approx(2 / 3)
    mask = np.array([True, True, False, False])
    assert metrics.convergence_rate(pos, zone, mask) == 1.0
    batch = np.stack([pos, pos + 100.0])
    np.testing.assert_allclose(metrics.convergence_rate(batch, zone, mask), [1.0, 0.0])
    with pytest.raises(ValueError, match="cooperative has 3 entries"):
        metrics.convergence_rate(pos, zone, np.ones(3, bool))


def test_errors_and_separation():
    pos = np.array([[0.0, 0.0], [3.0, 4.0], [10.0, 0.0]])
    np.testing.assert_allclose(metrics.final_error(pos, np.zeros((3, 2))), [0, 5, 10])
    assert metrics.min_separation(pos) == pytest.approx(5.0)
    assert metrics.min_separation(np.stack([pos, 2 * pos])).tolist() == [5.0, 10.0]
    np.testing.assert_allclose(metrics.tracking_error(pos, pos + [0.0, 1.0]), 1.0)


def test_time_to_rate():
    times = np.array([0.0, 1.0, 2.0, 3.0])
    rates = np.array([[0.0, 0.0], [0.5, 0.2], [0.95, 0.3], [1.0, 0.4]])
    out = metrics.time_to_rate(times, rates, 0.9)
    assert out[0] == 2.0 and np.isnan(out[1])
