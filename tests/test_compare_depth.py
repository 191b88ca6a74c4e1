"""ptv compare's tracks at depth: a single croissant's tracers away from the central plane.

The "measurement" is made by ``ptv.bim`` itself: a croissant in the 12 x 10 um duct,
tracers traced in 3D from seeds at depths 0 to 3.5 um (a video shows x and y, not z,
and a detector sees tracers well out of focus: ``ptv/_compare_field.py``).  compare
must find each track's depth from its velocities, and then the field at those depths
is the measurement's; the central plane's is not.
"""

import numpy as np
import pandas as pd
import pytest

from ptv import bim
from ptv._compare_field import track_depths
from ptv.compare import _axis_extent, _tail_on_axis_row, compare, scene_from_analysis
from ptv.pipeline import Analysis

UM = 0.23
FPS = 9000.0
H = 1.5   # element size (um), both sides
MEAN = 2.0  # the "experiment's" mean flow (mm/s)
DEPTHS = [0.0, 1.0, 2.0, 3.0, 3.5, 0.5, 2.5, 1.5]


def _cells_table(shape, position):
    rear, front = _axis_extent(shape)
    lo, hi = shape.extent()
    x = position[0]
    return pd.DataFrame([dict(frame=f, cell=0, y=0.0, partial=False, merged=False, nose_x=(x + front) / UM,
                              rear_x=(x + rear) / UM, tail_x=(x + _tail_on_axis_row(shape)) / UM,
                              extent_y=(hi[1] - lo[1]) / UM, x=(x + shape.centroid()[0]) / UM)
                         for f in range(40)])


@pytest.fixture(scope="module")
def single():
    shape = bim.croissant()
    summary = {"n_frames": 40, "fps": FPS, "um_per_px": UM, "cells": [{"cell": 0, "shape": "croissant"}],
               "v_rbc_mm_s": 1.0, "d_rbc_um": None, "period_s": None, "notes": [], "scene": "single cell"}
    cells = _cells_table(shape, -shape.centroid())
    scene, _ = scene_from_analysis(summary, cells)  # the cell's centroid at x = 0
    sol = bim.solve(scene, element_size_um=H)
    u1 = sol.cell_velocity_mm_s[0]
    summary["v_rbc_mm_s"] = float(MEAN * u1[0])
    summary["cells"][0]["v_mm_s"] = summary["v_rbc_mm_s"]
    # tracers beside the cell's rim (|y| 4.6 um: slower than the cell, they pass it
    # upstream) and far ahead of it, at the depths DEPTHS
    ys = [4.6, -4.6, 2.0, -4.6, 4.6, -2.0, 4.6, -4.6]
    xs = [12.0, 12.0, 40.0, 10.0, 12.0, 45.0, 11.0, 12.0]
    seeds = np.column_stack([xs, ys, DEPTHS])
    tr = sol.trace(seeds, 0.04, n_samples=300)
    tr["t_s"] = tr["t_s"] / MEAN
    pts = tr[["x_um", "y_um", "z_um"]].to_numpy()
    vel = (sol.velocity(pts) - u1) * MEAN
    tracks = pd.DataFrame({"particle": tr["seed"], "t_s": tr["t_s"], "frame": np.rint(tr["t_s"] * FPS).astype(int),
                           "x_rel_um": tr["x_um"], "y_rel_um": tr["y_um"], "vx_rel_mm_s": vel[:, 0],
                           "vy_rel_mm_s": vel[:, 1], "cell": 0, "z_true": tr["z_um"]})
    analysis = Analysis(cells=cells, tracks=tracks.drop(columns="z_true"), summary=summary)
    return sol, tracks, analysis


def test_track_depths_are_found_from_the_velocities(single):
    sol, tracks, _ = single
    got = track_depths(sol, sol.cell_velocity_mm_s[0], MEAN, tracks, "x_rel_um", "y_rel_um", 4.85)
    true = tracks.groupby("particle")["z_true"].median()
    # the same field on both sides: only the 0.25 um grid's parabolic refinement and the
    # tracers' own drift in z near the cell (< 0.1 um here) are left
    np.testing.assert_allclose(got.loc[true.index, "depth_um"], true.abs(), atol=0.1)
    assert got["rms_mm_s"].max() < 0.02 * MEAN


def test_the_field_at_the_tracks_depths_is_the_measured_one(single):
    _, _, analysis = single
    comp = compare(analysis, element_size_um=H, max_seeds=8)
    diff = comp.summary["difference"]
    # at the fitted depths the simulated field is the measurement's own (same scene, same
    # mesh): a few per cent left from the depth fit's grid and the measured samples' z
    # drift along the near-cell tracks
    assert diff["velocity_bins"] >= 10
    assert diff["velocity_rms_rel"] < 0.03
    # the central plane is not: the tracers at 2-3.5 um are 20-50 % of v_RBC slower
    assert diff["velocity_rms_rel_central_plane"] > 0.1
    d = diff["track_depth_um"]
    assert d["n_tracks"] == len(DEPTHS)
    assert d["median"] == pytest.approx(np.median(DEPTHS), abs=0.1)
    # the single cell's virtual tracers start at those depths and are traced in 3D
    track = comp.simulated[comp.simulated["run"] == "track"]
    z0 = track.groupby("particle")["z_um"].first()
    assert len(z0) >= 3 and np.all(z0 >= 0) and z0.max() > 1.0
    # sigmoid amplitudes are compared on the same tracks, or it says why not
    assert "sigmoid_tracks_compared" in diff
    if diff["sigmoid_tracks_compared"] == 0:
        assert any("sigmoid amplitudes not compared" in n for n in comp.summary["notes"])
    else:
        assert diff["sigmoid_amplitude_ratio_median"] == pytest.approx(1.0, abs=0.1)


def test_the_video_source_says_when_the_flow_is_kinematic(tmp_path):
    from ptv.compare import _video_source
    from ptv.io import write_sidecar

    acq = {"fps": FPS, "um_per_px": UM}
    kin, stokes, rec = tmp_path / "kin.avi", tmp_path / "bim.avi", tmp_path / "rec.avi"
    # as ptv synth writes them: the kinematic stand-in's description, the bim flow's table
    write_sidecar(kin, acq, synthetic={"kind": "cluster", "flow": "kinematic stand-in (ptv.synth._flow."
                                                                  "KinematicFlow), not a Stokes solution"})
    write_sidecar(stokes, acq, synthetic={"kind": "cluster", "flow": {
        "kind": "ptv.bim boundary-integral Stokes flow around frozen free cells, tabulated"}})
    write_sidecar(rec, acq)
    assert _video_source({"video": str(kin)})["flow"] == "kinematic"
    assert _video_source({"video": str(stokes)})["flow"] == "ptv.bim"
    assert _video_source({"video": str(rec)}) is None  # a recording
    assert _video_source({"video": str(tmp_path / "moved.avi")}) is None
    assert _video_source({}) is None
