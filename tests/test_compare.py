"""ptv.compare: the scene from a measurement, simulated, side by side.

The closed loop here is at the level of tracks: the "measurement" is made by
``ptv.bim`` itself (a croissant pair at d = 8 um in the 12 x 10 um duct, tracers
traced in the central plane at a mean flow of 2.5 mm/s), written as an analysis
would be (cells table, co-moving tracks, summary).  ``compare`` must rebuild the
same scene from that table, find the mean flow that gives the measured v_RBC, and
give back the measured periods (ratio 1) and the measured field (RMS difference ~0).
"""

import json

import numpy as np
import pandas as pd
import pytest

from ptv import bim
from ptv.analysis import orbit_periods
from ptv.cli import main
from ptv.compare import _axis_extent, _tail_on_axis_row, compare, scene_from_analysis
from ptv.errors import InputError
from ptv.pipeline import Analysis

UM = 0.23       # um per px of the fake acquisition
FPS = 9000.0
H = 1.5         # element size (um): coarse, for speed; both sides use it, so the loop is exact
MEAN = 2.5      # the "experiment's" mean flow (mm/s); compare must find it from v_RBC
GAP = 8.0


def _outline_px(shape, position):
    rear, front = _axis_extent(shape)
    lo, hi = shape.extent()
    x = position[0]
    # tail_x: the outline's rear edge on the axis row, as the cell table defines it
    return {"nose_x": (x + front) / UM, "rear_x": (x + rear) / UM, "tail_x": (x + _tail_on_axis_row(shape)) / UM,
            "extent_y": (hi[1] - lo[1]) / UM, "x": (x + shape.centroid()[0]) / UM}


@pytest.fixture(scope="module")
def measured():
    shape = bim.croissant()
    # the pair at the gap GAP between the curved elements (the surface the solver integrates
    # over, and compare's; ptv.bim.pair_scene spaces them on the vertices' flat triangles,
    # 0.09 um narrower), centred on x = 0
    rear, front = _axis_extent(shape)
    half, shift = 0.5 * (GAP + front - rear), -0.5 * (front + rear)
    scene = bim.Scene([bim.Cell(shape, position_um=(-half + shift, 0, 0)), bim.Cell(shape, position_um=(half + shift, 0, 0))],
                      channel=bim.Channel.rectangular(12.0, 10.0), mean_velocity_mm_s=1.0)
    sol = bim.solve(scene, element_size_um=H)
    u1 = sol.cell_velocity_mm_s[0, 0]
    seeds = np.array([[1.5, 2.2, 0.0], [-1.5, -2.2, 0.0], [0.0, 3.0, 0.0], [1.0, -3.2, 0.0]])
    # at MEAN times the unit flow, the tracers cover in t what they cover in MEAN * t
    tr = sol.trace(seeds, 0.25, zero_out_of_plane="z", n_samples=400)
    tr["t_s"] = tr["t_s"] / MEAN
    tr = tr.rename(columns={"seed": "particle", "x_um": "x_gap_um", "y_um": "y_gap_um"})
    # the co-moving velocities, as the pipeline gives them (relative to the cells)
    pts = tr[["x_gap_um", "y_gap_um", "z_um"]].to_numpy()
    vel = (sol.velocity(pts) - sol.cell_velocity_mm_s[0]) * MEAN
    tracks = tr.assign(pair=0, frame=np.rint(tr["t_s"] * FPS).astype(int), vx_rel_mm_s=vel[:, 0],
                       vy_rel_mm_s=vel[:, 1], x_rel_um=tr["x_gap_um"], y_rel_um=tr["y_gap_um"])
    orbits = orbit_periods(tr, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    ok = orbits[orbits["success"]]
    rows = []
    for cid, cell in enumerate(scene.cells):
        o = _outline_px(shape, cell.position_um)
        rows += [dict(frame=f, cell=cid, y=0.0, partial=False, merged=False, **o) for f in range(50)]
    cells = pd.DataFrame(rows)
    summary = {"n_frames": 50, "fps": FPS, "um_per_px": UM, "cells": [
        {"cell": 0, "v_mm_s": MEAN * u1, "shape": "croissant"}, {"cell": 1, "v_mm_s": MEAN * u1, "shape": "croissant"}],
        "v_rbc_mm_s": float(MEAN * u1), "d_rbc_um": GAP,
        "orbits": ok[["particle", "period_s", "fraction_observed"]].to_dict("records"),
        "period_s": float(np.median(ok["period_s"])), "period_stderr_s": 0.0, "notes": [], "scene": "pair"}
    return Analysis(cells=cells, tracks=tracks, summary=summary), ok


@pytest.fixture(scope="module")
def compared(measured):
    analysis, _ = measured
    return compare(analysis, element_size_um=H, max_seeds=4)


def test_scene_rebuilt_from_the_measurement(measured):
    analysis, _ = measured
    scene, info = scene_from_analysis(analysis.summary, analysis.cells)
    assert len(scene.cells) == 2 and all(c.free for c in scene.cells)
    # the cells' outline is the model's own: no stretch (to float precision of the table)
    for fit in info["cells"]:
        assert fit["class"] == "croissant"
        assert fit["stretch"] == pytest.approx([1, 1, 1], abs=1e-9)
    # the gap on the axis is the measured one
    _, front = _axis_extent(scene.cells[0].shape)
    rear, _ = _axis_extent(scene.cells[1].shape)
    gap = (scene.cells[1].position_um[0] + rear) - (scene.cells[0].position_um[0] + front)
    assert gap == pytest.approx(GAP, abs=1e-9)
    assert scene.channel is not None and scene.channel.width_um == 12.0


def test_an_outline_too_short_to_be_a_projection_places_the_rear_surface(measured):
    analysis, _ = measured
    cells = analysis.cells.copy()
    lead = cells["cell"] == 1
    # no dimple seen (rear = tail) and an outline 0.1 um long: shorter than the cell's
    # own 0.86 um on the axis, so not its projection (a section look shows such)
    cells.loc[lead, "rear_x"] = cells.loc[lead, "nose_x"] - 0.1 / UM
    cells.loc[lead, "tail_x"] = cells.loc[lead, "rear_x"]
    notes = []
    scene, info = scene_from_analysis(analysis.summary, cells, notes=notes)
    _, front = _axis_extent(scene.cells[0].shape)
    rear, _ = _axis_extent(scene.cells[1].shape)
    # the measured d_RBC then ends at the leading cell's rear surface, and it says so
    assert (scene.cells[1].position_um[0] + rear) - (scene.cells[0].position_um[0] + front) == \
        pytest.approx(GAP, abs=1e-9)
    assert info["cells"][1]["gap_ends_at"].startswith("rear surface")
    assert any("implausibly" in n or "not its projection" in n for n in notes)


def test_the_mean_flow_that_gives_the_measured_cell_speed(compared, measured):
    analysis, _ = measured
    sim = compared.summary["simulation"]
    # Stokes flow is linear: the scaled simulated cell speed is the measured one exactly
    assert sim["cell_velocity_mm_s"][0][0] == pytest.approx(analysis.summary["v_rbc_mm_s"], rel=1e-9)
    # the same scene at the same resolution: the mean flow is the one that made the data
    assert sim["mean_velocity_mm_s"] == pytest.approx(MEAN, rel=1e-6)


def test_periods_come_back(compared, measured):
    _, ok = measured
    ratios = [p["ratio"] for p in compared.summary["difference"]["period_ratio"]]
    assert len(ratios) == len(ok) >= 3
    # the virtual tracers start at the first sample of the measured track and see the
    # same field: only the orbit fits of two samplings of one loop differ (< 2 %)
    assert np.allclose(ratios, 1.0, atol=0.02), ratios


def test_field_difference_is_small(compared):
    diff = compared.summary["difference"]
    assert diff["velocity_bins"] >= 10
    # measured velocities are the simulation's own at the sample points, and the
    # simulated field is binned at those very samples: only the tracks' fitted depth is
    # left.  They are in the mid-plane, where the flow is even in z: a depth is poorly
    # determined there (0.5 um changes the speed by about (0.5 / 5)^2 = 1 % of it, in
    # the gap's slow orbits less than the fit's grid resolves), so the depths found lie
    # within 1 um of it and the field there within 1 % of v_RBC
    assert diff["velocity_rms_rel"] < 0.01
    assert diff["track_depth_um"]["median"] < 1.0
    # the paper's comparison (the central plane at the bins' centres) differs by the
    # field's variation over a 0.5 um bin
    assert diff["velocity_rms_rel_near_cells_central_plane"] < 0.05


def test_cli_writes_compare_json_and_figures(measured, tmp_path):
    analysis, _ = measured
    src = analysis.save(tmp_path / "analysis", figures=False)
    out = tmp_path / "cmp"
    assert main(["-q", "compare", str(src), "-o", str(out), "--element-size-um", str(H), "--max-seeds", "2"]) == 0
    s = json.loads((out / "compare.json").read_text())
    assert {"scene", "experiment", "simulation", "difference"} <= set(s)
    for key in ("v_rbc_mm_s", "d_rbc_um", "period_s"):
        assert key in s["experiment"]
    for key in ("cell_velocity_mm_s", "mean_velocity_mm_s", "d_rbc_um", "period_s"):
        assert key in s["simulation"]
    for name in ("streamlines.png", "orbits.png"):
        assert (out / "figures" / name).stat().st_size > 10_000


def test_bad_input(tmp_path, capsys, measured):
    assert main(["compare", str(tmp_path), "-o", str(tmp_path / "o")]) == 2
    assert "not an analysis directory" in capsys.readouterr().err
    analysis, _ = measured
    no_cells = dict(analysis.summary, cells=[], d_rbc_um=None)
    with pytest.raises(InputError, match="no cells"):
        compare(Analysis(cells=analysis.cells.iloc[:0], tracks=analysis.tracks, summary=no_cells))
    no_scale = dict(analysis.summary, um_per_px=None)
    with pytest.raises(InputError, match="pixel size"):
        compare(Analysis(cells=analysis.cells, tracks=analysis.tracks, summary=no_scale))
    assert main(["compare", str(tmp_path), "-o", str(tmp_path / "o"), "--element-size-um", "-1"]) == 2


def test_a_campaign_is_compared_video_by_video(measured, tmp_path):
    analysis, _ = measured
    out = tmp_path / "campaign"
    analysis.save(out / "pair_d8", figures=False)
    # the campaign table as ptv batch writes it (DESIGN.md): one ok pair, one failed video
    pd.DataFrame({"video": ["pair_d8.avi", "broken.avi"], "status": ["ok", "failed"],
                  "reason": [None, "truncated"], "cached": [False, False], "output": ["pair_d8", None],
                  "n_frames": [50, None], "scene": ["pair", None], "n_cells": [2, None],
                  "v_rbc_mm_s": [analysis.summary["v_rbc_mm_s"], None], "d_rbc_um": [GAP, None],
                  "period_s": [analysis.summary["period_s"], None]}).to_parquet(out / "campaign.parquet")
    res = compare(out, element_size_um=H, max_seeds=2)
    s = res.summary
    assert s["n_videos"] == 2 and s["n_compared"] == 1
    assert [v["compared"] for v in s["videos"]] == [True, False]
    assert s["period_law"]["d_rbc_um"] == [GAP]
    # the seeded orbits come back with their measured periods (the closed loop above)
    ratios = [p["ratio"] for p in res.videos["pair_d8"].summary["difference"]["period_ratio"] if p["ratio"]]
    assert len(ratios) >= 2 and np.allclose(ratios, 1.0, atol=0.02)
    assert s["period_law"]["period_simulated_s"][0] is not None
    saved = res.save(tmp_path / "cmp")
    assert (saved / "pair_d8" / "compare.json").is_file()
    assert (saved / "figures" / "period_law.png").stat().st_size > 10_000


def test_sigmoid_amplitudes_are_compared_only_where_both_plateaus_are_seen():
    from ptv.analysis import sigmoid
    from ptv._compare_sigmoids import _sigmoids

    t = np.arange(300) / FPS  # 33 ms at 9000 frames/s, as the closed loop's single-cell video
    rows_m, rows_s = [], []
    # track 1: the transition in the middle of the track (both plateaus); measured 5 % above
    # the simulated one. Track 2: the transition at the track's end (one plateau seen), 40 %
    # apart: a partial ramp's amplitude is extrapolated, it must not enter the median
    for pid, centre, amp_m, amp_s in ((1, 0.016, 1.05, 1.0), (2, 0.0325, 0.6, 1.0)):
        rows_m.append(pd.DataFrame({"particle": pid, "t_s": t + 0.01,
                                    "vx_rel_mm_s": sigmoid(t, -0.9, amp_m, centre, 0.0012)}))
        # the simulated tracer's positions, sampled at the frame interval (compare
        # differentiates them with the measured tracks' estimator)
        v = sigmoid(t, -0.9, amp_s, centre, 0.0012)
        x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) / FPS)]) * 1e3  # um
        rows_s.append(pd.DataFrame({"particle": pid, "t_s": t, "x_um": x}))
    meas, sim = pd.concat(rows_m, ignore_index=True), pd.concat(rows_s, ignore_index=True)
    exp, simul, diff, notes = {}, {}, {}, []
    _sigmoids(sim, meas, [1, 2], exp, simul, diff, notes)
    assert diff["sigmoid_tracks_fitted_both"] == 2
    assert diff["sigmoid_tracks_compared"] == 1
    by = {r["particle"]: r for r in diff["sigmoid_amplitude_ratio"]}
    assert by[1]["resolved"] and not by[2]["resolved"]
    # noiseless curves: the fits return their amplitudes to the velocity estimator's
    # bias on the simulated side (a 7-sample quadratic on a 11-sample-wide step: < 1 %)
    assert diff["sigmoid_amplitude_ratio_median"] == pytest.approx(1.05, rel=0.01)
    assert any("1 of the 2 tracks" in n for n in notes)


def test_orbits_set_aside_by_the_analysis_period_are_compared_too(measured, monkeypatch):
    import ptv.analysis
    from ptv.compare import _pair_orbits

    analysis, ok = measured
    table = orbit_periods(analysis.tracks, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    # the analysis' period kept all but the last loop (set aside as an outlier against
    # the others; a loop of a Stokes vortex has its own period), and refused one fit
    last = int(ok["particle"].iloc[-1])
    table["reason"] = np.where(table["particle"] == last, "outlier: 30 ms against the pair's 27 ms", "")
    table.loc[table["particle"] == last, "success"] = False
    monkeypatch.setattr(ptv.analysis, "pair_analysis", lambda tracks, d, **kw: {"orbits": table})
    summary = dict(analysis.summary, orbits=[o for o in analysis.summary["orbits"] if o["particle"] != last])
    orbits = _pair_orbits(summary, analysis.tracks)
    assert [o["particle"] for o in orbits] == list(ok["particle"])  # the analysis' first, then the set-aside one
    assert orbits[-1]["rejected"].startswith("outlier") and orbits[-1]["period_s"] == pytest.approx(
        float(ok["period_s"].iloc[-1]))
    assert not any("rejected" in o for o in orbits[:-1])


def test_a_pairs_passing_tracks_leave_out_those_seen_in_the_gap_only():
    from types import SimpleNamespace

    from ptv.compare import _passing_tracks

    class Box:  # a cell 3 um long on the axis
        def extent(self):
            return np.array([-1.5, -4.0, -3.0]), np.array([1.5, 4.0, 3.0])

    scene = SimpleNamespace(cells=[SimpleNamespace(shape=Box(), position_um=np.array([-5.5, 0.0, 0.0])),
                                   SimpleNamespace(shape=Box(), position_um=np.array([5.5, 0.0, 0.0]))])
    t = np.arange(40) / FPS
    x_pass = np.linspace(-12.0, 12.0, 40)  # beside both cells, through the gap's x range
    x_orbit = 3.0 * np.cos(np.linspace(0, 2 * np.pi, 40))  # a loop between the cells
    tracks = pd.concat([
        pd.DataFrame({"particle": 1, "t_s": t, "x_pair_um": x_pass, "y_pair_um": 4.5, "vx_rel_mm_s": -1.0,
                      "x_gap_um": np.where(np.abs(x_pass) < 4.0, x_pass, np.nan)}),
        pd.DataFrame({"particle": 2, "t_s": t, "x_pair_um": x_orbit, "y_pair_um": 1.0, "vx_rel_mm_s": 0.1,
                      "x_gap_um": x_orbit})], ignore_index=True)
    got = _passing_tracks(tracks, scene, exclude=set(), max_seeds=5)
    assert set(got["particle"]) == {1}


def test_the_seeds_kept_are_the_first_orbits_listed_not_the_lowest_ids(measured):
    from ptv.compare import _measured_seeds

    analysis, ok = measured
    # the analysis' own orbits come first, those its period set aside after them: with
    # fewer seeds than orbits, the first listed are traced (the lowest ids were before)
    listed = list(analysis.summary["orbits"])[::-1]
    got, kind = _measured_seeds(dict(analysis.summary, orbits=listed), analysis.tracks, max_seeds=2)
    assert kind == "pair"
    assert set(got["particle"]) == {listed[0]["particle"], listed[1]["particle"]}
    assert min(o["particle"] for o in listed) not in set(got["particle"])
