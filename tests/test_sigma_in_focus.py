"""The video's spot width (``ptv._chunks._decide_sigma``, ``ptv.detect._fits._in_focus_sigma``):
the in-focus tracers' width, not pulled down by one-pixel defects or up by defocused
spots and merged pairs.

tests/_foreign.py renders tracers of sigma 0.17 um in focus (0.74 px at 0.23 um/px),
0.22 um (0.96 px) at 1 um from focus.  Its cmos-fpn-hot look (hot and dead pixels)
gave fits stuck at the fit's floor of 0.3 px, and the lower quartile of all the fits
(the code of h/split, ``_SIGMA_QUANTILE`` 0.25) was 0.3 px; its train-3 look (a crowded
vortex) has a tail of defocused spots and pairs fitted as one, and the median of all
(main's) was 1.01 px.
"""

import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import ptv
import ptv._chunks as chunks
import ptv.detect._fits as fits

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _foreign import ForeignScene, write  # noqa: E402

IN_FOCUS_PX = 0.17 / 0.23
# accepted: from 0.1 px under the in-focus width (the fits' scatter on ~15 spots) to
# the width 1 um from focus (0.96 px), which in-focus recall still counts
LOW, HIGH = IN_FOCUS_PX - 0.1, 0.22 / 0.23


def _decided_sigma(tmp_path, monkeypatch, scene):
    """The sigma the pipeline decides on ``scene`` (its first chunk)."""
    seen = []
    orig = chunks._decide_sigma

    def record(*a, **k):
        seen.append(orig(*a, **k))
        return seen[-1]

    monkeypatch.setattr(chunks, "_decide_sigma", record)
    path = tmp_path / "v.avi"
    write(path, scene)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ptv.analyze_video(ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px), processes=1)
    assert seen and seen[0] is not None
    return seen[0]


CASES = {
    # (scene, the old estimator that failed there: _SIGMA_QUANTILE of all the fits)
    "cmos-fpn-hot": (dict(column_fpn=0.01, hot_pixels=0.001), 0.25),
    "train-3": (dict(cells=3, n_trapped=16, seed=11), 0.5),
}


@pytest.mark.parametrize("name", list(CASES))
def test_the_videos_sigma_is_the_in_focus_width(tmp_path, monkeypatch, name):
    opts, old_q = CASES[name]
    scene = dataclasses.replace(ForeignScene(), n_frames=120, **opts)
    sigma = _decided_sigma(tmp_path, monkeypatch, scene)
    assert LOW < sigma < HIGH, sigma
    # the estimator before: a quantile of all the fits
    monkeypatch.setattr(fits, "_SIGMA_TOP", None)
    monkeypatch.setattr(fits, "_SIGMA_QUANTILE", old_q)
    old = _decided_sigma(tmp_path, monkeypatch, scene)
    assert not LOW < old < HIGH, old


def test_fits_at_the_floor_and_faint_fits_do_not_set_the_width():
    rng = np.random.default_rng(3)
    in_focus = rng.normal(0.74, 0.04, 12)
    signif_in = rng.uniform(15, 22, 12)
    floor = np.full(10, 0.3)  # one-pixel defects: significant, width not measured
    signif_floor = rng.uniform(15, 18, 10)
    faint = rng.normal(0.74, 0.15, 12) - 0.1  # faint fits scatter (and come out narrow)
    signif_faint = rng.uniform(5, 9, 12)
    defocused = rng.uniform(1.1, 2.2, 8)
    signif_def = rng.uniform(6, 12, 8)
    s = np.concatenate([in_focus, floor, faint, defocused])
    g = np.concatenate([signif_in, signif_floor, signif_faint, signif_def])
    assert abs(fits._in_focus_sigma(s, g) - 0.74) < 0.05  # (0.04 the in-focus fits' spread)
    # without significances: the quantile of all (the floor's 0.3 px in the lower quartile)
    assert fits._in_focus_sigma(s) == pytest.approx(np.quantile(s, fits._SIGMA_QUANTILE))


# The first chunk's fits on ptv.synth's tracers-rings look (bench_robustness's pair, 24
# December 2026): in-focus tracers of 0.49 px (motion-blurred to ~0.55), defocused ones
# imaged as dark rings, which fit wide (0.8-3 px, one at the 9 px cap) and are among the
# most significant (the four over 18 are 0.58-0.99 px wide)
RINGS_S = [0.539, 0.496, 0.665, 0.523, 0.478, 1.502, 1.173, 0.955, 1.793, 0.995, 1.68, 2.994, 2.886, 2.579, 0.536,
           0.541, 9.0, 0.793, 0.599, 0.389, 0.907, 0.819, 0.434, 0.536, 0.457, 0.546, 0.928, 0.989, 0.535, 0.576,
           0.633, 0.541, 0.458, 0.583, 0.882, 0.45]
RINGS_SIG = [11.0, 11.4, 12.4, 12.0, 10.9, 10.5, 9.4, 20.0, 10.4, 11.6, 10.6, 6.1, 12.6, 10.8, 11.6, 12.4, 12.2, 9.9,
             11.9, 10.1, 20.2, 12.4, 12.0, 10.9, 9.8, 12.2, 11.8, 18.3, 11.9, 11.4, 9.9, 12.6, 10.5, 20.2, 12.2, 7.0]


def test_rings_more_significant_than_spots_do_not_widen_the_sigma():
    s = fits._in_focus_sigma(RINGS_S, RINGS_SIG)
    # the most significant half alone gave 0.742 px (in-focus recall 0.951 -> 0.934 on
    # that video); the median of all, 0.616, is the smaller and is taken
    assert s == pytest.approx(0.616, abs=0.001)
    assert s < 0.7
