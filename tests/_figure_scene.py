"""A drawn scene with known ground truth for the figure and report tests (tests/test_plot.py,
tests/test_report.py): a dark ellipse (the cell, or two) moving along a 12 um channel
between two dark walls, and tracers faster than the cell."""

import numpy as np
import pandas as pd

from ptv._view import comoving_view
from ptv.track import cell_motion

UM = 0.25  # um/px
FPS = 1000.0
ROWS, COLS, N = 64, 320, 80
WALLS = (8.0, 56.0)  # rows of the walls: 48 px = 12 um apart
A_PX, B_PX = 14.0, 9.0  # the cell's semi-axes along and across the channel
VX = 1.5  # px/frame


class _Frames:
    """The little a ComovingView reads of a Video: len, frame_shape, frames by index."""

    def __init__(self, frames):
        self.frames = frames
        self.frame_shape = frames.shape[1:]

    def __len__(self):
        return len(self.frames)

    def __getitem__(self, i):
        return self.frames[i]


class _Walls:
    """Straight horizontal walls (as ptv.detect.ChannelWalls: top, bottom lines, tilt)."""

    top = np.array([WALLS[0], 0.0])
    bottom = np.array([WALLS[1], 0.0])
    tilt = 0.0

    def __bool__(self):
        return True


def _scene(n_cells=1, gap_px=40.0, seed=0):
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:ROWS, 0:COLS].astype(float)
    bg = np.full((ROWS, COLS), 200.0)
    for w in WALLS:
        bg[np.abs(yy - w) < 1.5] = 60.0
    axis = 0.5 * sum(WALLS)
    frames = np.empty((N, ROWS, COLS), np.float32)
    cells, tracks = [], []
    tracer_x = rng.uniform(0, COLS, 40)
    tracer_y = rng.uniform(WALLS[0] + 4, WALLS[1] - 4, 40)
    for f in range(N):
        img = bg.copy()
        for c in range(n_cells):
            xc = 60.0 + VX * f + c * (2 * A_PX + gap_px)
            inside = ((xx - xc) / A_PX) ** 2 + ((yy - axis) / B_PX) ** 2 <= 1
            img[inside] = 120.0
            cells.append({"frame": f, "cell": c, "x": xc, "y": axis})
        for k, (x0, y0) in enumerate(zip(tracer_x, tracer_y)):
            x = (x0 + 2.5 * f) % COLS  # faster than the cell: they cross it
            img[(xx - x) ** 2 + (yy - y0) ** 2 <= 2.0] = 20.0
            tracks.append({"frame": f, "particle": k, "x": x, "y": y0, "t_s": f / FPS,
                           "vx_mm_s": 2.5 * UM * FPS * 1e-3, "vy_mm_s": 0.0})
        frames[f] = img + rng.normal(0, 2.0, img.shape)
    cells = pd.DataFrame(cells)
    tracks = pd.DataFrame(tracks)
    # a track per pass of the periodic box: no jump across the frame
    jump = tracks.sort_values(["particle", "frame"]).groupby("particle")["x"].diff() < 0
    tracks["particle"] = tracks["particle"] * 10 + jump.groupby(tracks["particle"]).cumsum()
    return _Frames(frames), bg, cells, tracks


def _view(n_cells=1, **kw):
    video, bg, cells, tracks = _scene(n_cells, **kw)
    motion = cell_motion(cells, fps=FPS, um_per_px=UM)
    pairs = None
    if n_cells == 2:
        pairs = pd.DataFrame({"leading": [1], "trailing": [0], "first_frame": [0], "last_frame": [N - 1]})
    view = comoving_view(video, cells, motion, background=bg, walls=_Walls(), pairs=pairs, um_per_px=UM, fps=FPS,
                         max_frames=60)
    return view, tracks




def analysis(n_cells=2):
    """An Analysis of the drawn scene, as analyze_video would return it (view, orbits, summary)."""
    from ptv.pipeline import Analysis

    view, tracks = _view(n_cells)
    video, bg, cells, _ = _scene(n_cells)
    tracks = tracks.assign(x_um=tracks["x"] * UM, y_um=tracks["y"] * UM)
    x, y = view.positions(tracks["frame"], tracks["x"], tracks["y"])
    tracks = tracks.assign(x_rel_um=x, y_rel_um=y, vx_rel_mm_s=tracks["vx_mm_s"] - VX * UM * FPS * 1e-3,
                           vy_rel_mm_s=0.0)
    pid = sorted(tracks["particle"].unique())[:3]
    orbits = pd.DataFrame({"particle": pid, "period_s": [0.045, 0.047, np.nan], "fraction_observed": [0.6, 0.7, 0.2],
                           "success": [True, True, False]})
    summary = {
        "n_frames": N, "fps": FPS, "um_per_px": UM,
        "cells": [{"cell": c, "v_mm_s": VX * UM * FPS * 1e-3, "shape": "croissant"} for c in range(n_cells)],
        "v_rbc_mm_s": VX * UM * FPS * 1e-3, "d_rbc_um": 10.0 if n_cells > 1 else None,
        "orbits": orbits[orbits["success"]][["particle", "period_s", "fraction_observed"]].to_dict("records"),
        "period_s": 0.046 if n_cells > 1 else None, "period_stderr_s": 0.002 if n_cells > 1 else None,
        "video": "drawn/scene.avi", "frame_shape": [ROWS, COLS], "polarity": "dark", "diameter_px": 5.0,
        "search_range_px": 4.0, "n_features": len(tracks), "n_tracks": int(tracks["particle"].nunique()),
        "flow_direction": "+x", "processes": 1, "scene": "pair" if n_cells > 1 else "single cell",
        "notes": ["a note <for> the reader & its escaping"],
        "timings_s": {"background_s": 0.1, "detect_s": 1.0, "link_s": 0.2, "analysis_s": 0.3, "total_s": 1.6},
        "acquisition": {"fps": FPS, "um_per_px": UM, "channel_width_um": 12.0,
                        "sources": {"fps": "argument", "um_per_px": "sidecar", "channel_width_um": "default"}},
    }
    return Analysis(cells=cells, tracks=tracks, summary=summary,
                    results={"view": view, "orbits": orbits} if n_cells > 1 else {"view": view}, background=bg)
