"""The background's order statistics against numpy's definitions (exact: same float32 values)."""

import numpy as np
import pytest
from scipy import stats

from ptv.detect import estimate_background
from ptv.detect._background import (
    _count_beyond,
    _sorted_mad,
    _sorted_samples,
    _window_median,
)


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32, np.int32])
@pytest.mark.parametrize("k", [1, 2, 7, 40, 41])
def test_sorted_statistics_match_numpy(dtype, k):
    rng = np.random.default_rng(k)
    if np.issubdtype(dtype, np.integer):
        top = 255 if dtype == np.uint8 else 3000
        sample = rng.integers(0, top, size=(k, 9, 13)).astype(dtype)
        sample[:, 0, :] = 7  # all ties in a row
    else:
        sample = rng.normal(100, 5, size=(k, 9, 13)).astype(dtype)
    srt = _sorted_samples(sample)
    ref = np.sort(sample.reshape(k, -1).T.astype(np.float32), axis=1)
    assert srt.shape == ref.shape
    np.testing.assert_array_equal(srt.astype(np.float32), ref)  # integers <= 2**24: exact
    med = np.median(ref, axis=1)
    # numpy's median of float32 rows is the float32 mean of the middle two: identical bits
    mad = np.median(np.abs(ref - med[:, None]), axis=1)
    np.testing.assert_array_equal(_sorted_mad(srt, med), mad)
    sig = np.full(ref.shape[0], 3.5, np.float32)
    top_rank = int(0.9 * (k - 1))
    top = ref[:, top_rank]
    j0 = np.sum(ref < (top - 4.0 * sig)[:, None], axis=1)
    j1 = np.sum(ref <= (top + 4.0 * sig)[:, None], axis=1)
    cnt = np.maximum(j1 - j0, 1)
    rows = np.arange(ref.shape[0])
    want = 0.5 * (ref[rows, np.minimum(j0 + (cnt - 1) // 2, k - 1)] + ref[rows, np.minimum(j0 + cnt // 2, k - 1)])
    np.testing.assert_array_equal(_window_median(srt, sig, top_rank), want)


def test_count_beyond_matches_numpy():
    rng = np.random.default_rng(3)
    sample = rng.integers(0, 255, size=(30, 500)).astype(np.uint8)
    scale = rng.uniform(0.8, 1.2, 30).astype(np.float32)
    med = rng.uniform(50, 200, 500).astype(np.float32)
    sigma = rng.uniform(1, 20, 500).astype(np.float32)
    hi, lo = np.zeros(500, np.int64), np.zeros(500, np.int64)
    _count_beyond(sample, scale, med, sigma, np.float32(5.0), hi, lo, True)
    dev = (sample / scale[:, None] - med) / sigma
    np.testing.assert_array_equal(hi, np.count_nonzero(dev > 5.0, axis=0))
    np.testing.assert_array_equal(lo, np.count_nonzero(dev < -5.0, axis=0))


def _expected_sample_median(lam, n):
    """E of the median (mean of the middle two order statistics) of n Poisson(lam) draws."""
    F = stats.poisson.cdf(np.arange(0, int(lam * 3)), lam)
    # X_(r) > x  <=>  fewer than r draws <= x:  E[X_(r)] = sum_x P(Binomial(n, F(x)) < r)
    return 0.5 * sum(float(np.sum(stats.binom.cdf(r - 1, n, F))) for r in (n // 2, n // 2 + 1))


def test_background_of_poisson_stack():
    rng = np.random.default_rng(0)
    stack = rng.poisson(100.0, size=(200, 64, 64)).astype(np.uint8)
    bg = estimate_background(stack, dark_objects=False)
    # the per-pixel median has a standard deviation of ~1.25 sqrt(100 / 200) = 0.9: over
    # 4096 px the mean has 0.014; 0.07 is 5 of those
    assert abs(float(bg.image.mean()) - _expected_sample_median(100.0, 200)) < 0.07
    # noise sqrt(100): the MAD of integer counts moves in steps of 0.5 count (7 % of
    # its 6.7), averaged over 5 x 5 px; 5 % covers that
    assert abs(bg.noise / 10.0 - 1.0) < 0.05
