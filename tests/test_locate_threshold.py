"""The detection threshold from the noise model: ``threshold="auto"``
(ptv.detect._candidates.false_alarm_threshold), checked on pure noise and on faint spots
of known positions."""

import math

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ptv import locate_tracers
from ptv.detect._candidates import _prepare, _roughness, false_alarm_threshold
from ptv.errors import InputError


def _euler(n, sigma_k, box, t):
    return n * _roughness(sigma_k, box) / (2 * math.pi) ** 1.5 * t * math.exp(-0.5 * t * t)


def test_roughness_is_the_gaussians_for_a_wide_box():
    # the box's share of the filter's derivative energy is small: 1 / (2 sigma^2) within 5 %
    assert _roughness(1.0, 11) == pytest.approx(0.5, rel=0.05)
    assert _roughness(1.4, 15) == pytest.approx(1 / (2 * 1.4**2), rel=0.15)


def test_threshold_solves_the_euler_count():
    for n, sk, box in ((32768, 1.0, 11), (4096, 1.0, 11), (1e6, 1.4, 15)):
        t = false_alarm_threshold(n, sk, box)
        assert 3.0 < t < 6.0
        assert _euler(n, sk, box, t) == pytest.approx(0.1, rel=0.01)
    # more pixels, more chances: a higher threshold; capped at the fixed default 6
    assert false_alarm_threshold(4096, 1.0, 11) < false_alarm_threshold(32768, 1.0, 11)
    assert false_alarm_threshold(1e15, 1.0, 11) == 6.0


def test_the_euler_count_bounds_the_extrema_of_white_noise():
    # 200 frames of 64 x 512 white Gaussian noise through the detector's filter (dark
    # extrema): the lattice has fewer extrema than the continuous field's Euler count
    # (measured 0.38 of it at 4.5), so the count is an upper bound, and not a loose one
    rng = np.random.default_rng(1)
    n_frames, t = 200, 4.5
    found = 0
    for _ in range(n_frames):
        img = 100.0 + 10.0 * rng.standard_normal((64, 512))
        p = _prepare(img, 5, "dark", None, t, None, None, (0.0, 0.0, 100.0, "gaussian"))
        found += len(p.cy)
    expected = n_frames * _euler(64 * 512, 1.0, 11, t)  # ~39
    # Poisson counts of ~15: 0.2-1.0 of the bound holds the measured 0.38 with room
    assert 0.2 * expected < found < expected, (found, expected)


def _poisson_spots(rng, n_frames, amplitude, n_spots=25, shape=(64, 256), level=20.0, sigma=1.0):
    h, w = shape
    yy, xx = np.mgrid[0:h, 0:w]
    frames, truth = [], []
    for _ in range(n_frames):
        x = rng.uniform(6, w - 6, n_spots)
        y = rng.uniform(6, h - 6, n_spots)
        keep = np.ones(n_spots, bool)  # spots 8 px apart at least (lone)
        for i in range(n_spots):
            if keep[i]:
                near = np.hypot(x - x[i], y - y[i]) < 8
                near[: i + 1] = False
                keep[near] = False
        x, y = x[keep], y[keep]
        mu = np.full(shape, level)
        for a, b in zip(x, y):
            mu += amplitude * np.exp(-((xx - a) ** 2 + (yy - b) ** 2) / (2 * sigma**2))
        frames.append(rng.poisson(mu).astype(np.uint16))
        truth.append(np.c_[x, y])
    return frames, truth


def test_auto_threshold_on_pure_poisson_noise_finds_almost_nothing():
    rng = np.random.default_rng(2)
    frames, _ = _poisson_spots(rng, 60, 0.0)
    n = sum(len(locate_tracers(f, 5, polarity="bright", threshold="auto", noise="poisson")) for f in frames)
    t = false_alarm_threshold(64 * 256, 1.0, 11)
    assert 4.0 < t < 4.6
    # 0.1 per frame allowed by the bound (6 in 60 frames), ~0.4 of it on the lattice:
    # 20 or more would be a rate 3x the bound's
    assert n < 20, n


def test_auto_threshold_finds_faint_spots_that_6_misses():
    # spots of peak 20 counts over 20 (significance 4-6 at their pixel, as few-photons'
    # in-focus tracers): at the default 6 a third are missed (measured recall 0.69), at
    # "auto" (4.4 here) nearly all are found (0.98), and the detections still lie on
    # spots (precision 1.000 and 0.998 of ~640)
    rng = np.random.default_rng(3)
    frames, truth = _poisson_spots(rng, 30, 20.0)
    out = {}
    for thr in (6.0, "auto"):
        hit = n_true = n_det = n_want = 0
        for f, xy in zip(frames, truth):
            df = locate_tracers(f, 5, polarity="bright", threshold=thr, noise="poisson", sigma=1.0)
            pos = df[["x", "y"]].to_numpy()
            n_want += len(xy)
            n_det += len(pos)
            if len(pos):
                hit += int(np.isfinite(cKDTree(pos).query(xy, distance_upper_bound=1.5)[0]).sum())
                n_true += int(np.isfinite(cKDTree(xy).query(pos, distance_upper_bound=1.5)[0]).sum())
        out[thr] = (hit / n_want, n_true / max(n_det, 1))
    rec6, prec6 = out[6.0]
    rec_a, prec_a = out["auto"]
    assert rec_a > 0.95 and rec_a > rec6 + 0.2, out
    # ~640 detections: a false rate of 2 % would be 13 of them, against the 1 measured
    assert prec_a > 0.98 and prec6 > 0.98, out


def test_a_bad_threshold_is_an_input_error():
    with pytest.raises(InputError, match="threshold"):
        locate_tracers(np.zeros((32, 32), np.uint8), 5, threshold="low")
