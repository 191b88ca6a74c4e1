"""Smoothing derivative for irregular tracks: exactness, Savitzky-Golay equivalence,
and the documented noise gain and bias against a known trajectory with seeded noise."""

import numpy as np
import pytest
from scipy import signal

from ptv.analysis import derivative_bias, derivative_noise_gain, velocity
from ptv.errors import InputError

DT = 1.0 / 9000.0  # s


@pytest.mark.parametrize("window,order", [(5, 1), (5, 2), (7, 2), (9, 3), (11, 4), (15, 2)])
def test_regular_sampling_is_savitzky_golay(window, order):
    rng = np.random.default_rng(window * 10 + order)
    t = np.arange(120) * DT
    x = 3 * np.sin(2 * np.pi * t / 0.006) + 0.05 * rng.standard_normal(t.size)
    ref = signal.savgol_filter(x, window, order, deriv=1, delta=DT, mode="interp") * 1e-3
    np.testing.assert_allclose(velocity(t, x, window=window, order=order), ref,
                               rtol=1e-9, atol=1e-9 * np.abs(ref).max())


def test_units_and_polynomial_exactness_with_gaps():
    rng = np.random.default_rng(1)
    frames = np.sort(rng.choice(400, 250, replace=False))
    t = frames * DT
    # x in um, t in s: x = 1000 t um is 1000 um/s = 1 mm/s
    v1 = velocity(t, 1000.0 * t, window=7, order=1)
    # a sample whose window holds fewer than order + 2 samples gets NaN
    assert np.isfinite(v1).mean() > 0.9
    np.testing.assert_allclose(v1[np.isfinite(v1)], 1.0, rtol=1e-9)
    # a quadratic is reproduced exactly by order >= 2, whatever the sampling
    tc = t - t.mean()
    x = 2.0 + 500 * tc + 4e6 * tc**2
    v = velocity(t, x, window=9, order=2)
    ok = np.isfinite(v)
    assert ok.mean() > 0.95
    np.testing.assert_allclose(v[ok], (500 + 8e6 * tc[ok]) * 1e-3, rtol=1e-7, atol=1e-9)


def test_gaps_and_nans():
    t = np.r_[np.arange(20), np.arange(60, 80)] * DT  # a 40-frame gap
    x = 1000.0 * t
    x[5] = np.nan
    v = velocity(t, x, window=5, order=2)
    assert np.isnan(v[5])
    # the sides of the gap are treated as track ends (the window slides away from
    # the gap; still exact for a line), nothing is interpolated across it
    np.testing.assert_allclose(v[np.isfinite(v)], 1.0, rtol=1e-9)
    assert np.isfinite(v).sum() == 39
    # isolated samples (window holds fewer than order + 2) give NaN
    t2 = np.array([0, 1, 2, 3, 50, 100, 101, 102, 103]) * DT
    v2 = velocity(t2, 1000.0 * t2, window=5, order=2)
    assert np.isnan(v2[4]) and np.all(np.isfinite(np.delete(v2, 4)))


def test_invalid_arguments():
    t = np.arange(10) * DT
    for kw in [dict(window=6), dict(window=5, order=4), dict(window=5, order=0), dict(window=1)]:
        with pytest.raises(InputError):
            velocity(t, t, **kw)
    with pytest.raises(InputError):
        velocity(t[::-1], t)
    with pytest.raises(InputError):
        velocity(t, t[:-1])


@pytest.mark.parametrize("window", [5, 9, 15])
def test_noise_gain_and_bias_formulas(window):
    m = (window - 1) // 2
    # closed forms in velocity()'s docstring, order 2
    assert derivative_noise_gain(window, 2) == pytest.approx(np.sqrt(3 / (m * (m + 1) * (2 * m + 1))))
    k, beta = derivative_bias(window, 2)
    assert k == 3 and beta == pytest.approx((3 * m * m + 3 * m - 1) / 30)
    assert derivative_bias(window, 4)[0] == 5


@pytest.mark.parametrize("window,order", [(7, 2), (15, 2), (11, 4)])
def test_noise_and_bias_against_known_trajectory(window, order):
    """x = A sin(w t) plus white noise: the mean error is the bias formula, the scatter
    the noise-gain formula (interior samples, where the window is centred)."""
    rng = np.random.default_rng(window + 100 * order)
    A, period, sigma = 3.0, 0.01, 0.05  # um, s, um: a 10 ms orbit sampled at 9 kHz
    w = 2 * np.pi / period
    t = np.arange(400) * DT
    x_true = A * np.sin(w * t)
    v_true = A * w * np.cos(w * t) * 1e-3  # mm/s
    m = (window - 1) // 2
    inner = slice(m, t.size - m)
    n_seeds = 200
    err = np.array([velocity(t, x_true + sigma * rng.standard_normal(t.size),
                             window=window, order=order)[inner] - v_true[inner]
                    for _ in range(n_seeds)])
    # noise: sigma / dt * G (mm/s); the std over 200 x 386 samples is known to ~0.5%,
    # neighbouring samples are correlated, so allow 5%
    gain = derivative_noise_gain(window, order)
    noise = err - err.mean(axis=0)  # remove the (deterministic) bias
    assert noise.std() == pytest.approx(sigma / DT * gain * 1e-3, rel=0.05)
    # bias: beta x^(k) dt^(k-1), with x^(3) = -A w^3 cos, x^(5) = A w^5 cos
    k, beta = derivative_bias(window, order)
    xk = A * w**k * np.cos(w * t[inner]) * (-1) ** ((k - 1) // 2)
    predicted = beta * xk * DT ** (k - 1) * 1e-3
    mean_err = err.mean(axis=0)
    # exact bias of the linear filter for a sinusoid (transfer function) ...
    c = signal.savgol_coeffs(window, order, deriv=1, delta=1.0, use="dot")
    j = np.arange(-m, m + 1)
    exact = A * np.cos(w * t[inner]) * (np.sum(c * np.sin(j * w * DT)) / DT - w) * 1e-3
    # ... is what the noise-free estimate has, to rounding
    clean = velocity(t, x_true, window=window, order=order)[inner] - v_true[inner]
    np.testing.assert_allclose(clean, exact, atol=1e-9 * np.abs(v_true).max())
    # the leading-order formula is off by the next Taylor term, beta' x^(k+2) dt^(k+1)
    # (relative size ~ (m w dt)^2 / 10 <= 3% here); allow twice that term
    beta_next = np.sum(c * j ** (k + 2)) / np.prod(np.arange(1, k + 3))
    next_term = abs(beta_next) * A * w ** (k + 2) * DT ** (k + 1) * 1e-3
    np.testing.assert_allclose(clean, predicted, atol=2 * next_term)
    assert np.abs(predicted).max() > 10 * next_term  # the check is not vacuous
    # and the noisy mean recovers the bias within 5 standard errors of the mean
    se = sigma / DT * gain * 1e-3 / np.sqrt(n_seeds)
    assert np.all(np.abs(mean_err - exact) < 5 * se + 1e-12)


def test_the_coefficients_are_scipys_savgol_coeffs_bit_for_bit():
    # written out (ptv.analysis._derivative._savgol_deriv1) so that the main job does not
    # import scipy.signal: the same least-squares solve, the same doubles
    from ptv.analysis._derivative import _savgol_deriv1

    for window in range(2, 32):
        for order in range(0, min(window, 7)):
            want = signal.savgol_coeffs(window, order, deriv=1, delta=1.0, use="dot")
            got = _savgol_deriv1(window, order)
            assert got.dtype == want.dtype and np.array_equal(got, want), (window, order)
    with pytest.raises(ValueError):
        _savgol_deriv1(5, 5)
