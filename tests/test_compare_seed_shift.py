"""ptv.compare's period range over the gap frame's uncertainty: seeds moved along the axis."""

import numpy as np
import pandas as pd

from ptv.analysis import orbit_periods
from ptv.compare import _seed_shift_periods


def _loops(pts, T0=0.040, per_um=0.7, duration=0.05, n=241):
    """A stand-in for compare's orbit trace: each point circles the gap centre on an ellipse
    whose period grows by a factor exp(``per_um``) per um of the start's x (on the bim-flow
    pair at d = 6 um a seed moved 0.1 um along the axis changes the period 6-9 %)."""
    t = np.linspace(0.0, duration, n)
    rows = []
    for i, (x0, y0, _) in enumerate(np.asarray(pts, float)):
        T = T0 * np.exp(per_um * x0)
        r = np.hypot(x0, y0)
        ph = np.arctan2(y0, x0) + 2 * np.pi * t / T
        rows.append(pd.DataFrame({"seed": i, "t_s": t, "x_um": 1.5 * r * np.cos(ph), "y_um": r * np.sin(ph),
                                  "z_um": 0.0}))
    return pd.concat(rows, ignore_index=True)


def test_each_seed_gets_the_periods_of_its_shifted_seeds():
    seeds = np.array([[0.0, -3.1, 0.0], [-1.8, 2.4, 0.0]])
    particles = np.array([39, 25])
    windows = {39: 0.050, 25: 0.045}
    got = _seed_shift_periods(_loops, seeds, particles, 0.1, windows, orbit_periods)
    assert set(got) == {39, 25}
    for pid, x0 in ((39, 0.0), (25, -1.8)):
        # x - shift first, then x + shift; the fit of a sampled ellipse is good to well
        # under 0.5 % (241 samples over 1.1-4.4 turns), the shifts move the period 7 %
        want = [0.040 * np.exp(0.7 * (x0 - 0.1)), 0.040 * np.exp(0.7 * (x0 + 0.1))]
        assert np.allclose(got[pid], want, rtol=0.005), (pid, got[pid], want)


def test_no_shift_or_no_seed_gives_nothing():
    seeds = np.array([[0.0, -3.1, 0.0]])
    assert _seed_shift_periods(_loops, seeds, np.array([1]), 0.0, {1: 0.05}, orbit_periods) == {}
    assert _seed_shift_periods(_loops, seeds[:0], np.array([], int), 0.1, {}, orbit_periods) == {}
