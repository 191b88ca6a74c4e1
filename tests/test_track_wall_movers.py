"""Tracks along a wall at their cell's speed are the cell's appearance (ptv.track._wall_movers)."""

import types

import numpy as np
import pandas as pd

from ptv.track._wall_movers import wall_mover_rows

WALLS = types.SimpleNamespace(top=(10.0, 0.0), bottom=(62.0, 0.0), tilt=0.0)
V_CELL = 3.0  # mm/s


def _track(pid, y, v_lab, n=15, cell=0, x0=100.0, px_per_frame_per_mm_s=0.487):
    """A straight track at row ``y`` moving at ``v_lab`` mm/s (0.487 px/frame per mm/s:
    0.228 um/px, 9000 frames/s), its cell at V_CELL."""
    f = np.arange(n)
    return pd.DataFrame({"particle": pid, "frame": f, "x": x0 + v_lab * px_per_frame_per_mm_s * f,
                         "y": np.full(n, float(y)), "cell": cell, "vx_mm_s": v_lab,
                         "vx_rel_mm_s": v_lab - V_CELL if cell >= 0 else np.nan})


def test_halo_points_on_the_wall_dropped_tracers_kept():
    tracks = pd.concat([
        _track(1, 11.0, 3.1),  # 1 px inside the top wall at the cell's speed: the halo's point
        _track(2, 61.0, 2.0),  # 1 px inside the bottom wall at 0.67 v: still the cell's
        _track(3, 11.2, 0.4),  # a tracer 1.2 px from the wall, slow as the no-slip flow there
        _track(4, 36.0, 3.0),  # at the cell's speed on the axis: a tracer moving with the cell
        _track(5, 11.0, 3.0, cell=-1),  # no cell: left alone
        _track(6, 13.0, 3.0),  # 3 px from the wall: beyond wall_px
    ], ignore_index=True)
    mask, n = wall_mover_rows(tracks, WALLS)
    assert n == 2
    assert set(tracks.loc[mask, "particle"]) == {1, 2}


def test_direction_matters_and_no_walls():
    # the cell moving right to left, a point along the wall with it: dropped; one moving
    # the other way at that speed is no cell's appearance
    t = pd.concat([_track(1, 11.0, -3.0), _track(2, 11.0, 3.0)], ignore_index=True)
    t["vx_rel_mm_s"] = t["vx_mm_s"] + V_CELL  # the cell at -V_CELL
    mask, n = wall_mover_rows(t, WALLS)
    assert n == 1 and set(t.loc[mask, "particle"]) == {1}
    assert wall_mover_rows(t, None)[1] == 0
    assert wall_mover_rows(t.drop(columns=["cell"]), WALLS)[1] == 0


def test_tilted_walls():
    # a tilt of 0.05 (2.9 deg): the distance across the wall, not down the column
    walls = types.SimpleNamespace(top=(10.0, 0.05), bottom=(62.0, 0.05), tilt=0.05)
    t = _track(1, 0.0, 3.0)
    t["y"] = 10.0 + 0.05 * t["x"] + 1.0
    t2 = _track(2, 0.0, 3.0)
    t2["y"] = 10.0 + 0.05 * t2["x"] + 2.5
    mask, n = wall_mover_rows(pd.concat([t, t2], ignore_index=True), walls)
    assert n == 1 and mask[:len(t)].all() and not mask[len(t):].any()


def test_band_in_um_where_the_tracks_carry_it():
    # a fluorescence look's points 2.3 px (0.53 um at 0.228 um/px) inside a wall at the
    # cell's speed: within the 0.6 um band (2.63 px) once the tracks carry x_um; a tracer
    # there at a third of the cell's speed (the Couette flow of a 1.6 um gap) is kept, and
    # 3 px (0.68 um) from the wall a point at the cell's speed too
    t = pd.concat([_track(1, 12.3, 3.0), _track(2, 59.7, 2.2), _track(3, 12.3, 1.0), _track(4, 13.0, 3.0)],
                  ignore_index=True)
    assert wall_mover_rows(t, WALLS)[1] == 0  # pixels only: the 1.5 px band
    t["x_um"] = 0.228 * t["x"]
    mask, n = wall_mover_rows(t, WALLS)
    assert n == 2 and set(t.loc[mask, "particle"]) == {1, 2}
    assert wall_mover_rows(t, WALLS, wall_um=None)[1] == 0
    # the acquisition's pixel size given: the same band without x_um, and it wins over x_um
    # (a 0.1 um/px scale makes the band 6 px: track 4, 3 px inside, joins)
    t = t.drop(columns=["x_um"])
    mask2, n2 = wall_mover_rows(t, WALLS, um_per_px=0.228)
    assert n2 == 2 and (mask2 == mask).all()
    t["x_um"] = 0.228 * t["x"]
    assert wall_mover_rows(t, WALLS, um_per_px=0.1)[1] == 3
