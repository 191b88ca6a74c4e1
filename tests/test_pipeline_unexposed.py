"""Frames that are no exposure of the scene (a camera's blank frames before the trigger,
a flash's white-out): analysed as empty, left out of the background, and said."""

import dataclasses
import warnings

import numpy as np
import pytest

import ptv
from _foreign import ForeignScene, render
from ptv.detect._background import estimate_background, exposed
from ptv.io import write_avi


def test_exposed_frames():
    rng = np.random.default_rng(0)
    frames = rng.poisson(120.0, (8, 32, 64)).astype(np.uint8)
    frames[1] = 0  # blank
    frames[2] = 255  # white-out: one value too
    frames[3] = (frames[3] // 3).astype(np.uint8)  # a third of the level: a dark frame
    frames[4] = np.minimum(frames[4].astype(int) * 3 // 2, 255).astype(np.uint8)  # 1.5x: flicker, kept
    assert exposed(frames).tolist() == [True, False, False, False, True, True, True, True]
    bg = estimate_background(frames)
    assert bg.n_unexposed == 3 and 1 not in bg.frames_used.tolist()
    assert abs(float(np.median(bg.image)) - 120.0) < 5.0


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    scene = dataclasses.replace(ForeignScene(), n_frames=180)
    frames, _ = render(scene)
    frames[:20] = 0  # the camera's first frames, before the trigger
    frames[120:124] = 255  # a flash
    path = tmp_path_factory.mktemp("unexposed") / "v.avi"
    write_avi(path, list(frames), fps=scene.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return ptv.analyze_video(ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px), processes=1)


def test_nothing_is_found_on_them_and_the_note_says_so(analysed):
    tr, cells, s = analysed.tracks, analysed.cells, analysed.summary
    bad = set(range(20)) | set(range(120, 124))
    # before: 150 false tracer positions on 30 blank frames (98 % of what was found there)
    assert not set(tr["frame"].unique()) & bad
    assert not set(cells["frame"].unique()) & bad
    assert any(n.startswith("24 frames are no exposure of the scene") for n in s["notes"])
    # the rest is analysed as usual: the pair, its gap and its tracers
    assert s["scene"] == "pair" and abs(s["d_rbc_um"] - 10.0) < 0.3
    assert not any("copies of the previous frame" in n for n in s["notes"])
    assert len(tr) > 1000
