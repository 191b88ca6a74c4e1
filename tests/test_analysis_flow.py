"""Flow maps on known fields with seeded noise."""

import numpy as np
import pytest

from ptv.analysis import bin_flow
from ptv.errors import InputError


def test_solid_body_rotation():
    rng = np.random.default_rng(0)
    n, omega, sigma = 40_000, 0.3, 0.05  # samples, mm/s per um, mm/s
    x = rng.uniform(-6, 6, n)
    y = rng.uniform(-4, 4, n)
    vx, vy = -omega * y, omega * x
    m = bin_flow(x, y, vx + sigma * rng.standard_normal(n), vy + sigma * rng.standard_normal(n),
                 bins=(12, 8), range=((-6, 6), (-4, 4)))
    assert m.count.shape == (8, 12) and m.vx_mean.shape == (8, 12)  # [iy, ix]
    ref, _, _ = np.histogram2d(x, y, bins=(12, 8), range=((-6, 6), (-4, 4)))
    np.testing.assert_array_equal(m.count, ref.T)
    assert m.count.sum() == n
    # the field is linear, so a bin's mean velocity is the field at the bin's mean
    # position: compare with that, within 5 standard errors of the bin mean
    # (noise plus the field's spread across the bin)
    sx, _, _ = np.histogram2d(x, y, bins=(12, 8), range=((-6, 6), (-4, 4)), weights=x)
    sy, _, _ = np.histogram2d(x, y, bins=(12, 8), range=((-6, 6), (-4, 4)), weights=y)
    xm, ym = (sx / ref).T, (sy / ref).T
    assert np.all(np.abs(m.vx_mean - (-omega * ym)) < 5 * sigma / np.sqrt(m.count))
    assert np.all(np.abs(m.vy_mean - omega * xm) < 5 * sigma / np.sqrt(m.count))
    # and close to the field at the bin centre (bin-averaging of a linear field is exact
    # up to the scatter of the mean position, bin width / sqrt(12 n))
    xc, yc = np.meshgrid(m.x_centres_um, m.y_centres_um)
    tol = 5 * (sigma + omega * 1.0 / np.sqrt(12)) / np.sqrt(m.count)
    assert np.all(np.abs(m.vy_mean - omega * xc) < tol)
    # std: noise plus the field's spread across a 1 um bin: sqrt(sigma^2 + omega^2 / 12)
    expected = np.sqrt(sigma**2 + omega**2 / 12)
    # relative standard error of a sample std is 1/sqrt(2(n-1)), n ~ 400: 3.5%; 5 of those
    assert np.all(np.abs(m.vx_std / expected - 1) < 5 / np.sqrt(2 * (m.count - 1)))


def test_uniform_flow_noise_and_empty_bins():
    rng = np.random.default_rng(1)
    n, sigma = 5000, 0.1
    x = rng.uniform(0, 10, n)
    y = rng.uniform(0, 2, n)  # leaves the upper half of the range empty
    m = bin_flow(x, y, 1.2 + sigma * rng.standard_normal(n), sigma * rng.standard_normal(n),
                 bins=(5, 4), range=((0, 10), (0, 4)))
    full = m.count > 0
    # 1 um rows: samples fill the two rows below y = 2 only
    assert m.count.shape == (4, 5) and full[:2].all() and not full[2:].any()
    assert np.all(np.isnan(m.vx_mean[~full])) and np.all(np.isnan(m.vx_std[~full]))
    assert np.all(np.abs(m.vx_mean[full] - 1.2) < 5 * sigma / np.sqrt(m.count[full]))
    assert np.all(np.abs(m.vy_std[full] / sigma - 1) < 5 / np.sqrt(2 * (m.count[full] - 1)))
    np.testing.assert_allclose(m.vx_sem[full], m.vx_std[full] / np.sqrt(m.count[full]))
    df = m.to_frame()
    assert len(df) == 20 and df["count"].sum() == n


def test_small_exact_example():
    # bin [0,1) x [0,1) gets vx = 1, 2, 3: mean 2, sample std 1; a single sample: std NaN
    x = np.array([0.1, 0.5, 0.9, 1.5, 5.0, np.nan])
    y = np.array([0.2, 0.2, 0.7, 0.5, 0.5, 0.5])
    vx = np.array([1.0, 2.0, 3.0, 7.0, 9.0, 1.0])
    vy = np.zeros(6)
    m = bin_flow(x, y, vx, vy, bins=(np.array([0.0, 1.0, 2.0]), np.array([0.0, 1.0])))
    np.testing.assert_array_equal(m.count, [[3, 1]])  # x = 5 outside, NaN dropped
    np.testing.assert_allclose(m.vx_mean, [[2.0, 7.0]])
    assert m.vx_std[0, 0] == pytest.approx(1.0) and np.isnan(m.vx_std[0, 1])
    with pytest.raises(InputError):
        bin_flow(x, y[:-1], vx, vy, bins=2)


def test_samples_on_bin_edges_and_outside():
    # bins [0,1), [1,2), [2,3] in x and [0,2), [2,4] in y (numpy.histogram2d's rule: the
    # last bin closed); samples on inner edges go right, on the last edge into the last
    # bin, beyond the range nowhere: per bin, the mean and sample std of exactly the
    # values assigned by hand below
    x = np.array([0.0, 1.0, 1.0, 2.5, 3.0, 3.0, 0.5, 0.5, -0.1, 3.1, 1.5])
    y = np.array([0.0, 2.0, 2.0, 4.0, 4.0, 1.0, 1.0, 1.0, 1.0, 1.0, 4.1])
    vx = np.array([1.0, 2.0, 4.0, 3.0, 5.0, 6.0, 2.0, 3.0, 50.0, 60.0, 70.0])
    vy = -vx
    m = bin_flow(x, y, vx, vy, bins=(3, 2), range=((0, 3), (0, 4)))
    groups = {(0, 0): [0, 6, 7], (1, 1): [1, 2], (2, 1): [3, 4], (2, 0): [5]}  # (ix, iy): samples
    count = np.zeros((2, 3), int)
    for (ix, iy), rows in groups.items():
        count[iy, ix] = len(rows)
        assert m.vx_mean[iy, ix] == pytest.approx(np.mean(vx[rows]), rel=1e-12)
        assert m.vy_mean[iy, ix] == pytest.approx(np.mean(vy[rows]), rel=1e-12)
        if len(rows) > 1:
            assert m.vx_std[iy, ix] == pytest.approx(np.std(vx[rows], ddof=1), rel=1e-12)
        else:
            assert np.isnan(m.vx_std[iy, ix])
    np.testing.assert_array_equal(m.count, count)
    assert np.isnan(m.vx_mean[count == 0]).all()
