"""Gaps in tracks filled from detections the linker left out and from weak spots.

A track the linker continued over one to ``memory`` missed frames (its ``memory``) has
no position in them, though the tracer was there: at the limit of detection it fell
under the threshold (:mod:`ptv.detect._weak`), or the linker gave its detection to
nobody (a short track it started, dropped by ``min_track_length``).  Each missed frame
has the position the track predicts, interpolated between its positions on either side;
the nearest spare spot within ``radius`` px of it (plus a share of the track's step
there, for the interpolation's error on a curved path) fills it.  A spare spot fills one
gap at most (the nearest prediction), and a gap takes one spot.

Hysteresis, as in Canny's edges: a weak spot is accepted only where a track of
detections passes, so the frame-wide false-alarm rate of the threshold is kept while
the tracks keep the frames their tracer was dim in.
"""

import numpy as np
from scipy.spatial import cKDTree

# (px) the spot must lie this close to the interpolated position, plus _STEP_SHARE of
# the track's step per frame there: in-focus tracers at the detection limit are fitted
# to 0.2-0.4 px (their ep), and a trapped tracer's path bends by under 0.1 px over
# three frames (bench_foreign's few-photons: 0.5 px per frame on 30 ms orbits of ~20 px)
FILL_RADIUS = 1.0
_STEP_SHARE = 0.25


def fill_gaps(frame, x, y, particle, spare_frame, spare_x, spare_y, *, max_gap, radius=FILL_RADIUS):
    """Spare spots that fill the gaps of tracks.

    Parameters
    ----------
    frame, x, y, particle : (n,) ndarray
        The tracks' positions (any order).
    spare_frame, spare_x, spare_y : (m,) ndarray
        Spots in no track.
    max_gap : int
        Longest run of missed frames filled (the linker's memory).
    radius : float
        Distance (px) from the interpolated position within which a spot is taken,
        widened by a quarter of the track's step per frame across the gap.

    Returns
    -------
    take, ids : (k,) ndarray
        Indices into the spare spots and the particle each fills.
    """
    none = (np.zeros(0, np.int64), np.zeros(0, np.asarray(particle).dtype))
    if len(frame) < 2 or len(spare_frame) == 0 or max_gap < 1:
        return none
    frame = np.asarray(frame, np.int64)
    order = np.lexsort((frame, particle))
    f, px, py, pid = frame[order], np.asarray(x, float)[order], np.asarray(y, float)[order], np.asarray(particle)[order]
    gap = np.diff(f)
    at = np.flatnonzero((pid[1:] == pid[:-1]) & (gap > 1) & (gap <= max_gap + 1))
    if not len(at):
        return none
    span = gap[at]
    # every missed frame of every gap: its track's positions on either side
    reps = span - 1
    g = np.repeat(at, reps)
    k = np.arange(int(reps.sum())) - np.repeat(np.cumsum(reps) - reps, reps) + 1  # 1 .. span - 1
    u = k / np.repeat(span, reps)
    qf = f[g] + k
    qx = px[g] + u * (px[g + 1] - px[g])
    qy = py[g] + u * (py[g + 1] - py[g])
    step = np.hypot(px[g + 1] - px[g], py[g + 1] - py[g]) / np.repeat(span, reps)
    tol = radius + _STEP_SHARE * step
    # the frames far apart in a third coordinate: a query never reaches another frame
    sep = 10.0 * (float(tol.max()) + 1.0)
    spare = np.c_[np.asarray(spare_x, float), np.asarray(spare_y, float), sep * np.asarray(spare_frame, float)]
    d, j = cKDTree(spare).query(np.c_[qx, qy, sep * qf], distance_upper_bound=float(tol.max()))
    hit = np.isfinite(d) & (d <= tol)
    q = np.flatnonzero(hit)
    if not len(q):
        return none
    # a spot to the nearest of the predictions that want it
    q = q[np.lexsort((d[q], j[q]))]
    first = np.r_[True, j[q][1:] != j[q][:-1]]
    q = q[first]
    return j[q].astype(np.int64), pid[g[q]]
