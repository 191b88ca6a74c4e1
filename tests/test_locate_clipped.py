"""Dark tracers on a background near full scale (a lamp set close to saturation; issue 15).

The MLE fit leaves out the clipped pixels, and for bright spots also the pixels whose
expectation comes within 4 noise sd of the clipping level (a censored sample).  For a
dark spot that rule left out the whole background of a window whose level lies that
close to full scale, and the fit, with no level to measure the dip against, was
rejected (bench_robustness's "saturated": in-focus recall 0.68).
"""

import numpy as np
from scipy.spatial import cKDTree

from ptv.detect import locate_tracers
from ptv.synth._spots import spot_expectation


def test_dark_spots_on_a_nearly_clipped_background():
    rng = np.random.default_rng(7)
    shape = (64, 128)
    grid = np.array([[x, y] for x in np.arange(12, 120, 12.0) for y in (12.3, 31.7, 50.2)])
    spots = grid + rng.uniform(-0.5, 0.5, grid.shape)
    # background at 97 % of 255 with noise sd 5 (the bench's 8-bit camera there): ~5 %
    # of the background pixels clip at 255
    mu = spot_expectation(shape, spots, sigma_px=0.7, counts=150.0, background=0.97 * 255, polarity="dark")
    n_found, err = 0, []
    for _ in range(3):
        frame = np.clip(np.rint(mu + rng.normal(0, 5.0, shape)), 0, 255).astype(np.uint8)
        assert np.mean(frame == 255) > 0.02  # the case: a clipped background
        f = locate_tracers(frame, 5, polarity="dark", sigma=0.7)
        d = cKDTree(f[["x", "y"]].to_numpy()).query(spots)[0]
        n_found += int(np.sum(d < 0.5))
        err.extend(d[d < 0.5])
        # no detection away from the spots (threshold 6 sd over 8192 px)
        assert len(f) == len(spots)
    assert n_found == 3 * len(spots)
    # the spots' dip of ~49 counts against noise 5: a CRB of ~0.1 px per axis (0.7 px
    # spots, sigma * sqrt(4 pi) * noise / N); 0.2 px RMS allows for the censored level
    assert np.sqrt(np.mean(np.square(err))) < 0.2
