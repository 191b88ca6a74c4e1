"""Frame-to-frame linking by optimal assignment, with a motion predictor.

Written here rather than taken from trackpy.link because trackpy's subnet search is
combinatorial: in dense scenes with large steps (tracers in a capillary move several
pixels a frame) it gives up ("Subnetwork contains N points") or takes very long.
Here each frame is one sparse assignment problem: candidate pairs within
``search_range`` of each track's *predicted* position, split into connected
components; a component with one track and one candidate is linked directly, larger
ones are solved exactly with ``scipy.optimize.linear_sum_assignment`` on a matrix
augmented with "not linked" entries (cost ``search_range**2``), as in the
Jaqaman et al. (2008) formulation.

Prediction: a track seen at least twice moves on with its smoothed last velocity; a
new track moves with ``prior(xy, frame)``, e.g. the velocity of the nearest cell,
which is what links tracers in the cells' co-moving frame.  Tracks may skip up to
``memory`` frames (gap closing); the search radius grows as sqrt(gap) then.

An ambiguity rule (``AMBIGUITY``, off by default, see its note) can refuse the links
whose alternative assignment is nearly as good, at the price of in-focus recall.
"""

from types import SimpleNamespace

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ptv.errors import InputError
from ptv.track import _link_cy
from ptv.track._fragments import close_gaps, split_at_jumps

__all__ = ["close_gaps", "link", "link_arrays", "split_at_jumps"]

# the velocity estimate's weight of the newest step, a first step's wider search radius and
# the established tracks whose velocities predict a new track's first step: the compiled
# loop's constants (ptv/track/_link_cy.pyx), used by the k-d tree path too
_SMOOTH, _FIRST_STEP, _NEIGHBOURS = _link_cy._SMOOTH, _link_cy._FIRST_STEP, _link_cy._NEIGHBOURS
# The ambiguity rule (off by default; issue 15's crowded vortex).  Measured on
# bench_foreign (benchmarks/bench_switches.py): 73-91 % of the id switches are where two
# trapped tracers run within 2 px of each other (median 1.6-1.7 px, relative speed
# 0.04-0.17 px/frame), nearly all (104 of 107 on the base look) with a position within
# 1.5 px of a second tracer: the detector's one spot between the two, which either
# tracer's track may take.  With AMBIGUITY = M (px^2 of the assignment's cost, d^2 over
# the frames since the track was seen, a first step's over 1.5^2 of that), a link of an
# established track is refused when the best assignment without it costs less than M
# more; every track whose link differs between the two is refused too.  Where more
# tracks than detections are in doubt (two tracks meeting at one spot) the spots are
# left out (each a track of one position; PASS_THROUGH: given to the track the
# assignment chose, which is not moved on by it) and the tracks go on by ``memory``;
# otherwise (a track splitting, two swapping) the tracks end and new ones start.  It
# trades in-focus recall for link precision, not in the favour (M = 1, 540
# frames, recall / link precision off -> on): base 0.982 / 0.991 -> 0.971 / 0.995,
# fluorescence 0.964 / 0.953 -> 0.948 / 0.961, bright16+faint+vign 0.982 / 0.969 ->
# 0.964 / 0.974, enter 0.953 / 0.972 -> 0.948 / 0.977, train-3 0.974 / 0.974 -> 0.965 /
# 0.982, 100x-0.15um 0.974 / 0.980 -> 0.968 / 0.984: the spots left out are within 1 px
# of both tracers, found positions of both.
AMBIGUITY = None
PASS_THROUGH = False
_ENDED = -(2**40)  # a track's last frame once it is ended: never active again


# The per-frame loop is compiled (Cython, ptv/track/_link_cy.pyx, built at install time:
# numba compiled it on a fresh install's first run, 3.6-5.1 s of CPU): with a video's few
# dozen tracers a frame, its cost was the ~20 numpy calls a frame, not the arithmetic (a dense distance matrix in
# numpy gained 1.2x, this 7x).  It does by hand, in the same order of floating-point
# operations, what the k-d tree path below does with cKDTree and numpy, so that both
# give the same ids: brute-force pairs and nearest established tracks (ties, which
# need two exactly equal float distances, go to the lower track id; cKDTree's order of
# exact ties is unspecified).  Python is called back only for what the loop does not do:
# linear_sum_assignment on the ambiguous components, the caller's ``prior`` for new
# tracks, and frames too large for the brute-force search (the k-d tree path).
_BRUTE_MAX = 250_000  # active tracks x features in a frame above which the k-d tree path is used

_NEED_NOTHING, _NEED_ASSIGNMENT, _NEED_PRIOR, _NEED_TREE = (
    _link_cy._NEED_NOTHING, _link_cy._NEED_ASSIGNMENT, _link_cy._NEED_PRIOR, _link_cy._NEED_TREE)


_run = _link_cy.run
_add = _link_cy.add
_components = _link_cy.components


def link_arrays(frames, coords, search_range, *, memory=3, prior=None):
    """Link positions over frames; return a track id per position.

    Parameters
    ----------
    frames : (N,) int ndarray
        Frame number of each position.
    coords : (N, 2) float ndarray
        Positions (x, y) in px.
    search_range : float
        Largest distance (px) between a track's predicted and its observed position.
    memory : int
        Frames a track may be missed and still continue (gap closing).
    prior : callable, optional
        ``prior(xy (k, 2), frame) -> (k, 2)`` expected displacement per frame (px) of a
        feature at ``xy`` in ``frame``; used for tracks seen once.  Default: no motion.

    Returns
    -------
    ids : (N,) int ndarray
        Track ids, 0, 1, 2, ... in order of first appearance.
    """
    frames = np.asarray(frames)
    coords = np.asarray(coords, dtype=float)
    if coords.ndim != 2 or coords.shape[1] != 2 or len(coords) != len(frames):
        raise InputError("coords must be (N, 2) with one frame number per row")
    if not np.all(np.isfinite(coords)):
        raise InputError("positions must be finite to be linked")
    if not search_range > 0:
        raise InputError(f"search_range must be positive, not {search_range!r}")
    if len(frames) == 0:
        return np.empty(0, np.int64)
    order = np.argsort(frames, kind="stable")
    fr = frames[order].astype(np.int64)
    xs = np.ascontiguousarray(coords[order])
    starts = np.r_[0, np.flatnonzero(np.diff(fr)) + 1, len(fr)].astype(np.int64)
    cap = len(fr)  # at most one track per position
    pos, vel = np.empty((cap, 2)), np.zeros((cap, 2))
    last, seen = np.empty(cap, np.int64), np.zeros(cap, np.int64)
    act = np.empty(cap, np.int64)
    state = np.zeros(2, np.int64)  # tracks, active tracks (their ids: act[:state[1]])
    pred, radius, out = np.empty((cap, 2)), np.empty(cap), np.empty(cap, np.int64)
    assigned = np.empty(cap, np.int64)  # track of each position, in frame order
    search_range = float(search_range)
    r2 = search_range**2
    memory = int(memory)
    tracks = SimpleNamespace(pos=pos, vel=vel, last=last, seen=seen)
    doubtful = AMBIGUITY is not None
    if doubtful and prior is None:
        # new tracks are added in Python, where the detections in doubt are left out
        prior = lambda xy, frame: np.zeros_like(xy)  # noqa: E731
    muted = []  # the detections of the current frame in doubt (rows of the frame)
    fi, resume = 0, 0
    while True:
        fi, need, rows, cols, cost = _run(
            fi, resume, fr, starts, xs, memory, search_range, r2, prior is not None, _BRUTE_MAX,
            pos, vel, last, seen, act, state, pred, radius, out, assigned)
        resume = 0
        s, e = starts[fi], starts[fi + 1] if fi + 1 < len(starts) else len(fr)
        if need == _NEED_NOTHING:
            break
        if need in (_NEED_TREE, _NEED_ASSIGNMENT):
            refused = [] if doubtful else None
            muted = [] if doubtful else None
            est = seen[act[: state[1]]] >= 2 if doubtful else None
            if need == _NEED_TREE:
                out[: state[1]] = _tree_frame(tracks, act[: state[1]], fr[s], xs[s:e], search_range, r2, refused,
                                              muted, est)
            else:
                _solve_compiled(rows, cols, cost, state[1], e - s, r2, out, refused, est, muted)
            if refused:
                last[act[np.asarray(refused, np.int64)]] = _ENDED
            resume = 1
        elif need == _NEED_PRIOR:
            new = assigned[s:e] < 0
            start = np.asarray(prior(xs[s:e][new], int(fr[s])), dtype=float).reshape(-1, 2)
            _add(fr[s], xs, s, e, np.array(start, order="C"), pos, vel, last, seen, assigned, act, state)
            if muted:
                # a detection in doubt that no track kept starts no track: its own, of one
                # position, ended at once
                for j, a_slot in muted:
                    if new[j]:
                        last[assigned[s + j]] = _ENDED
                        if PASS_THROUGH and a_slot >= 0:
                            assigned[s + j] = act[a_slot]
            muted = []
            fi += 1
    ids = np.empty(len(frames), np.int64)
    ids[order] = assigned
    # renumber in order of first appearance
    _, first = np.unique(ids, return_index=True)
    rank = np.empty(state[0], np.int64)
    rank[ids[np.sort(first)]] = np.arange(len(first))
    return rank[ids]


def _solve_compiled(rows, cols, cost, n, m, r2, out, refused=None, established=None, muted=None):
    """_solve_components with the components and their matrices built by the compiled loop."""
    mats, off, na, nb, ur, uc, a_off, b_off = _components(rows, cols, cost, n, m, r2)
    for c in range(len(na)):
        a, b = int(na[c]), int(nb[c])
        big = mats[off[c]: off[c + 1]].reshape(a + b, a + b)
        ii, jj = linear_sum_assignment(big)
        pair = (ii < a) & (jj < b)
        ii, jj = ii[pair], jj[pair]
        # a candidate (cost <= r2), not the placeholder 1e18 of "no pair"
        real = big[ii, jj] < 1e18
        ii, jj = ii[real], jj[real]
        if AMBIGUITY is not None and len(ii):
            est = None if established is None else established[ur[a_off[c]: a_off[c] + a]]
            sure, doubt, dcols = _unambiguous(big, a, ii, jj, AMBIGUITY, est)
            if refused is not None:
                refused.extend(int(ur[a_off[c] + k]) for k in doubt)
            if muted is not None:
                muted.extend((int(uc[b_off[c] + v]), int(ur[a_off[c] + k]) if 0 <= k < a else -1) for v, k in dcols)
            ii, jj = ii[sure], jj[sure]
        out[ur[a_off[c] + ii]] = uc[b_off[c] + jj]


def _unambiguous(big, a, ii, jj, margin, est=None):
    """Which links (ii, jj) of the assignment of ``big`` to keep, and the rows in doubt.

    ``big`` is a component's [[C, D], [D', 0]] matrix (its first rows the tracks); a link
    of an established track (``est``, a bool per track row; None: all) is ambiguous
    when the best assignment without it costs less than ``margin`` more; every
    established track whose link differs between the two assignments (both tracers of
    a crossing, or the two tracks that meet at one detection) is then in doubt, and
    none of the links of those is kept.  New tracks (seen once) keep their choice in the
    alternative: their first step is a guess, no evidence against an established track.
    """
    r, c = linear_sum_assignment(big)
    best = float(big[r, c].sum())
    col = dict(zip(r.tolist(), c.tolist()))
    fixed = big.copy()
    if est is not None:
        for i in np.flatnonzero(~est).tolist():
            keep = col[i]
            fixed[i, :] = 1e18
            fixed[i, keep] = big[i, keep]
    doubt, ended, cols = set(), set(), set()
    b = len(big) - a
    for i, j in zip(ii.tolist(), jj.tolist()):
        if est is not None and not est[i]:
            continue
        alt = fixed.copy()
        alt[i, j] = 1e18
        ra, ca = linear_sum_assignment(alt)
        if float(alt[ra, ca].sum()) - best < margin:
            alt_col = dict(zip(ra.tolist(), ca.tolist()))
            rows = {i, *(k for k, v in alt_col.items() if k < a and col.get(k) != v and (est is None or est[k]))}
            feats = {v for k in rows for v in (col[k], alt_col[k]) if v < b}
            doubt |= rows
            if len(rows) > len(feats):
                # tracks meeting at a detection: it is left out (or passed through by the
                # track the assignment gave it to), they go on
                owner = {v: k for k, v in col.items()}
                cols |= {(v, owner.get(v, -1)) for v in feats}
            else:
                ended |= rows  # a track splitting or two swapping: they end, new tracks start
    keep = np.array([i not in doubt for i in ii.tolist()], bool)
    return keep, ended, cols


def _tree_frame(tracks, active, t, xy, search_range, r2, refused=None, muted=None, est=None):
    """A large frame's assignment with k-d trees: the row of ``xy`` of each active track, or -1."""
    gap = (t - tracks.last[active]).astype(float)
    vel = tracks.vel[active].copy()
    once = tracks.seen[active] == 1
    if once.any():
        vel[once] = _local_flow(tracks, active, once, vel[once], search_range)
    pred = tracks.pos[active] + gap[:, None] * vel
    radius = search_range * np.sqrt(gap) * np.where(once, _FIRST_STEP, 1.0)
    return _assign(pred, radius, xy, r2, refused, muted, est)


def _local_flow(tracks, active, once, fallback, search_range):
    """Velocity of new tracks from the established tracks around them (the local flow).

    Inverse-distance mean over up to _NEIGHBOURS tracks seen at least twice within
    10 search ranges; where there are none, ``fallback`` (the prior) stays.
    """
    established = active[tracks.seen[active] >= 2]
    if len(established) == 0:
        return fallback
    tree = cKDTree(tracks.pos[established])
    k = min(_NEIGHBOURS, len(established))
    dist, idx = tree.query(tracks.pos[active[once]], k=k, distance_upper_bound=10 * search_range)
    dist, idx = dist.reshape(len(idx), k), idx.reshape(len(idx), k)
    ok = np.isfinite(dist)
    w = np.where(ok, 1.0 / (dist + search_range), 0.0)
    safe = np.where(ok, idx, 0)
    v = tracks.vel[established[safe]]
    total = w.sum(axis=1)
    local = (w[..., None] * v).sum(axis=1) / np.maximum(total, 1e-300)[:, None]
    return np.where((total > 0)[:, None], local, fallback)


def _assign(pred, radius, xy, r2, refused=None, muted=None, est=None):
    """For each predicted position, the row of xy it links to, or -1."""
    n, m = len(pred), len(xy)
    tree = cKDTree(xy)
    neighbours = tree.query_ball_point(pred, radius)
    counts = np.fromiter((len(c) for c in neighbours), np.int64, n)
    out = np.full(n, -1, np.int64)
    if counts.sum() == 0:
        return out
    rows = np.repeat(np.arange(n), counts)
    cols = np.fromiter((j for c in neighbours for j in c), np.int64, counts.sum())
    # unambiguous pairs: a track with one candidate that no other track wants
    col_counts = np.bincount(cols, minlength=m)
    simple = (counts[rows] == 1) & (col_counts[cols] == 1)
    out[rows[simple]] = cols[simple]
    rest = ~simple
    if not rest.any():
        return out
    rows, cols = rows[rest], cols[rest]
    cost = np.sum((pred[rows] - xy[cols]) ** 2, axis=1) / (radius[rows] ** 2) * r2
    _solve_components(rows, cols, cost, n, m, r2, out, refused, muted, est)
    return out


def _solve_components(rows, cols, cost, n, m, r2, out, refused=None, muted=None, est=None):
    """Link the ambiguous pairs (``rows`` of n tracks, ``cols`` of m features) into ``out``.

    Each connected component is solved exactly with linear_sum_assignment.
    """
    graph = coo_matrix((np.ones(len(rows)), (rows, n + cols)), shape=(n + m, n + m))
    _, label = connected_components(graph, directed=False)
    comp = label[rows]
    order = np.argsort(comp, kind="stable")
    splits = np.flatnonzero(np.diff(comp[order])) + 1
    for part in np.split(order, splits):
        r, c, w = rows[part], cols[part], cost[part]
        ur, ri = np.unique(r, return_inverse=True)
        uc, ci = np.unique(c, return_inverse=True)
        a, b = len(ur), len(uc)
        # [[C, D], [D', 0]]: C pair costs (inf where not a candidate), D "not linked"
        big = np.full((a + b, b + a), np.inf)
        big[ri, ci] = w
        big[:a, b:] = np.where(np.eye(a, dtype=bool), r2, np.inf)
        big[a:, :b] = np.where(np.eye(b, dtype=bool), r2, np.inf)
        big[a:, b:] = 0.0
        finite = np.where(np.isfinite(big), big, 1e18)
        ii, jj = linear_sum_assignment(finite)
        pair = (ii < a) & (jj < b)
        ii, jj = ii[pair], jj[pair]
        real = np.isfinite(big[ii, jj])
        ii, jj = ii[real], jj[real]
        if AMBIGUITY is not None and len(ii):
            sure, doubt, dcols = _unambiguous(finite, a, ii, jj, AMBIGUITY, None if est is None else est[ur])
            if refused is not None:
                refused.extend(int(ur[k]) for k in doubt)
            if muted is not None:
                muted.extend((int(uc[v]), int(ur[k]) if 0 <= k < a else -1) for v, k in dcols)
            ii, jj = ii[sure], jj[sure]
        out[ur[ii]] = uc[jj]


def link(features, search_range, *, memory=3, prior=None, pos_columns=("x", "y"), t_column="frame"):
    """Link features into trajectories: a copy of ``features`` with a ``particle`` column.

    Parameters
    ----------
    features : DataFrame
        At least ``frame, x, y`` (px), e.g. from :func:`ptv.detect.locate_many`.
    search_range : float
        Largest distance (px) between predicted and observed positions.
    memory : int
        Frames a tracer may be missed (out of focus, overlapping) and still continue.
    prior : callable or (dx, dy), optional
        Expected displacement per frame (px) for a track's first step: a callable
        ``prior(xy (k, 2), frame) -> (k, 2)`` or a constant.  Use the velocity of the
        nearest cell to link in the co-moving frame.
    pos_columns, t_column : column names

    Returns
    -------
    DataFrame
        ``features`` (same index) with ``particle`` (int).
    """
    missing = [c for c in (*pos_columns, t_column) if c not in features.columns]
    if missing:
        raise InputError(f"features lack column {missing[0]!r}")
    if prior is not None and not callable(prior):
        step = np.asarray(prior, dtype=float).reshape(2)
        prior = lambda xy, frame: np.broadcast_to(step, xy.shape)  # noqa: E731
    # a shallow copy (copy-on-write: the columns are shared until one is written),
    # not a second copy of a long video's features
    out = features.copy(deep=False)
    if len(out) == 0:
        out["particle"] = pd.Series(dtype=np.int64)
        return out
    out["particle"] = link_arrays(
        out[t_column].to_numpy(), out[list(pos_columns)].to_numpy(float), search_range,
        memory=memory, prior=prior,
    )
    return out
