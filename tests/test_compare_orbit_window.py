"""ptv.compare's orbit periods over the measured window: a loop that is not closed."""

import numpy as np
import pandas as pd

from ptv.analysis import orbit_periods
from ptv.compare import _orbit_windows, _windowed_periods


def _spiral(t, T0=0.037, k=0.1):
    """A tracer drifting outwards from loop to loop, each turn about k longer than the last
    (the bim-flow pair at d = 6 um: turns of 37.1, 38.4, 40.1, 42.2 ms, a fit over
    1.36 turns 37.2 ms and over 2.6 turns 38.2)."""
    phase = 2 * np.pi / k * np.log1p(k * t / T0)
    grow = 1 + 0.02 * t / T0
    return 1.2 * grow * np.cos(phase), 0.8 * grow * np.sin(phase)


def test_windowed_period_matches_the_measured_turns_not_two_turns():
    fps = 9000.0
    seen = 1.36 * 0.037
    t = np.arange(0, seen, 1 / fps)
    x, y = _spiral(t)
    measured = orbit_periods(pd.DataFrame({"particle": 7, "t_s": t, "x": x, "y": y}), x="x", y="y")
    assert bool(measured["success"].iloc[0])
    T_meas = float(measured["period_s"].iloc[0])
    orbits = [{"particle": 7, "period_s": T_meas, "fraction_observed": float(measured["fraction_observed"].iloc[0])}]
    # the virtual tracer: the same path, sampled as compare traces it (240 samples over
    # two turns of the summary period, here 40 ms), from the same start
    ts = np.linspace(0, 2 * 0.040, 241)
    xs, ys = _spiral(ts)
    run = pd.DataFrame({"particle": 7, "t_s": ts, "x_um": xs, "y_um": ys})
    full = orbit_periods(run, x="x_um", y="y_um")
    full = full[full["success"]].set_index("particle")
    # over two turns the fit averages the longer later turns: the ratio the comparison
    # gave before, 2 % or more off for the same path (the goal is 5 %)
    assert T_meas / float(full.at[7, "period_s"]) < 0.98
    got = _windowed_periods(run, _orbit_windows(orbits), full, orbit_periods)
    # the same path over the same window: the period to the fits' own sampling error
    # (241 against 453 samples of one smooth path; 0.3 % is 0.1 ms of 37 ms)
    assert abs(T_meas / float(got.at[7, "period_s"]) - 1) < 0.003
    assert got.at[7, "window_s"] == orbits[0]["fraction_observed"] * T_meas


def test_no_window_keeps_the_turns_fit():
    ts = np.linspace(0, 0.08, 241)
    xs, ys = _spiral(ts)
    run = pd.DataFrame({"particle": 3, "t_s": ts, "x_um": xs, "y_um": ys})
    full = orbit_periods(run, x="x_um", y="y_um")
    full = full[full["success"]].set_index("particle")
    got = _windowed_periods(run, _orbit_windows([{"particle": 3, "period_s": None, "fraction_observed": 1.0}]),
                            full, orbit_periods)
    assert got.at[3, "period_s"] == full.at[3, "period_s"]
