"""Track fragments after linking: joined across gaps along their own motion, cut where
they jump from one tracer to a neighbour (moved out of ``ptv.track._link``, which
re-exports both)."""

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from ptv.errors import InputError

__all__ = ["close_gaps", "split_at_jumps"]


def close_gaps(tracks, *, max_gap, max_distance, x="x", y="y", frame="frame", id="particle",
               n_fit=5):
    """Join track fragments across gaps of up to ``max_gap`` missed frames.

    For slow tracks in a frame where they move little, e.g. tracers trapped between
    two cells in the cells' co-moving frame (~0.3 px/frame there against ~2 px/frame
    in the lab), a detector that loses a tracer for 5-20 frames next to a cell's rim
    breaks its track, and a longer ``memory`` in :func:`link` would cost precision
    among the fast lab-frame tracers (measured on :func:`channel_trajectories`: recall
    0.998 -> 0.89 at memory 15). Here a fragment's end and a later fragment's start
    are each extrapolated to the middle of the gap with the velocity of their
    ``n_fit`` outermost points, and joined when they meet within ``max_distance``;
    the pairs are chosen one to one at the least total squared distance
    (``scipy.optimize.linear_sum_assignment``), unjoined at cost ``max_distance**2``.

    Parameters
    ----------
    tracks : DataFrame
        Linked positions with columns ``id``, ``frame``, ``x``, ``y`` (any units,
        the same as ``max_distance``).
    max_gap : int
        Most frames missed between two fragments (>= 0; 0: only adjacent frames).
    max_distance : float
        Largest miss distance at the gap's middle.
    x, y, frame, id : str
        Column names.
    n_fit : int
        Points at each fragment's end used for its velocity.

    Returns
    -------
    DataFrame
        A copy of ``tracks`` with ``id`` replaced by the id of each chain's first
        fragment, and a column ``n_fragments``.
    """
    missing = [c for c in (x, y, frame, id) if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lack column {missing[0]!r}")
    if not (int(max_gap) == max_gap and max_gap >= 0):
        raise InputError(f"max_gap must be a non-negative integer, not {max_gap!r}")
    if not max_distance > 0:
        raise InputError(f"max_distance must be positive, not {max_distance!r}")
    out = tracks.copy()
    if len(out) == 0:
        out["n_fragments"] = pd.Series(dtype=np.int64)
        return out
    ends = []
    for pid, g in out.dropna(subset=[x, y]).sort_values(frame).groupby(id, sort=False):
        f = g[frame].to_numpy(float)
        p = g[[x, y]].to_numpy(float)
        k = min(int(n_fit), len(f))

        def velocity(ff, pp):
            if len(ff) < 2 or np.ptp(ff) == 0:
                return np.zeros(2)
            return np.polyfit(ff - ff.mean(), pp, 1)[0]

        ends.append((pid, f[0], p[0], velocity(f[:k], p[:k]), f[-1], p[-1], velocity(f[-k:], p[-k:])))
    n = len(ends)
    first = np.array([e[1] for e in ends])
    last = np.array([e[4] for e in ends])
    gap = first[None, :] - last[:, None] - 1  # frames missed between end of i and start of j
    ii, jj = np.nonzero((gap >= 0) & (gap <= max_gap))
    mapping = {}
    if len(ii):
        half = 0.5 * (gap[ii, jj] + 1)
        end_i = np.array([ends[i][5] + half_k * ends[i][6] for i, half_k in zip(ii, half)])
        start_j = np.array([ends[j][2] - half_k * ends[j][3] for j, half_k in zip(jj, half)])
        dist2 = np.sum((end_i - start_j) ** 2, axis=1)
        ok = dist2 <= max_distance**2
        ii, jj, dist2 = ii[ok], jj[ok], dist2[ok]
        if len(ii):
            cost = np.full((n, n), max_distance**2 * 2)  # worse than not joining
            cost[ii, jj] = dist2
            # rows: ends, columns: starts; the "not joined" option costs max_distance**2
            big = np.block([[cost, np.where(np.eye(n, dtype=bool), max_distance**2, np.inf)],
                            [np.where(np.eye(n, dtype=bool), max_distance**2, np.inf), np.zeros((n, n))]])
            r, c = linear_sum_assignment(np.where(np.isfinite(big), big, 1e18))
            nxt = {int(a): int(b) for a, b in zip(r, c) if a < n and b < n and cost[a, b] <= max_distance**2}
            heads = set(range(n)) - set(nxt.values())
            for h in heads:
                k = h
                while True:
                    mapping[ends[k][0]] = ends[h][0]
                    if k not in nxt:
                        break
                    k = nxt[k]
    ids = out[id]
    if mapping:
        out[id] = ids.map(lambda v: mapping.get(v, v)).astype(ids.dtype)
    counts = pd.Series(ids.to_numpy()).groupby(out[id].to_numpy()).nunique()
    out["n_fragments"] = out[id].map(counts).astype(np.int64)
    return out


def split_at_jumps(tracks, *, max_jump, x="x", y="y", frame="frame", id="particle"):
    """Cut tracks where they jump: a link from one tracer to a neighbour.

    Two tracers on nested loops between two cells run side by side 1-2 px apart; when
    one is lost, the linker (or :func:`close_gaps`) may continue its track on the
    other. In the cells' frame such a swap is a step far beyond the track's own
    motion (measured on ptv.synth cluster videos: 0.48 um against a median step of
    0.03 um and a 99th percentile of 0.08 um). A track is cut before every step
    whose length exceeds the track's median step per frame times the frames it
    spans by more than ``max_jump``.

    Parameters
    ----------
    tracks : DataFrame
        Columns ``id``, ``frame``, ``x``, ``y``.
    max_jump : float
        Excess step length (units of ``x``, ``y``) that cuts a track; 5 times the
        localization noise or so.
    x, y, frame, id : str
        Column names.

    Returns
    -------
    DataFrame
        A copy of ``tracks`` (same index) in which each piece after a cut has a new
        integer id (above the largest present); the first piece keeps its id.
    """
    missing = [c for c in (x, y, frame, id) if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lack column {missing[0]!r}")
    if not max_jump > 0:
        raise InputError(f"max_jump must be positive, not {max_jump!r}")
    out = tracks.copy()
    if len(out) == 0:
        return out
    next_id = int(out[id].max()) + 1
    new = out[id].to_numpy().copy()
    pos = {k: i for i, k in enumerate(out.index)}
    for _pid, g in out.sort_values(frame).groupby(id, sort=False):
        if len(g) < 3:
            continue
        f = g[frame].to_numpy(float)
        step = np.hypot(np.diff(g[x].to_numpy(float)), np.diff(g[y].to_numpy(float)))
        df = np.diff(f)
        ok = df > 0
        if not ok.any():
            continue
        rate = float(np.median(step[ok] / df[ok]))
        cuts = np.flatnonzero(step - rate * df > max_jump) + 1
        if len(cuts) == 0:
            continue
        rows = np.array([pos[k] for k in g.index])
        for a, b in zip(cuts, np.r_[cuts[1:], len(g)]):
            new[rows[a:b]] = next_id
            next_id += 1
    out[id] = new.astype(out[id].dtype)
    return out
