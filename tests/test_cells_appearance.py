"""Cells on footage ptv.synth did not draw (issue 15): one id and one shape class per cell.

The videos are rendered here (``_cellfoot``: our own cup geometry and looks, numpy
only), so that the checks do not lean on ptv.synth's appearance: a pair of croissants
10 um apart drawn filled, as a dark rim only, with a bright halo, at low contrast or
as a shallow depth of field shows them, with tracers touching them, lamp flicker,
vignetting and a 16-bit camera.
"""

import functools
import warnings

import pandas as pd
import pytest

import _cellfoot as cf
from ptv.detect import estimate_background, find_walls
from ptv.detect.cells import detect_cells_block
from ptv.track._cells import finish_tracks, link_cells


@functools.lru_cache(maxsize=None)
def _tracks(style, *, d_um=10.0, **kw):
    # 160 frames at 3.6 mm/s (1.7 px/frame): the pair passes through the view, each pixel
    # covered in ~12 % of the frames (the background still shows in the rest)
    frames, truth = cf.render(cf.pair(d_um), style=style, n_frames=160, v_mm_s=3.6, **kw)
    bg = estimate_background(frames, n_frames=len(frames), warn=False)  # a halo is brighter: warns
    walls = find_walls(bg, um_per_px=cf.UM, warn=False)
    assert walls
    det, _, _ = detect_cells_block(frames, bg, walls, um_per_px=cf.UM)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return finish_tracks(det, um_per_px=cf.UM, fps=cf.FPS, background=bg, walls=walls), pd.DataFrame(truth)


def _true_gap_um(truth):
    t0 = truth[truth.frame == 0].sort_values("cell")
    return (t0.rear_x.iloc[1] - t0.nose_x.iloc[0]) * cf.UM


# -- unit level: the linker ------------------------------------------------------------------
def test_fragments_of_one_cell_get_its_id_and_are_not_cells():
    rows = []
    for f in range(40):
        x = 20 + 1.5 * f
        rows.append({"frame": f, "x": x, "y": 40.0, "split": False, "partial": False})
        rows.append({"frame": f, "x": x + 45, "y": 40.0, "split": False, "partial": False})
        if f % 5 == 2:  # the first cell also seen as a second piece (a lobe), 12 px off
            rows.append({"frame": f, "x": x - 3, "y": 52.0, "split": False, "partial": False})
    df = link_cells(pd.DataFrame(rows), max_disp_px=10.0, fragment_px=26.0)
    assert df["cell"].nunique() == 2
    assert df["fragment"].sum() == 8
    assert (df[df.fragment].y == 52.0).all()
    # without fragments each piece would start a track of its own
    assert link_cells(pd.DataFrame(rows), max_disp_px=10.0)["cell"].nunique() > 2


def test_a_cell_missed_for_a_while_inside_the_view_keeps_its_id():
    rows = [{"frame": f, "x": 20 + 2.0 * f + (0.6 if f % 2 else -0.6), "y": 40.0}
            for f in range(60) if not 20 <= f < 38]  # unseen for 18 frames mid-channel
    df = pd.DataFrame(rows)
    assert link_cells(df, max_disp_px=8.0)["cell"].nunique() == 2  # memory 3: broken
    assert link_cells(df, max_disp_px=8.0, view_px=(0, 300))["cell"].nunique() == 1
    # leaving the view ends a track: a cell seen again after it left is a new one
    assert link_cells(df, max_disp_px=8.0, view_px=(0, 50))["cell"].nunique() == 2


# -- footage ----------------------------------------------------------------------------------
@pytest.mark.parametrize("style, kw", [
    ("filled", {}),
    ("rim", {}),
    ("halo", {}),
    ("low", {}),
    ("section", {}),
    ("filled", {"flicker": 0.05}),
    ("filled", {"vignetting": 0.2}),
    ("filled", {"bits": 16}),
    ("filled", {"tracers_touching": True}),
    ("rim", {"tracers_touching": True, "flicker": 0.03}),  # was 20 ids: tracers split the rims
    # contrast ~0.07 on a noisy camera (3 % per px) with 5 % flicker: found in pieces or
    # not at all by the fine threshold (0 cells before), whole by the coarse look; the
    # noise's own asymmetry (0.33) made them slippers
    ("low", {"flicker": 0.05, "photons": 1200.0}),
    ("low", {"flicker": 0.05, "photons": 1200.0, "tracers_touching": True}),
])
def test_two_cells_two_ids_two_croissants(style, kw):
    res, truth = _tracks(style, **kw)
    s = res.summary
    # each of the two croissants is one track (a fragment or a tracer's cut would add
    # ids), and each is called a croissant
    assert len(s) == 2, s[["cell", "n_frames", "first_frame", "last_frame"]]
    assert list(s["shape"]) == ["croissant", "croissant"]
    if kw.get("photons", 2500.0) >= 2500.0:
        assert len(res.pairs) == 1
    # (at contrast 0.07 with 3 % noise per px no frame shows an edge on the axis above 5
    # noise sigmas: no gap is measured, rather than a wrong one)


def test_cells_keep_their_outline_where_the_fine_threshold_finds_them_whole():
    # the coarse look takes over only where the fine mask holds a cell in pieces: on a
    # cell seen well the masks, and so every measurement, are those of the fine one
    frames, _ = cf.render(cf.pair(10.0), style="filled", n_frames=120)
    bg = estimate_background(frames, n_frames=120, warn=False)
    walls = find_walls(bg, um_per_px=cf.UM, warn=False)
    a, la, _ = detect_cells_block(frames[60:90], bg, walls, um_per_px=cf.UM)
    b, lb, _ = detect_cells_block(frames[60:90], bg, walls, um_per_px=cf.UM, faint=False)
    assert len(a) == len(b) > 0
    assert (la == lb).all()
    pd.testing.assert_frame_equal(a.drop(columns="profile"), b.drop(columns="profile"))

