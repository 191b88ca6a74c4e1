"""Gap closing along the flow (ptv.track._gaps.close_gaps_in_flow) on fragments with known tracers."""

import numpy as np
import pandas as pd
import pytest

from _orbit_scenes import broken_orbits
from ptv.errors import InputError
from ptv.track._gaps import close_gaps_in_flow
from ptv.track._link import close_gaps


def _consecutive(tracks, truth, max_gap):
    """The true continuations: (earlier, later) fragments of one tracer within max_gap frames."""
    span = tracks.groupby("particle")["frame"].agg(["min", "max"])
    pairs = []
    by = {}
    for p, tracer in truth.items():
        by.setdefault(tracer, []).append(p)
    for ps in by.values():
        ps.sort(key=lambda p: span.loc[p, "min"])
        pairs += [(a, b) for a, b in zip(ps[:-1], ps[1:]) if span.loc[b, "min"] - span.loc[a, "max"] - 1 <= max_gap]
    return pairs


@pytest.mark.parametrize("seed", [1, 2])
def test_fragments_of_nested_loops_are_joined_without_mistakes(seed):
    # 8 tracers on nested loops 0.3-0.5 um apart (51 ms period, 0.03 um noise), broken
    # into fragments of 20-90 frames (a fifth of a turn at most) with gaps of 3-60 frames
    rng = np.random.default_rng(seed)
    tracks, truth = broken_orbits(rng)
    out = close_gaps_in_flow(tracks, max_gap=90, x="x_gap_um", y="y_gap_um", max_sigma=0.25)
    joins = out.attrs["gaps"]["joins"]
    wrong = [j for j in joins if truth[j[0]] != truth[j[1]]]
    assert wrong == []  # a wrong join makes a false orbit: none allowed here
    true = set(_consecutive(tracks, truth, 60))
    made = {(a, b) for a, b, _, _ in joins}
    # measured: 45 of 49 continuations found with either seed (none wrong); 85% is the bound
    assert len(made & true) >= 0.85 * len(true)
    # the prediction's noise is measured on the fragments: s0 is the noise of two
    # positions, 0.03 * sqrt(2) = 0.042 um per coordinate (measured 0.041 with both; 25%
    # allowed: the calibration carries samples through a field of 3/4 of the fragments)
    s0 = np.sqrt(out.attrs["gaps"]["variance_coef"][0])
    assert s0 == pytest.approx(0.03 * np.sqrt(2), rel=0.25)
    # rows, index and positions untouched; n_fragments counts the pieces of each chain
    xy = ["x_gap_um", "y_gap_um"]
    assert (out.index == tracks.index).all() and (out[xy] == tracks[xy]).all().all()
    assert out.groupby("particle")["n_fragments"].first().sum() == tracks["particle"].nunique()


def test_straight_line_extrapolation_closes_fewer_gaps():
    # the former close_gaps (ends extrapolated in a straight line to the gap's middle,
    # joined within 0.5 um, 20 frames at most) on the same fragments
    rng = np.random.default_rng(1)
    tracks, truth = broken_orbits(rng)
    true = set(_consecutive(tracks, truth, 60))
    old = close_gaps(tracks, max_gap=20, max_distance=0.5, x="x_gap_um", y="y_gap_um")
    new = close_gaps_in_flow(tracks, max_gap=90, x="x_gap_um", y="y_gap_um", max_sigma=0.25)
    n_old = tracks["particle"].nunique() - old["particle"].nunique()
    n_new = len(new.attrs["gaps"]["joins"])
    assert n_new >= 0.85 * len(true) > n_old  # measured: 45 of 49 against 14


def test_a_neighbour_on_the_same_path_is_not_taken_for_the_tracer():
    # two tracers on one circle (r = 1.5 um, 40 ms), 0.12 of a turn apart: A lost for
    # 30 frames between two fragments while B runs on behind it. The only join is A's own
    rng = np.random.default_rng(5)
    f = np.arange(300)
    w = 2 * np.pi / 360.0
    rows = []
    for pid, (phase, lo, hi) in {1: (0.0, 0, 120), 2: (0.0, 150, 300), 3: (-0.75, 0, 300)}.items():
        ff = f[lo:hi]
        rows.append(pd.DataFrame({"particle": pid, "frame": ff, "x": 1.5 * np.cos(w * ff + phase),
                                  "y": 1.5 * np.sin(w * ff + phase)}))
    tracks = pd.concat(rows, ignore_index=True)
    tracks[["x", "y"]] += rng.normal(0, 0.02, (len(tracks), 2))
    out = close_gaps_in_flow(tracks, max_gap=60)
    assert [(a, b) for a, b, _, _ in out.attrs["gaps"]["joins"]] == [(1, 2)]
    assert out.groupby("particle").size().to_dict() == {1: 270, 3: 300}


def test_bad_input_and_empty_tables():
    tracks = pd.DataFrame({"particle": [1, 1], "frame": [0, 1], "x": [0.0, 0.1], "y": [0.0, 0.0]})
    with pytest.raises(InputError):
        close_gaps_in_flow(tracks, max_gap=-1)
    with pytest.raises(InputError):
        close_gaps_in_flow(tracks, max_gap=5, gate=0)
    with pytest.raises(InputError):
        close_gaps_in_flow(tracks.drop(columns="y"), max_gap=5)
    assert close_gaps_in_flow(tracks.iloc[:0], max_gap=5).empty
    # one fragment: nothing to join, the table comes back with n_fragments 1
    out = close_gaps_in_flow(tracks, max_gap=5)
    assert out["particle"].tolist() == [1, 1] and out["n_fragments"].tolist() == [1, 1]
