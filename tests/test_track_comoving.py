"""Co-moving frame: exact answers for cells and tracers moving in known ways."""

import numpy as np
import pandas as pd
import pytest

from ptv.track import cell_motion, comoving, pair_gaps

FPS, UM_PER_PX = 9000.0, 0.25


def _cells(frames, cells):
    rows = []
    for cid, (x0, vx, y0, half_len) in cells.items():
        for f in frames:
            x = x0 + vx * f
            rows.append({"frame": f, "cell": cid, "x": x, "y": y0, "nose_x": x + half_len, "rear_x": x - half_len})
    return pd.DataFrame(rows)


def test_cell_motion_speed():
    frames = np.arange(200)
    cells = _cells(frames, {0: (100.0, 1.5, 40.0, 16.0)})
    rng = np.random.default_rng(0)
    cells["x"] += rng.normal(0, 0.3, len(cells))  # segmentation noise 0.3 px
    m = cell_motion(cells, fps=FPS, um_per_px=UM_PER_PX)
    v_true = 1.5 * UM_PER_PX * FPS * 1e-3  # mm/s
    # slope error of a 200-point line with 0.3 px noise: 0.3/sqrt(sum (f - mean)^2) ~ 1.5e-4 px/frame,
    # i.e. 1e-4 relative; 1e-3 is 7 sigma
    assert m.loc[0, "v_mm_s"] == pytest.approx(v_true, rel=1e-3)
    assert m.loc[0, "nose_dx"] == pytest.approx(16.0, abs=0.1)


def test_tracer_riding_with_cell_has_zero_relative_velocity():
    frames = np.arange(100)
    cells = _cells(frames, {7: (100.0, 1.5, 40.0, 16.0)})
    tracks = pd.DataFrame({"frame": frames, "x": 130.0 + 1.5 * frames, "y": 45.0, "particle": 3})
    out = comoving(tracks, cells, fps=FPS, um_per_px=UM_PER_PX)
    assert (out["cell"] == 7).all()
    # exact data: the line fit and the polynomial derivative reproduce linear motion to rounding
    np.testing.assert_allclose(out["x_rel_um"], 30 * UM_PER_PX, atol=1e-9)
    np.testing.assert_allclose(out["y_rel_um"], 5 * UM_PER_PX, atol=1e-9)
    np.testing.assert_allclose(out["vx_rel_mm_s"], 0.0, atol=1e-9)
    np.testing.assert_allclose(out["vx_mm_s"], 1.5 * UM_PER_PX * FPS * 1e-3, rtol=1e-9)
    np.testing.assert_allclose(out["t_s"], frames / FPS)


def test_pair_gap_centre_and_nearest_cell():
    frames = np.arange(50)
    # leading cell centred at 300, trailing at 200, both 16 px half length: gap from 216 to 284
    cells = _cells(frames, {0: (300.0, 2.0, 40.0, 16.0), 1: (200.0, 2.0, 40.0, 16.0)})
    pairs = pair_gaps(cell_motion(cells, fps=FPS, um_per_px=UM_PER_PX))
    assert pairs[["leading", "trailing"]].values.tolist() == [[0, 1]]
    tracks = pd.DataFrame({"frame": np.r_[frames, frames], "particle": np.repeat([0, 1], 50),
                           "x": np.r_[240.0 + 2.0 * frames, 330.0 + 2.0 * frames],
                           "y": np.r_[np.full(50, 42.0), np.full(50, 40.0)]})
    out = comoving(tracks, cells, fps=FPS, um_per_px=UM_PER_PX)
    gap = out[out.particle == 0]
    assert (gap["pair"] == 0).all() and (gap["cell"] == 1).all()  # 240 is nearer 200 than 300 along x
    np.testing.assert_allclose(gap["x_gap_um"], -10 * UM_PER_PX, atol=1e-9)  # gap centre at 250
    np.testing.assert_allclose(gap["y_gap_um"], 2 * UM_PER_PX, atol=1e-9)
    ahead = out[out.particle == 1]
    assert (ahead["pair"] == -1).all() and (ahead["cell"] == 0).all() and ahead["x_gap_um"].isna().all()


def test_no_cells_gives_lab_frame_only():
    tracks = pd.DataFrame({"frame": np.arange(10), "x": np.arange(10.0), "y": 3.0, "particle": 0})
    out = comoving(tracks, pd.DataFrame(columns=["frame", "cell", "x", "y"]), fps=FPS, um_per_px=UM_PER_PX)
    assert "x_rel_um" not in out and np.allclose(out["vx_mm_s"], UM_PER_PX * FPS * 1e-3)


def test_rows_in_any_order_and_input_untouched():
    # two tracers at 1 and 3 px/frame, their rows shuffled under a shuffled index: the
    # velocities come from each track in frame order, whatever the rows' order; the
    # result is in index order (as sort_index) and the input is left as it was
    frames = np.arange(30)
    tracks = pd.DataFrame({"frame": np.r_[frames, frames], "particle": np.repeat([4, 9], 30),
                           "x": np.r_[10.0 + 1.0 * frames, 50.0 + 3.0 * frames], "y": 20.0})
    rng = np.random.default_rng(3)
    shuffled = tracks.iloc[rng.permutation(60)].set_axis(rng.permutation(60) + 100)
    before = shuffled.copy()
    cells = _cells(frames, {0: (300.0, 2.0, 40.0, 16.0)})
    out = comoving(shuffled, cells, fps=FPS, um_per_px=UM_PER_PX)
    pd.testing.assert_frame_equal(shuffled, before)
    assert out.index.is_monotonic_increasing and sorted(out.index) == sorted(shuffled.index)
    pd.testing.assert_frame_equal(out[list(tracks.columns)], shuffled.sort_index())
    speed = out["particle"].map({4: 1.0, 9: 3.0}) * UM_PER_PX * FPS * 1e-3  # mm/s
    # linear motion: the local polynomial derivative is exact up to rounding
    np.testing.assert_allclose(out["vx_mm_s"], speed, rtol=1e-9)
    np.testing.assert_allclose(out["vx_rel_mm_s"], speed - 2.0 * UM_PER_PX * FPS * 1e-3, rtol=1e-9)
    np.testing.assert_allclose(out["vy_mm_s"], 0.0, atol=1e-9)
