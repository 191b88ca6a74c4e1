"""A bright blob of a cell's size between dark cells is no defocused tracer's centre.

tests/_foreign.py's low-light look (150 photo-electrons per pixel) over 180 frames, cells
at 1 mm/s: they move 87 px in the video and keep the background's median dark where they
pass, so frame / background shows a bright blob over the gap, 0.94 of a cell's area, for
60 frames (69-128).  It was set aside as "no cell" (under a quarter of the cells'
contrast: it is of the other sign) and, as the bright centres of defocused tracers are
(0.3-0.5 of a cell), every detection on it was dropped: the gap's trapped tracers with it
(in-focus recall of the trapped ones 0.53 over those frames; 0.81 of all over the video).
"""

import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

import ptv

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _foreign import ForeignScene, write  # noqa: E402


def test_trapped_tracers_on_a_bright_background_blob_are_kept(tmp_path):
    scene = dataclasses.replace(ForeignScene(), photons=150.0, read_noise_e=3.0, n_frames=180)
    path = tmp_path / "v.avi"
    truth = write(path, scene)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ptv.analyze_video(ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px), processes=1)
    t = truth["tracers"]
    t = t[t["trapped"] & t["visible"] & (t["z_um"].abs() < 1.0) & t["frame"].between(69, 128)]
    tracks = {int(f): g[["x", "y"]].to_numpy() for f, g in res.tracks.groupby("frame")}
    hit = 0
    for f, g in t.groupby("frame"):
        pts = tracks.get(int(f))
        if pts is not None and len(pts):
            d, _ = cKDTree(pts).query(g[["x", "y"]].to_numpy(), distance_upper_bound=1.0)
            hit += int(np.isfinite(d).sum())
    recall = hit / len(t)
    # measured (720 tracer positions): 0.53 before (the blob's detections dropped), 0.84
    # after; the rest is the low light's (in-focus recall over a 540-frame video of this
    # look 0.86).  The positions are ~12 tracers over 60 frames, so one tracer more or
    # less found moves the rate by ~0.08: 0.8 is half a tracer under the measured rate
    assert recall >= 0.8, (recall, len(t))
