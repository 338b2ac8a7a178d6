"""redlink_sim.latency.LatencyStats: fixed memory however long the run, percentiles of
the whole run within 0.05 % of numpy's, the recent window exact."""

from __future__ import annotations

import numpy as np
import pytest

from redlink_sim.latency import N_BINS, LatencyStats


def filled(values, window=1000):
    stats = LatencyStats(window=window)
    for v in values:
        stats.add(float(v))
    return stats


@pytest.mark.parametrize("q", [0, 1, 50, 90, 99, 99.9, 100])
def test_whole_run_percentiles_match_numpy(q):
    rng = np.random.default_rng(3)
    # Answer latencies of a real-time run: around 0.15 ms, a tail to a few ms, rare stalls.
    values = np.concatenate([rng.lognormal(np.log(1.5e-4), 0.3, 20000), rng.uniform(1e-3, 5e-3, 30), [0.1]])
    stats = filled(values)
    assert stats.percentile(q) == pytest.approx(np.percentile(values, q), rel=6e-4)


def test_recent_window_is_exact_and_covers_only_the_last_values():
    values = np.concatenate([np.full(5000, 1e-3), np.linspace(1e-4, 2e-4, 1000)])
    stats = filled(values, window=1000)
    assert stats.percentile(50, recent=True) == np.median(values[-1000:])
    assert stats.percentile(100, recent=True) == 2e-4
    assert stats.percentile(50) == pytest.approx(1e-3, rel=6e-4)     # the whole run: mostly 1 ms
    assert len(stats) == 6000


def test_fewer_values_than_the_window():
    stats = filled([3e-4, 1e-4, 2e-4], window=1000)
    assert stats.percentile(50, recent=True) == 2e-4
    assert stats.percentile(50) == pytest.approx(2e-4, rel=6e-4)
    assert stats.percentile(100) == 3e-4


def test_memory_is_fixed_and_extremes_land_in_the_end_bins():
    stats = filled([0.0, 1e-9, 5e4])          # zero, below the first edge, beyond the last
    assert stats.counts.shape == (N_BINS,) and stats.counts.sum() == 3
    assert stats.counts[0] == 2 and stats.counts[-1] == 1
    odd = filled([1e-4, float("inf"), float("nan")])
    assert odd.counts[-1] == 2 and len(odd) == 3
    assert stats.percentile(100) == 5e4        # in the overflow bin: the exact largest
    assert stats.percentile(99) == pytest.approx(np.percentile([0.0, 1e-9, 5e4], 99), rel=1e-9)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="no latencies"):
        LatencyStats().percentile(50)
    with pytest.raises(ValueError, match="q = 101"):
        filled([1e-4]).percentile(101)
    with pytest.raises(ValueError, match="window = 0"):
        LatencyStats(window=0)
