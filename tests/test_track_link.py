"""Linking against ground truth: synthetic channel trajectories with known ids."""

import numpy as np
import pandas as pd
import pytest

from ptv.errors import InputError
from ptv.track import _link, channel_trajectories, link, link_accuracy


@pytest.fixture(scope="module")
def sparse():
    # ~30 tracers in an 80 x 1024 field, steps up to 8 px/frame, 5% missed detections
    return channel_trajectories(400, 30, rng=np.random.default_rng(1))


def test_links_sparse_scene_with_cell_prior(sparse):
    out = link(sparse, 3.0, memory=3, prior=(4.0, 0.0))
    acc = link_accuracy(out)
    # Issue goals: recall >= 0.95, precision >= 0.98.  Measured here 0.998 / 0.9996
    # (seed 1); the goal leaves room for other seeds.
    assert acc["recall"] >= 0.95 and acc["precision"] >= 0.98, acc
    assert out.index.equals(sparse.index) and out["particle"].dtype.kind == "i"


def test_links_dense_scene():
    # 150 tracers in view: a density where subnet searches blow up; accuracy holds
    feats = channel_trajectories(150, 150, rng=np.random.default_rng(2))
    acc = link_accuracy(link(feats, 3.0, memory=3, prior=(4.0, 0.0)))
    assert acc["recall"] >= 0.95 and acc["precision"] >= 0.98, acc


def test_gap_closing_over_missed_frames():
    # one tracer moving 5 px/frame, missing frames 3, 4 and 5: one track with memory=3
    f = np.array([0, 1, 2, 6, 7])
    feats = pd.DataFrame({"frame": f, "x": 5.0 * f, "y": 10.0})
    assert link(feats, 2.0, memory=3, prior=(5.0, 0.0))["particle"].nunique() == 1
    assert link(feats, 2.0, memory=2, prior=(5.0, 0.0))["particle"].nunique() == 2


def test_crossing_tracers_follow_their_velocity():
    # two tracers crossing in y at constant velocity: prediction keeps them apart
    f = np.arange(10)
    a = pd.DataFrame({"frame": f, "x": 3.0 * f, "y": 10 + 0.8 * f, "true_id": 0})
    b = pd.DataFrame({"frame": f, "x": 3.0 * f, "y": 17.2 - 0.8 * f, "true_id": 1})
    out = link(pd.concat([a, b], ignore_index=True), 1.5, memory=0, prior=(3.0, 0.0))
    assert link_accuracy(out, memory=0) == {"precision": 1.0, "recall": 1.0, "n_true": 18, "n_found": 18}


def test_empty_and_single():
    empty = pd.DataFrame({"frame": pd.Series(dtype=int), "x": pd.Series(dtype=float), "y": pd.Series(dtype=float)})
    assert len(link(empty, 3.0)) == 0 and "particle" in link(empty, 3.0)
    one = pd.DataFrame({"frame": [4], "x": [1.0], "y": [2.0]})
    assert link(one, 3.0)["particle"].tolist() == [0]


def test_bad_input():
    with pytest.raises(InputError, match="column 'frame'"):
        link(pd.DataFrame({"x": [1.0], "y": [1.0]}), 3.0)
    with pytest.raises(InputError, match="finite"):
        link(pd.DataFrame({"frame": [0], "x": [np.nan], "y": [1.0]}), 3.0)
    with pytest.raises(InputError, match="search_range"):
        link(pd.DataFrame({"frame": [0], "x": [1.0], "y": [1.0]}), 0.0)


# --- the compiled per-frame loop against the Python loop it replaced ---------------

def _reference_link_arrays(frames, coords, search_range, *, memory=3, prior=None):
    """The Python per-frame loop of ptv.track.link_arrays before it was compiled."""
    class Tracks:
        def __init__(self, cap):
            self.n = 0
            self.pos, self.vel = np.empty((cap, 2)), np.zeros((cap, 2))
            self.last, self.seen = np.empty(cap, np.int64), np.zeros(cap, np.int64)

        def add(self, xy, frame, vel):
            ids = np.arange(self.n, self.n + len(xy))
            self.pos[ids], self.vel[ids], self.last[ids], self.seen[ids] = xy, vel, frame, 1
            self.n += len(xy)
            return ids

    prior = prior or (lambda xy, frame: np.zeros_like(xy))
    order = np.argsort(frames, kind="stable")
    ids = np.empty(len(frames), np.int64)
    bounds = np.flatnonzero(np.diff(frames[order])) + 1
    tracks = Tracks(len(frames))
    r2 = float(search_range) ** 2
    for chunk in np.split(order, bounds) if len(order) else []:
        t = int(frames[chunk[0]])
        xy = coords[chunk]
        active = np.flatnonzero(t - tracks.last[: tracks.n] <= memory + 1)
        assigned = np.full(len(chunk), -1, np.int64)
        if len(active) and len(xy):
            gap = (t - tracks.last[active]).astype(float)
            vel = tracks.vel[active].copy()
            once = tracks.seen[active] == 1
            if once.any():
                vel[once] = _link._local_flow(tracks, active, once, vel[once], search_range)
            pred = tracks.pos[active] + gap[:, None] * vel
            radius = search_range * np.sqrt(gap) * np.where(once, _link._FIRST_STEP, 1.0)
            assigned_rows = _link._assign(pred, radius, xy, r2)
            hit = assigned_rows >= 0
            assigned[assigned_rows[hit]] = active[hit]
        linked = assigned >= 0
        if linked.any():
            tid = assigned[linked]
            step = (xy[linked] - tracks.pos[tid]) / (t - tracks.last[tid])[:, None]
            once = tracks.seen[tid] == 1
            w = np.where(once, 1.0, _link._SMOOTH)[:, None]
            tracks.vel[tid] = w * step + (1 - w) * tracks.vel[tid]
            tracks.pos[tid] = xy[linked]
            tracks.last[tid] = t
            tracks.seen[tid] += 1
        new = ~linked
        if new.any():
            start = np.asarray(prior(xy[new], t), dtype=float).reshape(-1, 2)
            assigned[new] = tracks.add(xy[new], t, start)
        ids[chunk] = assigned
    _, first = np.unique(ids, return_index=True)
    rank = np.empty(tracks.n, np.int64)
    rank[ids[np.sort(first)]] = np.arange(len(first))
    return rank[ids]


def _random_scene(seed, n_frames=120, n_tracers=60):
    # dense (60 tracers in 200 x 60 px, steps of ~3 px against a search range of 2.5):
    # many ambiguous components; 15% missed detections (gaps for memory), tracers
    # entering from the left (new tracks), shuffled rows
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-150, 200, n_tracers)
    y0 = rng.uniform(0, 60, n_tracers)
    v = np.c_[rng.normal(3.0, 0.5, n_tracers), rng.normal(0, 0.3, n_tracers)]
    f = np.repeat(np.arange(n_frames), n_tracers)
    xy = np.c_[np.tile(x0, n_frames), np.tile(y0, n_frames)] + f[:, None] * np.tile(v, (n_frames, 1))
    xy += rng.normal(0, 0.3, xy.shape)
    keep = (xy[:, 0] > 0) & (xy[:, 0] < 200) & (rng.random(len(f)) > 0.15)
    perm = rng.permutation(np.flatnonzero(keep))
    return f[perm], xy[perm]


def _prior(xy, frame):
    # a position- and frame-dependent first step, as the cells' motion gives
    return np.c_[2.5 + 0.002 * xy[:, 0] + 0.001 * frame, 0.01 * np.sin(xy[:, 1])]


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("prior", [None, _prior])
def test_compiled_loop_equals_python_loop(seed, prior):
    frames, coords = _random_scene(seed)
    ref = _reference_link_arrays(frames, coords, 2.5, memory=3, prior=prior)
    out = _link.link_arrays(frames, coords, 2.5, memory=3, prior=prior)
    # the same arithmetic in the same order: identical ids, not merely as accurate
    np.testing.assert_array_equal(out, ref)
    # the scene exercises what it should: new tracks after the first frame, tracks
    # continued across gaps, and ambiguous components (more than one link candidate)
    assert len(np.unique(ref)) > 60
    order = np.lexsort((frames, ref))
    same = np.diff(ref[order]) == 0
    assert np.any(np.diff(frames[order])[same] > 1)


def test_large_frames_take_the_tree_path(monkeypatch):
    frames, coords = _random_scene(3)
    ref = _reference_link_arrays(frames, coords, 2.5, memory=2, prior=_prior)
    monkeypatch.setattr(_link, "_BRUTE_MAX", 0)  # every frame counts as large
    np.testing.assert_array_equal(_link.link_arrays(frames, coords, 2.5, memory=2, prior=_prior), ref)
