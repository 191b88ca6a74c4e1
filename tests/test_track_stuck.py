"""ptv.track._stuck.stuck_tracks: objects that do not move told apart from tracers."""

import numpy as np
import pandas as pd

from ptv.track._stuck import stuck_rows, stuck_tracks

FPS, UM_PER_PX = 9000.0, 0.23


def _track(pid, x, y, frames):
    return pd.DataFrame({"particle": pid, "frame": frames, "x": x, "y": y})


def test_dust_and_dead_pixels_are_stuck_and_tracers_are_not():
    rng = np.random.default_rng(0)
    f = np.arange(400)
    parts = []
    # two static objects localized to 0.1 and 0.15 px (the stand-in footage's dust: 0.05-0.15 px)
    parts.append(_track(0, 100 + rng.normal(0, 0.10, f.size), 30 + rng.normal(0, 0.10, f.size), f))
    parts.append(_track(1, 250 + rng.normal(0, 0.15, f.size), 40 + rng.normal(0, 0.15, f.size), f))
    # a fragment of object 0 (its track broken where a tracer passed): 20 frames at the site
    g = np.arange(500, 520)
    parts.append(_track(2, 100 + rng.normal(0, 0.1, g.size), 30 + rng.normal(0, 0.1, g.size), g))
    # a tracer passing over object 0 at 2 px/frame: 10 of its 60 frames within 10 px
    h = np.arange(60)
    parts.append(_track(3, 40 + 2.0 * h, 30 + rng.normal(0, 0.05, h.size), h))
    # a tracer near a wall, the slowest flow: 0.07 px/frame over 200 frames
    k = np.arange(200)
    parts.append(_track(4, 300 + 0.07 * k + rng.normal(0, 0.05, k.size), 12 + rng.normal(0, 0.05, k.size), k))
    # 40 freely diffusing 250 nm beads (D = 1.5 um^2/s, plasma at 37 C) over 60-200 frames:
    # the flow stopped, they are still tracers
    step = np.sqrt(2 * 1.5 / FPS) / UM_PER_PX  # px per axis per frame
    for b in range(40):
        n = int(rng.integers(60, 200))
        walk = np.cumsum(rng.normal(0, step, (n, 2)), axis=0) + rng.normal(0, 0.05, (n, 2))
        parts.append(_track(10 + b, 400 + walk[:, 0], 35 + walk[:, 1], np.arange(n)))
    tracks = pd.concat(parts, ignore_index=True)
    ids, sites = stuck_tracks(tracks)
    assert ids.tolist() == [0, 1, 2]
    # the sites to a localization error's fraction (0.1-0.15 px scatter over 400 frames)
    assert np.allclose(np.sort(sites[:, 0]), [100, 250], atol=0.05)
    assert np.allclose(sites[np.argsort(sites[:, 0]), 1], [30, 40], atol=0.05)


def test_a_faint_static_object_by_its_own_localization_error():
    rng = np.random.default_rng(1)
    f = np.arange(200)
    # scatter 0.25 px (p90 of the radius ~0.5 px > 0.4 px), its ep 0.25 px: 3 ep allows it
    t = _track(0, 50 + rng.normal(0, 0.25, f.size), 20 + rng.normal(0, 0.25, f.size), f).assign(ep=0.25)
    assert stuck_tracks(t)[0].tolist() == [0]
    assert stuck_tracks(t.drop(columns="ep"))[0].tolist() == []


def test_short_and_empty():
    f = np.arange(30)  # too short to be judged on its own, and no site to join
    assert stuck_tracks(_track(0, 10.0 + 0 * f, 10.0 + 0 * f, f))[0].tolist() == []
    ids, sites = stuck_tracks(pd.DataFrame(columns=["particle", "frame", "x", "y"]))
    assert ids.size == 0 and sites.shape == (0, 2)


def test_stuck_rows_clear_the_site_for_a_passing_tracer():
    rng = np.random.default_rng(2)
    f = np.arange(300)
    speck = _track(0, 100 + rng.normal(0, 0.1, f.size), 30 + rng.normal(0, 0.1, f.size), f)
    # a tracer crossing the speck at 1 px/frame: its detection at the site (frames 59-61,
    # within 0.7 px) is the speck's as much as its own
    h = np.arange(120)
    tracer = _track(1, 40.0 + 1.0 * h, 30.0 + 0 * h, h)
    tracks = pd.concat([speck, tracer], ignore_index=True)
    mask, n = stuck_rows(tracks)
    assert n == 1
    assert mask[: len(speck)].all()
    cleared = tracks[mask & (tracks["particle"] == 1).to_numpy()]
    assert sorted(cleared["frame"]) == [60]  # x = 100 only: 99 and 101 are 1 px away


def test_a_speck_fitted_at_two_points_in_broken_tracks_is_a_site():
    # bench_foreign's dust-10: one speck fitted at either of two points 0.8 px apart
    # (x 187.9 and 188.7), in 30 tracks of 2-105 frames (broken where the cells passed,
    # each jumping between the points): none long and still enough for stuck_tracks
    rng = np.random.default_rng(4)
    parts, pid, f0 = [], 0, 0
    while f0 < 540:
        n = int(rng.integers(2, 40))
        f = np.arange(f0, min(f0 + n, 540))
        lobe = rng.integers(0, 2, f.size) * 0.8
        parts.append(_track(pid, 187.9 + lobe + rng.normal(0, 0.06, f.size), 50.6 + rng.normal(0, 0.06, f.size), f))
        pid, f0 = pid + 1, f0 + n + int(rng.integers(1, 8))
    speck_ids = set(range(pid))
    # what the flow does at its slowest and busiest: tracers along one streamline near a
    # wall (0.07 px per frame), one after another through the same points 4 px apart
    # (each ~21 frames in a 1.5 px square: 37 % of the frames), and 40 at 1.5 px per
    # frame along the speck's own row
    for k in range(10):
        h = np.arange(57 * k, 57 * k + 200)
        h = h[h < 540]
        parts.append(_track(1000 + k, 300 + 0.07 * (h - 57 * k) + rng.normal(0, 0.05, h.size),
                            12 + rng.normal(0, 0.05, h.size), h))
    for k in range(40):
        h = np.arange(13 * k, 13 * k + 60)
        parts.append(_track(2000 + k, 100 + 1.5 * (h - 13 * k), 50.6 + rng.normal(0, 0.05, h.size), h))
    tracks = pd.concat(parts, ignore_index=True)
    assert stuck_tracks(tracks)[0].tolist() == []  # (the per-track rule sees none of it)
    from ptv.track._stuck import recurring_sites

    sites = recurring_sites(tracks)
    assert len(sites) == 1 and np.allclose(sites[0], [188.3, 50.6], atol=0.3), sites
    mask, n = stuck_rows(tracks)
    speck = tracks["particle"].isin(speck_ids).to_numpy()
    assert mask[speck].all()  # every position of the speck, at either point
    assert n == len(speck_ids)
    # the slow stream keeps every position; the fast one only loses its passages over
    # the speck (within 1 px of it: one or two frames of each tracer)
    slow = tracks["particle"].between(1000, 1999).to_numpy()
    assert not mask[slow].any()
    fast = tracks["particle"] >= 2000
    lost = tracks[mask & fast.to_numpy()].groupby("particle").size()
    assert lost.max() <= 2 and (np.abs(tracks.loc[mask & fast.to_numpy(), "x"] - 188.3) <= 1.0).all()
