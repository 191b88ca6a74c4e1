"""Old tracer images an inter-frame codec kept in place (ptv.track._ghosts.ghost_rows)."""

import numpy as np
import pandas as pd

from ptv.track._ghosts import ghost_rows


class _Walls:  # a horizontal channel between rows 10 and 62 (12 um at 0.23 um/px)
    top, bottom, tilt = (10.0, 0.0), (62.0, 0.0), 0.0


def _scene(rng):
    """20 tracers carried at 1.2-2.2 px per frame over 60 frames, a ghost (15 frames
    jittering 0.15 px about a point in the middle of the channel), a slow tracer 0.3 um
    from the top wall (0.08 px per frame: a duct's flow there) and a moving tracer with
    one stale frame (its image not updated: the same position as the frame before)."""
    rows = []
    f = np.arange(60)
    for k in range(20):
        v = rng.uniform(1.2, 2.2)
        rows.append(pd.DataFrame({"particle": k, "frame": f, "x": 5 + v * f + rng.normal(0, 0.05, f.size),
                                  "y": 20 + 1.5 * k + rng.normal(0, 0.05, f.size)}))
    g = np.arange(20, 35)
    rows.append(pd.DataFrame({"particle": 100, "frame": g, "x": 300 + rng.normal(0, 0.15, g.size),
                              "y": 36 + rng.normal(0, 0.15, g.size)}))
    rows.append(pd.DataFrame({"particle": 101, "frame": f[:15], "x": 50 + 0.08 * f[:15], "y": 10 + 0.3 / 0.23
                              + rng.normal(0, 0.03, 15)}))
    x = 5 + 1.5 * f + rng.normal(0, 0.05, f.size)
    x[31] = x[30] + 0.02  # the codec's stale copy
    rows.append(pd.DataFrame({"particle": 102, "frame": f, "x": x, "y": 50.0 + rng.normal(0, 0.05, f.size)}))
    return pd.concat(rows, ignore_index=True).sample(frac=1.0, random_state=1).reset_index(drop=True)


def test_ghosts_and_stale_frames_go_slow_tracers_stay():
    t = _scene(np.random.default_rng(0))
    mask, n_ghost, n_stale = ghost_rows(t, _Walls(), um_per_px=0.23)
    dropped = t[mask]
    assert n_ghost == 1 and set(dropped["particle"]) == {100, 102}
    assert (dropped["particle"] == 100).sum() == 15  # the whole ghost
    stale = dropped[dropped["particle"] == 102]
    assert n_stale == 1 and stale["frame"].tolist() == [31]  # one frame of the moving track
    # the slow tracer by the wall, and every tracer of the flow, kept whole
    assert not t.loc[~mask, "particle"].isin([100]).any()
    assert (t.loc[~mask, "particle"] == 101).sum() == 15
    # without the walls the slow tracer is still kept: its 0.08 px per frame is over 3 %
    # of the flow's 1.7 (0.05)
    mask2, _, _ = ghost_rows(t)
    assert not t.loc[mask2, "particle"].isin([101]).any()


def test_a_slow_video_has_no_ghosts():
    # a flow of 0.5 px per frame (under min_flow_px): a still track is not told from the
    # flow's slowest tracers, and nothing is dropped as a ghost
    t = _scene(np.random.default_rng(1))
    moving = t["particle"] < 20
    t.loc[moving, "x"] = 5 + (t.loc[moving, "x"] - 5) / 4.0
    mask, n_ghost, _ = ghost_rows(t, _Walls(), um_per_px=0.23)
    assert n_ghost == 0 and not t.loc[mask, "particle"].isin([100]).any()


def test_empty():
    mask, n_ghost, n_stale = ghost_rows(pd.DataFrame(columns=["particle", "frame", "x", "y"]))
    assert len(mask) == 0 and n_ghost == 0 and n_stale == 0
