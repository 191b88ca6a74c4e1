"""ptv compare's sigmoid goal (issue 12): amplitudes compared on whole transitions only, and
``difference["sigmoid_goal"]`` says on which tracks, how many pass a whole cell, or why not."""

import numpy as np
import pandas as pd
import pytest

from ptv._compare_sigmoids import _sigmoids, whole_passes

FPS = 9000.0
T = np.arange(200) / FPS
CENTRE, WIDTH = T[100], 10 / FPS  # a transition 10 frames wide in the middle of 200


def _logistic(t, c=CENTRE, w=WIDTH):
    return 1.0 / (1.0 + np.exp(-(t - c) / w))


def _sim_positions(amplitude, offset, t=T, c=CENTRE, w=WIDTH):
    """x (um) of a tracer whose velocity is ``offset + amplitude * logistic`` (mm/s): the
    integral, exact (mm/s * s = mm, times 1e3 um)."""
    return 1e3 * (offset * t + amplitude * w * np.logaddexp(0.0, (t - c) / w))


def _tracks(specs):
    rows = []
    rng = np.random.default_rng(2)
    for pid, (amp, c, x0, x1) in specs.items():
        v = -0.3 + amp * _logistic(T, c) + rng.normal(0, 0.005, len(T))
        rows.append(pd.DataFrame({"particle": pid, "t_s": T, "vx_rel_mm_s": v, "x_rel_um": np.linspace(x0, x1, len(T))}))
    return pd.concat(rows, ignore_index=True)


def _sim(specs):
    return pd.concat([pd.DataFrame({"particle": pid, "t_s": T, "x_um": _sim_positions(amp, -0.3, c=c)})
                      for pid, (amp, c) in specs.items()], ignore_index=True)


def test_whole_passes_cover_a_cells_extent():
    tr = _tracks({1: (0.5, CENTRE, -10.0, 10.0), 2: (0.5, CENTRE, -10.0, 0.0), 3: (0.5, CENTRE, 1.0, 12.0)})
    assert whole_passes(tr, [1, 2, 3], [(-2.0, 2.0)], "x_rel_um") == [1]
    assert whole_passes(tr, [1, 2, 3], [(-2.0, 2.0), (1.5, 11.0)], "x_rel_um") == [1, 3]
    assert whole_passes(tr, [1, 2, 3], [], "x_rel_um") == []


def test_amplitudes_compared_on_resolved_transitions():
    # measured 0.5 mm/s, simulated 0.4 mm/s on track 1 (ratio 1.25); track 2's transition
    # 8 frames (< 3 widths) before its end: listed, not compared
    late = T[-8]
    tracks = _tracks({1: (0.5, CENTRE, -10.0, 10.0), 2: (0.5, late, -10.0, 0.0)})
    sim = _sim({1: (0.4, CENTRE), 2: (0.4, late)})
    exp, simu, diff, notes = {}, {}, {}, []
    _sigmoids(sim, tracks, [1, 2], exp, simu, diff, notes, fps=FPS, extents=[(-2.0, 2.0)], x="x_rel_um")
    goal = diff["sigmoid_goal"]
    assert goal["measurable"] and goal["tracks_compared"] == [1]
    assert goal["whole_passes"] == 1 and goal["whole_pass_tracks"] == [1]
    # 1.25 to 2 %: the noise (0.005 mm/s on 200 samples) moves the fitted amplitude by
    # ~0.1 %, the 7-sample quadratic derivative of the simulated positions by < 1 % on a
    # step 10 frames wide
    assert abs(goal["amplitude_ratio_median"] / 1.25 - 1) < 0.02
    assert [r["resolved"] for r in diff["sigmoid_amplitude_ratio"]] == [True, False]


def test_not_measurable_says_why():
    late = T[-8]
    tracks = _tracks({2: (0.5, late, -10.0, 0.0)})
    exp, simu, diff, notes = {}, {}, {}, []
    _sigmoids(_sim({2: (0.4, late)}), tracks, [2], exp, simu, diff, notes, fps=FPS, extents=[(-2.0, 2.0)],
              x="x_rel_um")
    goal = diff["sigmoid_goal"]
    assert not goal["measurable"] and goal["tracks_compared"] == [] and goal["whole_passes"] == 0
    assert "runs into a track's end" in goal["reason"]
    assert "sigmoid_amplitude_ratio_median" not in diff


def test_each_ratio_carries_its_fits_error_and_the_noisy_ones_are_said_to_be_so():
    """A small step under the localization noise (the closed loop's single croissant:
    0.10-0.14 mm/s fitted to 16-18 %) gives a ratio that cannot test a 10 % goal alone:
    the ratio's standard error is given per track, the ratios weighted by it, and a note."""
    from ptv._compare_sigmoids import _weighted

    rows = []
    for pid, amp, noise in ((1, 0.5, 0.005), (2, 0.1, 0.02)):
        rng = np.random.default_rng(pid)
        rows.append(pd.DataFrame({"particle": pid, "t_s": T, "x_rel_um": np.linspace(-10.0, 10.0, len(T)),
                                  "vx_rel_mm_s": -0.3 + amp * _logistic(T) + rng.normal(0, noise, len(T))}))
    tracks = pd.concat(rows, ignore_index=True)
    sim = _sim({1: (0.5, CENTRE), 2: (0.1, CENTRE)})
    exp, simu, diff, notes = {}, {}, {}, []
    _sigmoids(sim, tracks, [1, 2], exp, simu, diff, notes, fps=FPS)
    by = {r["particle"]: r for r in diff["sigmoid_amplitude_ratio"]}
    # the fit's amplitude error on 200 samples of noise s around a step 10 frames wide:
    # about 0.17 s (0.0009 and 0.0035 mm/s here): 0.2 % and 3.5 % of the steps (the
    # simulated fit's own error, its residual's, is far smaller)
    assert by[1]["ratio_stderr"] < 0.005
    assert 0.01 < by[2]["ratio_stderr"] < 0.1
    # each ratio within 3 of its errors of 1 (the truth: equal amplitudes), plus the 1 %
    # of the simulated side's estimator bias
    for r in by.values():
        assert abs(r["ratio"] - 1) < 3 * r["ratio_stderr"] + 0.01, r
    w = diff["sigmoid_amplitude_ratio_weighted"]
    assert abs(w - by[1]["ratio"]) < 0.005  # the precise track dominates (weights 1/se^2: 15x)
    assert diff["sigmoid_amplitude_ratio_weighted_stderr"] <= by[1]["ratio_stderr"]
    assert not any("uncertain" in n for n in notes)  # both within 10 %
    # the closed loop's single croissant (main 95758b5): tracks 4, 34, 60 at 0.859 +- 0.155,
    # 0.969 +- 0.078, 0.789 +- 0.126; by hand: weights 41.6, 164.4, 63.0 -> 0.910 +- 0.061
    diff, notes = {}, []
    _weighted(np.array([0.859, 0.969, 0.789]), np.array([0.155, 0.078, 0.126]), np.array([4, 34, 60]), diff, notes)
    assert diff["sigmoid_amplitude_ratio_weighted"] == pytest.approx(0.910, abs=0.001)
    assert diff["sigmoid_amplitude_ratio_weighted_stderr"] == pytest.approx(0.061, abs=0.001)
    assert len(notes) == 1 and "tracks 4 (0.859 +- 0.15), 60 (0.789 +- 0.13)" in notes[0], notes
