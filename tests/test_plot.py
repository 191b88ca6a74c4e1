"""The paper's figures (ptv.plot) and the co-moving view they are drawn on (ptv._view).

The scene is drawn here, so the ground truth is known: a dark ellipse (the cell)
moving along a 12 um channel between two dark walls, with tracers that move with the
flow; the median in the cell's frame must show the ellipse where it is, sharp, and no
tracers, and the figures must keep the aspect of the data (equal in um) and not be blank.
"""

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest

from _figure_scene import A_PX, B_PX, FPS, UM, VX, _view
from ptv import plot
from ptv.analysis import SigmoidFit, bin_flow

@pytest.fixture(scope="module")
def one():
    return _view(1)


@pytest.fixture(scope="module")
def pair():
    return _view(2)


def test_the_view_shows_the_cell_sharp_and_no_tracers(one):
    view, _ = one
    assert view.kind == "cell" and view.n_frames == 60
    # the grid: 15 um beyond the cell (4.5 um assumed half-length), the walls +- 1 um
    assert view.x_um[0] == pytest.approx(-19.5, abs=UM) and view.x_um[-1] == pytest.approx(19.5, abs=UM)
    assert view.walls_um == pytest.approx((-6.0, 6.0))
    # inside the cell the median is the cell's level (120), outside the empty channel's
    # (200): the tracers (20, 5 px each, crossing any pixel in ~3 of 60 frames) are gone.
    # Tolerance 3 counts: noise 2 / sqrt(60) per pixel, the median's efficiency, and the
    # bilinear blur of the ellipse's edge, which the test points avoid by 2 px
    centre = view.image[np.argmin(np.abs(view.y_um)), np.argmin(np.abs(view.x_um))]
    assert centre == pytest.approx(120.0, abs=3.0)
    channel = (np.abs(view.y_um) < 4.0)[:, None] & (np.abs(view.x_um) > (A_PX + 2) * UM)[None, :]
    assert np.nanmax(np.abs(view.image[channel] - 200.0)) < 6.0  # no tracer left (they are 180 below)
    assert view.contrast[np.argmin(np.abs(view.y_um)), np.argmin(np.abs(view.x_um))] == pytest.approx(0.4, abs=0.02)


def test_the_outline_is_the_cells_edge(one):
    view, _ = one
    (xy,) = view.outlines_um
    # the contour at 40 % of the contrast (after a 1 px Gaussian) of a flat ellipse lies
    # within half a pixel of its edge: the extent is the ellipse's 2a x 2b within 1 px
    assert np.ptp(xy[:, 0]) == pytest.approx(2 * A_PX * UM, abs=UM)
    assert np.ptp(xy[:, 1]) == pytest.approx(2 * B_PX * UM, abs=UM)
    assert np.mean(xy[:, 0]) == pytest.approx(0.0, abs=UM / 2)


def test_tracks_in_the_view_frame(one):
    view, tracks = one
    tv = view.tracks(tracks)
    # the tracers move at 2.5 px/frame, the cell at 1.5: 1 px/frame relative, i.e. 0.25 mm/s
    assert np.allclose(tv["vx_view_mm_s"], (2.5 - VX) * UM * FPS * 1e-3)
    assert tv["x_view_um"].between(view.x_um[0], view.x_um[-1]).all()
    row = tracks.iloc[[5]]
    x, y = view.positions(row["frame"], row["x"], row["y"])
    assert x[0] == pytest.approx((row["x"].iloc[0] - (60.0 + VX * row["frame"].iloc[0])) * UM)
    assert y[0] == pytest.approx((row["y"].iloc[0] - 32.0) * UM)


def test_a_pair_has_its_middle_at_zero_and_a_gap_view(pair):
    view, _ = pair
    assert view.kind == "pair" and view.cells == [0, 1]
    half = 0.5 * (2 * A_PX + 40.0) * UM
    assert view.cells_x_um == pytest.approx([-half, half])
    assert len(view.outlines_um) == 2
    gap = view.gap()
    assert gap.x_um[0] == pytest.approx(-half - 1.0, abs=UM) and gap.x_um[-1] == pytest.approx(half + 1.0, abs=UM)
    assert len(gap.outlines_um) == 2  # kept whole from the full view


def _rendered(ax):
    """The figure as an RGB array, and the data area's size in pixels."""
    fig = ax.figure
    fig.canvas.draw()
    rgb = np.asarray(fig.canvas.buffer_rgba())[..., :3]
    box = ax.get_window_extent()
    return rgb, box.width, box.height


def _check(ax, width_um, height_um, *, min_height_px=100):
    rgb, w, h = _rendered(ax)
    # equal aspect in um: the data area's pixel ratio is the data's (1 px of rounding)
    assert ax.get_aspect() == 1.0
    x0, x1 = sorted(ax.get_xlim())
    y0, y1 = sorted(ax.get_ylim())
    assert (x1 - x0) == pytest.approx(width_um, rel=0.02) and (y1 - y0) == pytest.approx(height_um, rel=0.02)
    assert w / h == pytest.approx(width_um / height_um, abs=2.0 / min(w, h) * (width_um / height_um) + 0.01)
    # readable at its natural size: the map is not a strip a few pixels high
    assert h >= min_height_px
    # not blank: many colours and real contrast inside the data area
    box = ax.get_window_extent()
    H = rgb.shape[0]
    area = rgb[int(H - box.y1) + 2:int(H - box.y0) - 2, int(box.x0) + 2:int(box.x1) - 2]
    assert area.std() > 20
    assert len(np.unique(area.reshape(-1, 3) // 16, axis=0)) > 8
    plt.close(ax.figure)


def test_cell_view_figure(one):
    view, tracks = one
    ax = plot.cell_view(view, tracks)
    assert len(ax.lines) >= 3  # trajectories, the walls, the outline
    _check(ax, view.x_um[-1] - view.x_um[0] + UM, view.y_um[-1] - view.y_um[0] + UM)


def test_flow_map_figure_blank_bins_hatched(one):
    view, tracks = one
    flow = view.flow(tracks, bin_um=1.0)
    assert flow.count.sum() > 0 and (flow.count < 3).any()
    ax = plot.comoving_flow(flow, view)
    # the hatched patch marks the bins left blank, and the legend says so
    assert any(p.get_hatch() for p in ax.patches)
    assert "fewer than 3 samples" in [t.get_text() for t in ax.get_legend().get_texts()]
    _check(ax, view.x_um[-1] - view.x_um[0] + UM, view.y_um[-1] - view.y_um[0] + UM)


def test_flow_map_keeps_its_name_and_is_readable():
    # the old figure: a 180 x 12 um strip squeezed a few pixels high; now sized to the map
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-90, 90, 5000), rng.uniform(-6, 6, 5000)
    flow = bin_flow(x, y, 1 - (y / 6) ** 2, 0 * y, bins=(90, 12), range=((-90, 90), (-6, 6)))
    ax = plot.flow_map(flow)
    _check(ax, 180, 12, min_height_px=40)


def test_pair_figures(pair):
    view, tracks = pair
    gap = view.gap()
    ax = plot.orbits(tracks[tracks["particle"] < 30], None, view=gap)
    _check(ax, gap.x_um[-1] - gap.x_um[0] + UM, gap.y_um[-1] - gap.y_um[0] + UM)
    ax = plot.trajectories(view.tracks(tracks), x="x_view_um", y="y_view_um", view=view)
    _check(ax, view.x_um[-1] - view.x_um[0] + UM, view.y_um[-1] - view.y_um[0] + UM)


def test_relative_velocity_and_period_law_not_blank():
    t = np.linspace(0, 0.01, 50)
    fit = SigmoidFit(success=True, offset=-1.0, amplitude=2.0, centre=0.005, width=0.001)
    tracks = pd.DataFrame({"particle": 1, "t_s": t, "vx_rel_mm_s": fit.predict(t)})
    ax = plot.relative_velocity(tracks, {1: fit})
    rgb, w, h = _rendered(ax)
    assert len(ax.lines) >= 2 and rgb.std() > 10
    plt.close(ax.figure)
    ax = plot.period_law([5, 10, 15], [0.03, 0.05, 0.07])
    assert len(ax.lines) + len(ax.collections) >= 1
    plt.close(ax.figure)
