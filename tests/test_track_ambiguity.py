"""The linker's ambiguity rule (ptv.track._link.AMBIGUITY, off by default): two tracers
that meet, known truth, small arrays."""

import numpy as np
import pandas as pd
import pytest

from ptv.track import _link, link, link_accuracy


def _crossings(n_events=20, n_frames=40, merge_px=1.0, noise=0.03, seed=0):
    """Pairs of tracers that meet, each pair 40 px from the next: both drift with a cell
    (0.5 px/frame) and cross at a small angle (relative speed 0.12-0.3 px/frame, as the
    trapped tracers of bench_foreign's vortex, median 0.05); closer than ``merge_px``
    the detector gives one spot at their midpoint, its true id either tracer's."""
    rng = np.random.default_rng(seed)
    rows = []
    f = np.arange(n_frames)
    for k in range(n_events):
        meet = rng.uniform(15, 25)
        vy = rng.uniform(0.06, 0.15)
        dvx = rng.uniform(-0.05, 0.05)
        xa = 40.0 * k + 0.5 * f
        xb = 40.0 * k + (0.5 + dvx) * f - dvx * meet
        ya, yb = 20.0 + vy * (f - meet), 20.0 - vy * (f - meet)
        close = np.hypot(xa - xb, ya - yb) < merge_px
        for i in f:
            if close[i]:
                rows.append((i, 0.5 * (xa[i] + xb[i]), 0.5 * (ya[i] + yb[i]), 2 * k + int(rng.random() < 0.5)))
            else:
                rows += [(i, xa[i], ya[i], 2 * k), (i, xb[i], yb[i], 2 * k + 1)]
    d = pd.DataFrame(rows, columns=["frame", "x", "y", "true_id"])
    d[["x", "y"]] += rng.normal(0, noise, (len(d), 2))
    return d


@pytest.fixture
def ambiguity(monkeypatch):
    def set_margin(value):
        monkeypatch.setattr(_link, "AMBIGUITY", value)
    return set_margin


def _long(out, n=10):
    # the pipeline keeps tracks of 10 positions or more
    return out[out.groupby("particle")["frame"].transform("size") >= n]


def test_off_by_default():
    assert _link.AMBIGUITY is None


@pytest.mark.parametrize("seed", [0, 1])
def test_crossing_tracers_not_swapped(ambiguity, seed):
    d = _crossings(seed=seed)
    ambiguity(None)
    off = _long(link(d, 3.0, memory=3, prior=(0.5, 0.0)))
    ambiguity(1.0)
    on = _long(link(d, 3.0, memory=3, prior=(0.5, 0.0)))
    p_off, p_on = link_accuracy(off)["precision"], link_accuracy(on)["precision"]
    # measured (seeds 0, 1): 0.914 / 0.913 off (the track through the merged spots goes on
    # with either tracer: a coin toss at each of the 20 meetings), 0.985 / 0.991 on
    assert p_off < 0.95, p_off
    assert p_on >= 0.98, p_on
    # the price: the merged spots and the stretch after them are left out (measured
    # 1213 / 1385 and 1176 / 1377 positions kept), the tracks before and after kept
    assert 0.8 * len(off) <= len(on) < len(off)


def test_two_tracks_meeting_at_one_spot_go_on(ambiguity):
    # A rises, B falls through the same row; frames 9-11 one detection at the midpoint.
    # With the rule, neither track takes it, both skip those frames (memory) and go on
    # with their own tracer: one id each before and after
    f = np.arange(21)
    # 2 px apart at frames 8 and 12, where the tracks pick them up again after 4 frames:
    # the swap then costs 2 x 2^2 / 4 px^2 more (the cost is d^2 over the frames since
    # each track was seen), above the margin of 1
    ya, yb = 10 + 0.5 * (f - 10), 10 - 0.5 * (f - 10)
    rows = []
    for i in f:
        if abs(ya[i] - yb[i]) <= 1.05:
            rows.append((i, 0.5 * i, 10.0, -1))
        else:
            rows += [(i, 0.5 * i, ya[i], 0), (i, 0.5 * i, yb[i], 1)]
    d = pd.DataFrame(rows, columns=["frame", "x", "y", "true_id"])
    ambiguity(1.0)
    out = link(d, 2.0, memory=3, prior=(0.5, 0.0))
    for tid in (0, 1):
        assert out.loc[out["true_id"] == tid, "particle"].nunique() == 1
    assert out.loc[out["true_id"] == 0, "particle"].iloc[0] != out.loc[out["true_id"] == 1, "particle"].iloc[0]
    merged = out[out["true_id"] == -1]
    assert len(merged) == 3 and merged["particle"].nunique() == 3  # each its own track of one
    assert not merged["particle"].isin(out.loc[out["true_id"] >= 0, "particle"]).any()


def test_tree_path_same_as_compiled(ambiguity, monkeypatch):
    rng = np.random.default_rng(4)
    n_tr, n_fr = 60, 80
    x0, y0 = rng.uniform(-150, 200, n_tr), rng.uniform(0, 60, n_tr)
    v = np.c_[rng.normal(3.0, 0.5, n_tr), rng.normal(0, 0.3, n_tr)]
    f = np.repeat(np.arange(n_fr), n_tr)
    xy = np.c_[np.tile(x0, n_fr), np.tile(y0, n_fr)] + f[:, None] * np.tile(v, (n_fr, 1))
    xy += rng.normal(0, 0.3, xy.shape)
    keep = (xy[:, 0] > 0) & (xy[:, 0] < 200) & (rng.random(len(f)) > 0.15)
    frames, coords = f[keep], xy[keep]
    ambiguity(1.0)
    compiled = _link.link_arrays(frames, coords, 2.5, memory=3)
    monkeypatch.setattr(_link, "_BRUTE_MAX", 0)  # every frame by the k-d tree path
    tree = _link.link_arrays(frames, coords, 2.5, memory=3)
    np.testing.assert_array_equal(compiled, tree)
    ambiguity(None)
    assert not np.array_equal(_link.link_arrays(frames, coords, 2.5, memory=3), compiled)  # the rule acted
