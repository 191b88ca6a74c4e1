"""The scene-dependent analyses of the pipeline on tracks with known answers."""

import numpy as np
import pandas as pd
import pytest

from ptv.analysis import pair_analysis, single_cell_analysis, summary_period

FPS = 9000.0


def test_single_cell_sigmoid_of_a_passing_tracer():
    # a tracer passing the cell: v_rel goes from +0.2 to -0.8 mm/s, centre 11 ms, width 2 ms
    t = np.arange(200) / FPS
    v = 0.2 - 1.0 / (1 + np.exp(-(t - 0.011) / 0.002))
    x = np.cumsum(v) * 1e3 / FPS
    tracks = pd.DataFrame({"particle": 1, "t_s": t, "x_rel_um": x - x.mean(), "y_rel_um": 4.0,
                           "vx_rel_mm_s": v, "vy_rel_mm_s": 0.0, "ep": 0.05})
    out = single_cell_analysis(tracks, [{"shape": "croissant"}], fps=FPS, um_per_px=0.23)
    row = out["sigmoid"].iloc[0]
    # noise-free samples of the model itself: the fit recovers it to solver precision
    assert row["success"] and row["amplitude_mm_s"] == pytest.approx(-1.0, rel=1e-6)
    assert row["width_s"] == pytest.approx(0.002, rel=1e-6) and row["centre_s"] == pytest.approx(0.011, rel=1e-6)
    # +0.2 -> -0.8 mm/s changes sign: a turning tracer
    assert out["sigmoid_summary"]["n_fitted"] == out["sigmoid_summary"]["n_turning"] == 1
    assert out["sigmoid_fits"][1].predict(0.011) == pytest.approx(-0.3)
    assert "reversal" not in out  # a croissant: no slipper analysis


def test_pair_orbits_and_period():
    # three tracers on ellipses about the gap centre (semi-axes 2 x 1.5 um), period 30 ms,
    # seen for 0.8 of a turn, with 0.03 um of position noise
    rng = np.random.default_rng(7)
    rows = []
    for pid, phase in enumerate((0.0, 2.0, 4.0)):
        t = np.arange(216) / FPS
        w = 2 * np.pi / 0.030
        rows.append(pd.DataFrame({"particle": pid, "t_s": t, "pair": 0,
                                  "x_gap_um": 2.0 * np.cos(w * t + phase) + rng.normal(0, 0.03, t.size),
                                  "y_gap_um": 1.5 * np.sin(w * t + phase) + rng.normal(0, 0.03, t.size)}))
    out = pair_analysis(pd.concat(rows, ignore_index=True), d_rbc_um=6.0)
    good = out["orbits"][out["orbits"]["success"]]
    assert len(good) == 3
    # ellipse orbits seen over 0.8 of a turn with 0.03 um noise: ptv.analysis measures
    # these to ~1% (docs/analysis.md); the 5% goal of the issue is the bound here
    np.testing.assert_allclose(good["period_s"], 0.030, rtol=0.05)
    assert summary_period(good).period_s == pytest.approx(0.030, rel=0.05)


def test_partial_orbits_only_give_a_period_with_a_note():
    # nothing seen over half a turn: the partial orbit is used, with its stated error,
    # and the note says so (it was refused before issue 15)
    short = pd.DataFrame({"period_s": [0.03], "fraction_observed": [0.3], "period_stderr_s": [0.001]})
    res = summary_period(short)
    assert res.period_s == pytest.approx(0.03) and res.stderr_s == pytest.approx(0.001)
    assert res.partial_only and "partial orbits only" in res.note and "one orbit" in res.note
