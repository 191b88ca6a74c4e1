"""The nose and the rear surface that ptv.detect.cells finds on ptv.bim's croissant drawn by
ptv.synth from its mesh (issue 12's closed loop at d = 6 um needs the gap frame to a tenth
of a pixel): noise-free renders at the pair's 3.64 mm/s, per frame ``detect_cells``, the
rear from the track's mean profile as ``ptv.track``'s ``_dimple_depth`` builds it.

Measured (h/edges): the nose 0.0077 um (0.034 px) downstream of the curved surface, sd
0.003 over 40 frames.  The rear surface (:func:`ptv.detect.cells.dimple._cap_summit`, the
summit of the profile mirrored about the nose) lies 0.011 um from the truth when mirrored
about the true outline, but 0.132 um downstream when mirrored about the detected nose: the
mirrored profile is flat over 1 px about its maximum, and the rim line's residue left by
a mirror point 0.034 px off moves that maximum by 0.50 px (15 times).  That is the leading cell's
rear 0.13-0.21 um downstream in ``benchmarks/bench_closed_loop.py`` (not fixed: the xfail).
"""

import dataclasses

import numpy as np
import pytest

from ptv import bim
from ptv.detect._background import Background
from ptv.detect.cells import detect_cells
from ptv.detect.cells.dimple import _cap_summit
from ptv.synth import make_scene
from ptv.synth._cells import cell_axis_extent
from ptv.synth._mesh_cells import mesh_cell
from ptv.synth._sprites import CellSprite

V = 3.64  # mm/s, the bim pair's speed


def _frames():
    sc = make_scene("croissant", tracers_in_view=0, passing_tracers=0, hairpin_tracers=0, v_rbc_mm_s=V,
                    frame_shape=(80, 320))
    body = mesh_cell(bim.croissant())
    cell = body.moved(30.0 - cell_axis_extent(body)[1])
    sc = dataclasses.replace(sc, cells=(cell,))
    s = sc.um_per_px
    rear, nose = cell_axis_extent(cell, y_um=0.0, z_um=0.0)
    sp = CellSprite(sc, cell, 0)
    base = np.full(sc.frame_shape, 2000.0)
    bg = Background(image=base.astype(np.float32), sigma=np.full(sc.frame_shape, 2.0, np.float32),
                    frames_used=np.arange(1))
    out = []
    for k in range(40):
        shift = V * 1e3 * k / sc.fps
        tr = np.ones(sc.frame_shape)
        sp.apply(tr, shift, s)
        r = detect_cells((base * tr).astype(np.float32), bg, um_per_px=s)[0].iloc[0]
        out.append({"profile": np.asarray(r["profile"], float), "x0": float(r["profile_x0"]),
                    "nose": float(r["nose_x"]), "tail": float(r["tail_x"]),
                    "true_nose": (nose + shift) / s, "true_rear": (rear + shift) / s})
    return out, s


@pytest.fixture(scope="module")
def frames():
    return _frames()


def _mean_profile(rows, key):
    length = float(np.median([r["nose"] - r["tail"] for r in rows]))
    grid = np.arange(-(length + 5.0), 5.0 + 1e-9, 0.25)
    acc = np.zeros_like(grid)
    for r in rows:
        acc += np.interp(grid, r["x0"] + np.arange(r["profile"].size) - r[key], r["profile"], left=0.0, right=0.0)
    return grid, acc / len(rows), length


def test_the_nose_is_found_on_the_curved_surface(frames):
    rows, s = frames
    err = np.array([r["nose"] - r["true_nose"] for r in rows]) * s
    # measured +0.0077 um, sd 0.003 (the rim line's vertex less the body's pull, _rim_shift)
    assert abs(np.median(err)) < 0.015 and err.std() < 0.01


def test_the_cap_summit_about_the_true_outline_is_the_rear_surface(frames):
    rows, s = frames
    grid, mean, length = _mean_profile(rows, "true_nose")
    depth = np.median([r["true_nose"] - r["true_rear"] for r in rows])  # 3.38 px
    k = _cap_summit(grid, mean, -length, 0.0, 1e-5)
    assert abs(k + depth) * s < 0.03  # measured 0.011 um


@pytest.mark.xfail(strict=True, reason="the cap summit moves many times the nose's error (issue 12): "
                                       "0.132 um downstream for a nose 0.0077 um off")
def test_the_cap_summit_about_the_detected_nose_is_the_rear_surface(frames):
    rows, s = frames
    grid, mean, length = _mean_profile(rows, "nose")
    # the rear surface relative to each frame's detected nose
    depth = np.median([r["nose"] - r["true_rear"] for r in rows])
    k = _cap_summit(grid, mean, -length, 0.0, 1e-5)
    assert abs(k + depth) * s < 0.05
