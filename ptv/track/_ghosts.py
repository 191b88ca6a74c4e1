"""Tracks and positions that an inter-frame codec made: old tracer images kept in place.

An H.264 (MPEG, HEVC) P-frame codes most blocks as "skipped" or as a small residual on
the reference frame's pixels.  Where a tracer passed, the block may keep its old image
for 10-20 frames while the tracer has moved on.  ``ptv.detect._stale`` drops the
detections whose pixels are bit-identical copies of the previous frame; what it cannot
see are the copies the codec touched up with a quantised residual: the image then
jitters by 0.1-0.3 px about a fixed point.  On bench_robustness's pair at crf 23 (x264's
default) after the bit-identical copies were dropped: 1231 of 7818 track positions lay
farther than 1 px from every tracer, 35 tracks wholly so; 21 of those tracks (291
positions) stood still for 10-23 frames in the middle of a flow of 1.75 px per frame,
and 111 positions inside moving tracks had a step under 0.2 px between two frames.

Neither can be a tracer: in the lab frame a tracer in the channel is carried at the
local flow's speed (a duct's flow 0.2 um from a wall is still ~6-10 % of its mean), and a
tracer running at 1 px per frame does not stop for one frame (Stokes flow changes on
the scale of the cells' passage, milliseconds).  So, in an inter-frame compressed video
only (the pipeline applies these when ``ptv.detect._stale`` found copies):

* a *ghost track*: at least ``min_frames`` positions within ``max_spread_px`` (90th
  percentile of the distances from its median position; or three times its median
  ``ep``) and a net speed under ``speed_fraction`` of the flow's (the median net speed
  of the long tracks, at least ``min_flow_px`` per frame), more than ``wall_um`` from
  the walls when they are known: dropped.  A tracer's centre is at least its radius
  (0.125 um) from a wall, where a duct's flow is still ~6 % of its mean; the ghosts on
  that video moved at 0.000-0.033 px per frame against the long tracks' 1.75 (under
  2 %; the bound 3 %, half the slowest tracer's 6 %).  The stuck-object rule
  (``ptv.track._stuck``, >= 60 frames) is the long version of it;
* a *stale position*: a step under ``max_step_px`` from the track's previous frame
  in a track whose median step is over ``min_step_px`` (four times more): dropped
  (the track keeps its id, with one frame fewer).

Measured on that video: the ghost rule takes 291 false positions and 4 true ones, the
stale rule 81 false and 30 true (the codec's stale copy of a tracer within 1 px of its
true position still counts as "true" there).
"""

import numpy as np
import pandas as pd

from ._stuck import track_spread

__all__ = ["ghost_rows"]


def ghost_rows(tracks, walls=None, *, um_per_px=None, min_frames=5, max_spread_px=0.4, speed_fraction=0.03,
               min_flow_px=1.0, wall_um=1.0, max_step_px=0.2, min_step_px=0.8, long_frames=30):
    """Rows of ``tracks`` (``particle, frame, x, y``, optionally ``ep``) that an inter-frame
    codec made (see the module's text); ``walls`` (a ChannelWalls: ``top``, ``bottom``
    intercept and slope of each wall's row) and ``um_per_px`` to spare the tracks near
    the walls (None: none spared).

    Returns ``(mask, n_ghost_tracks, n_stale_positions)``: a boolean row mask over
    ``tracks`` (in its order) and the counts.
    """
    n = len(tracks)
    mask = np.zeros(n, bool)
    if n == 0:
        return mask, 0, 0
    cols = ["particle", "frame", "x", "y"] + (["ep"] if "ep" in tracks else [])
    t = tracks[cols].reset_index(drop=True)
    order = np.lexsort((t["frame"].to_numpy(), t["particle"].to_numpy()))
    t = t.iloc[order].reset_index(drop=True)
    pid = t["particle"].to_numpy()
    x, y, f = t["x"].to_numpy(float), t["y"].to_numpy(float), t["frame"].to_numpy(np.int64)
    spread = track_spread(t, max_spread_px).reindex(pid)  # (per track, on each of its rows)
    size, p90, limit = spread["n"].to_numpy(), spread["p90"].to_numpy(), spread["limit"].to_numpy()
    mx, my = spread["x"].to_numpy(), spread["y"].to_numpy()
    first = np.r_[True, pid[1:] != pid[:-1]]
    last = np.r_[pid[1:] != pid[:-1], True]
    i0 = np.maximum.accumulate(np.where(first, np.arange(n), 0))  # each row's track's first row
    i1 = np.minimum.accumulate(np.where(last, np.arange(n), n)[::-1])[::-1]  # and last row
    span = np.maximum(f[i1] - f[i0], 1)
    speed = np.hypot(x[i1] - x[i0], y[i1] - y[i0]) / span
    long_ = last & (size >= long_frames)
    flow = float(np.median(speed[long_])) if long_.any() else 0.0
    ghost = np.zeros(n, bool)
    if flow >= min_flow_px:
        ghost = (size >= min_frames) & (p90 <= limit) & (speed < speed_fraction * flow)
        if walls and um_per_px and ghost.any():
            scale = np.sqrt(1.0 + walls.tilt ** 2)
            dist = np.minimum(my - (walls.top[0] + walls.top[1] * mx), walls.bottom[0] + walls.bottom[1] * mx - my)
            ghost &= dist / scale * um_per_px > wall_um
    step = np.hypot(np.diff(x, prepend=np.nan), np.diff(y, prepend=np.nan))
    step[first] = np.nan
    consecutive = np.r_[False, np.diff(f) == 1] & ~first
    med_step = pd.Series(np.where(consecutive, step, np.nan)).groupby(pid, sort=False).transform("median").to_numpy()
    with np.errstate(invalid="ignore"):
        stale = consecutive & (step < max_step_px) & (med_step > min_step_px) & ~ghost
    out = ghost | stale
    mask[order] = out
    n_ghost = int(len(np.unique(pid[ghost])))
    return mask, n_ghost, int(stale.sum())
