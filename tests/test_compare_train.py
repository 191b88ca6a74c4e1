"""ptv compare on a train: the gap the analysis reports, its own orbits and its own pair of cells.

A train of three cells has two gaps, each with its own vortex and period
(``ptv.analysis.train_analysis``).  compare simulates the gap whose d_RBC summary.json
gives; its orbits (and those the analysis' period set aside) must be that gap's, not the
other gap's loops pooled with them.  No solve: tracks and tables made up.
"""

import numpy as np
import pandas as pd
import pytest

from ptv.compare import _pair_orbits, _reported_gap_cells

FPS = 9000.0


def _loops(pid0, n, period_s, code, turns=1.6, r=2.0):
    rows = []
    for i in range(n):
        t = np.arange(int(turns * period_s * FPS)) / FPS
        a = 2 * np.pi * t / period_s + i
        rows.append(pd.DataFrame({"particle": pid0 + i, "frame": np.arange(len(t)), "t_s": t, "pair": code,
                                  "x_gap_um": (r + 0.2 * i) * np.cos(a), "y_gap_um": 0.8 * (r + 0.2 * i) * np.sin(a)}))
    return rows


@pytest.fixture(scope="module")
def train():
    # gap of pair 0 (cells 1 ahead of 0): five loops of 20 ms; gap of pair 1 (cells 2 ahead of
    # 1): two loops of 34 ms (a wider gap, a longer period)
    tracks = pd.concat(_loops(0, 5, 0.020, 0) + _loops(10, 2, 0.034, 1), ignore_index=True)
    orbits = [{"particle": i, "period_s": 0.020, "fraction_observed": 1.6, "used": True} for i in range(5)]
    summary = {"d_rbc_um": 8.0, "orbits": orbits,
               "gaps": [{"cells": [[1, 0]], "d_rbc_um": 8.0, "period_s": 0.020},
                        {"cells": [[2, 1]], "d_rbc_um": 13.0, "period_s": 0.034}],
               "cells": [{"cell": 0}, {"cell": 1}, {"cell": 2}]}
    return summary, tracks


def test_a_trains_other_gap_is_not_taken_for_this_ones_outliers(train):
    summary, tracks = train
    got = _pair_orbits(summary, tracks)
    assert [o["particle"] for o in got] == list(range(5))  # this gap's five; none of the other's
    # the check can fail: pooled (the summary of a pair, no "gaps"), the other gap's two
    # loops are set aside as this gap's outliers and would be compared with its simulation
    pooled = _pair_orbits(dict(summary, gaps=None), tracks)
    extra = [o for o in pooled if o.get("rejected")]
    assert {o["particle"] for o in extra} == {10, 11}
    assert all(o["period_s"] == pytest.approx(0.034, rel=0.02) for o in extra)  # the other gap's period


def test_the_reported_gaps_cells_are_the_pair_simulated(train):
    summary, _ = train
    assert _reported_gap_cells(summary) == (1, 0)
    assert _reported_gap_cells(dict(summary, d_rbc_um=13.0)) == (2, 1)
    assert _reported_gap_cells(dict(summary, gaps=None)) is None  # a pair: its two cells


def test_a_trains_scene_is_the_reported_gaps_pair_not_the_first_two_ids():
    from ptv import bim
    from ptv.compare import _axis_extent, _tail_on_axis_row, scene_from_analysis

    um = 0.23
    shape = bim.croissant()
    rear, front = _axis_extent(shape)
    lo, hi = shape.extent()
    rows = []
    for cid, x in ((0, -20.0), (1, 0.0), (2, 20.0)):  # cell 2 leads, 0 trails
        rows += [dict(frame=f, cell=cid, y=0.0, partial=False, merged=False, nose_x=(x + front) / um,
                      rear_x=(x + rear) / um, tail_x=(x + _tail_on_axis_row(shape)) / um,
                      extent_y=(hi[1] - lo[1]) / um, x=(x + shape.centroid()[0]) / um) for f in range(10)]
    summary = {"um_per_px": um, "d_rbc_um": 13.0, "cells": [{"cell": c, "shape": "croissant"} for c in range(3)],
               "gaps": [{"cells": [[1, 0]], "d_rbc_um": 8.0}, {"cells": [[2, 1]], "d_rbc_um": 13.0}]}
    notes = []
    scene, info = scene_from_analysis(summary, pd.DataFrame(rows), notes=notes)
    # the gap reported is between cells 1 (trailing) and 2 (leading): those are simulated,
    # upstream first, at that gap; cells 0 and 1 (the first two ids) would give the other gap
    assert [f["cell"] for f in info["cells"]] == [1, 2]
    _, nose_t = _axis_extent(scene.cells[0].shape)
    rear_l, _ = _axis_extent(scene.cells[1].shape)
    assert (scene.cells[1].position_um[0] + rear_l) - (scene.cells[0].position_um[0] + nose_t) == \
        pytest.approx(13.0, abs=1e-9)
    assert any("train" in n and "cells 2 and 1" in n for n in notes)
