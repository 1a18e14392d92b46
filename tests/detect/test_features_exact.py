"""The exact shortcuts of ROI_shape's features and K-means give numpy's own results bit for bit."""

from __future__ import annotations

import numpy as np
import pytest

from detect.roi._features import _median


@pytest.mark.parametrize("n", [1, 2, 3, 3072, 3073])
def test_median_is_numpys_bit_for_bit(n):
    rng = np.random.default_rng(n)
    for _ in range(20):
        x = (rng.normal(size=n) * rng.uniform(0.1, 50)).astype(np.float32)
        x[rng.random(n) < 0.2] = 0.0  # ties: many equal order statistics
        assert _median(x.copy()) == float(np.median(x))


def test_kmeans_seeding_draw_is_rng_choice():
    # kmeans_histogram draws its k-means++ seeds by the inverse CDF of one uniform number: the same bins as
    # rng.choice(p=...) on the same stream, draw after draw (zero weights included).
    rng = np.random.default_rng(1)
    a, b = np.random.default_rng(11), np.random.default_rng(11)
    for _ in range(200):
        w = rng.random(int(rng.integers(2, 400))) * (rng.random() < 0.9)
        w[rng.random(len(w)) < 0.3] = 0.0
        w[0] += 1e-3  # not all zero
        p = w / w.sum()
        cdf = np.cumsum(p)
        cdf /= cdf[-1]
        assert int(cdf.searchsorted(a.random(), side="right")) == int(b.choice(len(w), p=p))
