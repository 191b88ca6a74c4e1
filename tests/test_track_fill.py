"""Gaps of tracks filled from spare and weak spots (ptv.track._fill, ptv.detect._weak):
hysteresis in the pipeline."""

import numpy as np
import pytest

from ptv.detect import locate_block
from ptv.synth._spots import render_spots
from ptv.track._fill import fill_gaps


def test_fill_gaps_takes_the_nearest_spot_of_each_missed_frame():
    # one track along x at 2 px per frame, frames 3 and 6-7 missed; another at y = 40
    f = np.array([0, 1, 2, 4, 5, 8, 9, 0, 1, 2, 3])
    x = np.r_[2.0 * np.array([0, 1, 2, 4, 5, 8, 9]), [10, 11, 12, 13]].astype(float)
    y = np.r_[np.full(7, 10.0), np.full(4, 40.0)]
    pid = np.r_[np.zeros(7, int), np.ones(4, int)]
    # spares: the right ones (0.3 px off), a decoy farther from frame 3's prediction,
    # one in the right place but a frame where no gap is, and one 1.6 px off (outside
    # the 0.6 px + a tenth of the 2 px step)
    sf = np.array([3, 3, 6, 7, 1, 6])
    sx = np.array([6.3, 6.9, 12.0, 14.2, 2.0, 10.4])
    sy = np.array([10.0, 10.0, 10.3, 10.0, 10.0, 11.6])
    take, ids = fill_gaps(f, x, y, pid, sf, sx, sy, max_gap=3)
    assert sorted(take.tolist()) == [0, 2, 3] and set(ids.tolist()) == {0}
    # a gap longer than max_gap is not filled
    take, _ = fill_gaps(f, x, y, pid, sf, sx, sy, max_gap=1)
    assert sorted(take.tolist()) == [0]
    # one spot wanted by two tracks' gaps goes to the nearer prediction
    f2 = np.array([0, 2, 0, 2])
    x2 = np.array([0.0, 2.0, 0.0, 2.0])
    y2 = np.array([0.0, 0.0, 1.2, 1.2])
    take, ids = fill_gaps(f2, x2, y2, np.array([5, 5, 7, 7]), np.array([1]), np.array([1.0]), np.array([0.8]),
                          max_gap=3)
    assert take.tolist() == [0] and ids.tolist() == [7]
    # a spot 0.85 px off the prediction: too far for a well-fitted spot, within three
    # fitted errors of a dim one (ep 0.3 px)
    args = (np.array([0, 2]), np.array([0.0, 2.0]), np.array([0.0, 0.0]), np.array([3, 3]), np.array([1]),
            np.array([1.0]), np.array([0.85]))
    assert len(fill_gaps(*args, max_gap=3, spare_ep=np.array([0.1]))[0]) == 0
    assert fill_gaps(*args, max_gap=3, spare_ep=np.array([0.3]))[0].tolist() == [0]
    # a track standing still (static structure, spanning under 2 px) gets no fills
    still = (np.array([0, 2, 3]), np.array([5.0, 5.4, 5.2]), np.array([7.0, 7.2, 7.1]), np.array([4, 4, 4]),
             np.array([1]), np.array([5.2]), np.array([7.1]))
    assert len(fill_gaps(*still, max_gap=3)[0]) == 0
    # nothing to fill with
    assert len(fill_gaps(f, x, y, pid, np.zeros(0), np.zeros(0), np.zeros(0), max_gap=3)[0]) == 0


def _dim_every_third(n_frames=45, seed=1):
    """Three bright tracers (sigma 1 px, background 10 counts, Poisson, 8-bit) moving +x
    at 1.3 px per frame, each at 75 counts (significance ~5, under the threshold of 6)
    in every third frame, 400 counts (~19) in the others."""
    rng = np.random.default_rng(seed)
    starts = np.array([[20.2, 16.3], [45.7, 32.6], [70.4, 48.1]])
    frames, truth = [], []
    for k in range(n_frames):
        pos = starts + [1.3 * k, 0.0]
        counts = np.where((np.arange(3) + k) % 3 == 0, 75.0, 400.0)
        frames.append(render_spots((64, 256), pos, sigma_px=1.0, counts=counts, background=10, rng=rng,
                                   dtype=np.uint8))
        truth.append((pos, counts))
    return np.array(frames), truth


def test_weak_spots_beside_the_detections():
    frames, truth = _dim_every_third(12)
    plain, _, _ = locate_block(frames, 5, polarity="bright")
    both, _, _ = locate_block(frames, 5, polarity="bright", weak_threshold=4.0)
    strong = both[~both["weak"]].drop(columns="weak").reset_index(drop=True)
    # the detections are those without weak spots, bit for bit
    assert strong.equals(plain.reset_index(drop=True))
    weak = both[both["weak"]]
    assert (weak["significance"] >= 4.0).all()
    # the dim tracers (frames after the first, which decides the sigma): found, mostly as
    # weak spots (their significance 4.2-6.5 on this seed; 2 of 11 under 4, none found)
    hits = {True: 0, False: 0}
    for k in range(1, len(frames)):
        pos, counts = truth[k]
        g = both[both["frame"] == k]
        for p in pos[counts < 100]:
            d = np.hypot(g["x"].to_numpy() - p[0], g["y"].to_numpy() - p[1])
            if len(d) and d.min() < 1.0:
                hits[bool(g["weak"].to_numpy()[d.argmin()])] += 1
    assert hits[True] + hits[False] >= 0.7 * (len(frames) - 1)
    assert hits[True] >= 0.5 * (len(frames) - 1)


@pytest.fixture(scope="module")
def analysed(tmp_path_factory):
    from ptv import analyze_video
    from ptv.io import write_avi

    frames, truth = _dim_every_third()
    path = tmp_path_factory.mktemp("fill") / "dim.avi"
    write_avi(path, list(frames), fps=9000)
    out = {}
    for name, opts in (("filled", None), ("plain", {"weak_threshold": None})):
        res = analyze_video(path, fps=9000, um_per_px=0.23, diameter=5, polarity="bright", cells=False,
                            processes=1, locate_options=opts)
        out[name] = res
    return out, truth


def _coverage(tracks, truth):
    """Share of the true positions with a track position within 1 px, and the track
    positions farther than 1 px from every true one."""
    found = far = 0
    for k, (pos, _) in enumerate(truth):
        t = tracks[tracks["frame"] == k][["x", "y"]].to_numpy()
        if len(t):
            d = np.hypot(t[:, None, 0] - pos[None, :, 0], t[:, None, 1] - pos[None, :, 1])
            found += int((d.min(axis=0) < 1.0).sum())
            far += int((d.min(axis=1) >= 1.0).sum())
    return found / (3 * len(truth)), far


def test_the_pipeline_keeps_the_frames_a_tracer_was_dim_in(analysed):
    out, truth = analysed
    filled, plain = out["filled"], out["plain"]
    cover_filled, far_filled = _coverage(filled.tracks, truth)
    cover_plain, _ = _coverage(plain.tracks, truth)
    # without the weak spots a third of the positions are gaps (the dim frames; their
    # significance 4-6.5 puts a few over the threshold): 0.711 on this seed; with them
    # 0.941 (the dim frames under 4 sd, about one in six, stay gaps, and a few dim spots
    # fitted farther than the gate)
    assert cover_plain < 0.8
    assert cover_filled >= 0.93
    assert far_filled == 0  # every filled position is the tracer's
    n_added = len(filled.tracks) - len(plain.tracks)
    assert filled.summary["n_filled_positions"] == n_added > 0
    assert plain.summary["n_filled_positions"] == 0
