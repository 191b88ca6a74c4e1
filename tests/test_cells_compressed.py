"""Cells on strongly compressed video (issue 15, H.264 at crf 28): blocks that join a cell
for a few frames, and blobs of blocks that move, are no cells and break no track.

Detections are written out here (the truth known by construction): bench_robustness's
h264-crf28 case gave two slippers made of blocks and dropped both croissants.
"""

import types
import warnings

import numpy as np
import pandas as pd

from ptv._cell_stage import _CellStage
from ptv.track._cell_link import link_cells

UM = 0.228
V_PX = 1.46  # px per frame: 3 mm/s at 9000 frames/s and 0.228 um/px


def _cell_rows(x0, frames, *, area=1200, contrast=0.16, y=40.0, length=17.6):
    rows = []
    for f in frames:
        x = x0 + V_PX * f
        rows.append({"frame": f, "x": x, "y": y, "nose_x": x + 0.6 * length, "rear_x": x - 0.4 * length,
                     "tail_x": x - 0.4 * length, "area": area, "extent_y": 48, "asymmetry": 0.05, "offset_y": 0.0,
                     "skew_deg": 0.0, "contrast": contrast, "partial": False, "n_rims": 2, "split": False})
    return rows


def test_a_cell_whose_centroid_jumps_for_a_frame_keeps_its_id():
    # a pair; blocks join the trailing cell at frame 40 and leave at 41 and again at 47:
    # its centroid jumps 20 px forward for one frame each time (bench_robustness h264-crf28:
    # 472 -> 494 -> 476 px)
    rows = _cell_rows(20.0, range(120)) + _cell_rows(70.0, range(120))
    df = pd.DataFrame(rows)
    jump = (df["x"] < 200) & df["frame"].isin([40, 47])
    df.loc[jump & (df["x"] < df["frame"] * V_PX + 45), "x"] += 20.0
    out = link_cells(df, max_disp_px=25.0, memory=3, fragment_px=26.0, view_px=(0.0, 400.0), max_area_ratio=3.0)
    # the last displacement sent the prediction 40 px ahead after the jump, a new track
    # took the cell, and the two took turns on it: each cell one id over its 120 frames
    assert sorted(out.groupby("cell").size().tolist()) == [120, 120]


def _stage(detections, shape=(80, 1024)):
    """A cell stage with its pass done: only what ``finish`` reads."""
    st = _CellStage.__new__(_CellStage)
    st.acq = types.SimpleNamespace(um_per_px=UM, fps=9000.0)
    st.bg = types.SimpleNamespace(shape=shape)
    st.walls = types.SimpleNamespace(width_px=12.0 / UM)  # (finish reads the width only)
    st.active, st.out_of_view = True, False
    st.notes, st.warnings, st.defocused = [], [], set()
    st.defocused_other_sign, st.cells_sign = set(), 0.0  # (as __init__ sets them)
    st.walls_reason = ""
    st.detections = [detections]
    return st


def test_blobs_of_blocks_are_no_cells_and_no_reference():
    rows = _cell_rows(20.0, range(500)) + _cell_rows(70.0, range(500))
    # a cell's image joined by blocks: 2,900 px for 12 frames, its own track (too far
    # from the cell's prediction), ahead of the pair
    rows += _cell_rows(180.0, range(259, 271), area=2900, contrast=0.12)
    # a streak of blocks along the wall: contrast 0.017, 1,600 px, 51 frames, half speed
    streak = _cell_rows(300.0, range(213, 264), area=1600, contrast=0.017, y=18.0)
    for r in streak:
        r["x"] = 300.0 + 0.7 * r["frame"]
        r["nose_x"] = r["rear_x"] = r["tail_x"] = np.nan
        r["asymmetry"], r["offset_y"], r["extent_y"] = 0.94, -21.0, 11
    # a "slipper" of blocks on the other wall: centroid 0.4 um from it (5.6 um off the
    # axis of the 12 um channel), 53 frames at 0.9 mm/s (H.264 at crf 25)
    wall = _cell_rows(400.0, range(0, 53), area=1300, contrast=0.10, y=40.0 + 5.6 / UM)
    for r in wall:
        r["x"] = 400.0 + 0.43 * r["frame"]
        r["nose_x"] = r["rear_x"] = r["tail_x"] = np.nan
        r["asymmetry"], r["offset_y"], r["extent_y"] = 0.94, 5.6 / UM, 11
    det = pd.DataFrame(rows + streak + wall)
    det["label"] = det.groupby("frame").cumcount() + 1
    st = _stage(det)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cells, records = st.finish()
    # the two cells, seen over 500 frames, are the cells (the 2,900 px blob made the
    # reference, and both were "under 0.6 of the largest cell"), and neither blob is one
    assert len(records) == 2, records
    assert sorted(cells.groupby("cell").size().tolist()) == [500, 500]
    assert all(abs(r["v_mm_s"] - 3.0) < 0.01 for r in records)  # 1.46 px/frame = 2.996 mm/s
    assert any("short tracks of moving dark blobs" in n for n in st.notes)
    # the blobs' frames are dropped for the tracers, as a cell's
    assert len(st.defocused) == 12 + 51
