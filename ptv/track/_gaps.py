"""Gap closing in a steady flow: track fragments joined along the flow that carries them.

Tracers trapped between the two cells of a pair move on closed loops that are steady
in the pair's co-moving frame, and they are lost for a few to a hundred frames next
to the cells' rims, out of focus or under flicker, so their tracks come in fragments
of a fifth of a turn or less.  A straight-line extrapolation across such a gap misses
a curved loop, and a fixed distance gate does not know how far the prediction can be
trusted.  Here the fragments themselves are the flow: each fragment's end is carried
forward (and each start backward) through the velocity field of the *other*
fragments' samples, the prediction's uncertainty is measured on the fragments
themselves (the same prediction made inside each fragment and compared with where it
went), and the joins are chosen one to one at the least total cost in units of that
uncertainty (``scipy.optimize.linear_sum_assignment``).

Written by hand because no library links fragments through an empirical velocity
field (trackpy's ``link`` predictors act frame by frame during linking, not across
gaps after it; its ``memory`` continues a track only at a fixed search radius).
"""

import numpy as np
import pandas as pd
from scipy.optimize import linear_sum_assignment

from ptv.errors import InputError

__all__ = ["close_gaps_in_flow"]

_NO_ROW = -1


def _segment_velocities(frames, pos, starts, stops, half=3):
    """Per-sample velocity (units per frame): least-squares slope over +-``half`` samples."""
    vel = np.full_like(pos, np.nan)
    for a, b in zip(starts, stops):
        n = b - a
        if n < 2:
            continue
        f, p = frames[a:b].astype(float), pos[a:b]
        for i in range(n):
            lo, hi = max(0, i - half), min(n, i + half + 1)
            if hi - lo < 3:  # a two-point segment: its chord
                lo, hi = 0, n
            ff = f[lo:hi] - f[lo:hi].mean()
            den = float(np.sum(ff * ff))
            if den > 0:
                vel[a + i] = ff @ (p[lo:hi] - p[lo:hi].mean(axis=0)) / den
    return vel


class _Field:
    """The fragments' samples as a velocity field on a grid: Gaussian-weighted means of
    the samples' velocities (sigma ``radius / 2``), read by bilinear interpolation.

    A point is on the field where the samples near it weigh at least as much as three
    samples at the kernel's centre would; elsewhere ``__call__`` says it is off.
    """

    def __init__(self, pos, vel, radius, lo=None, hi=None):
        from scipy import ndimage

        ok = np.all(np.isfinite(vel), axis=1) & np.all(np.isfinite(pos), axis=1)
        pos, vel = pos[ok], vel[ok]
        self.h = 0.25 * float(radius)  # grid spacing: a quarter of the radius
        pad = 2.0 * radius
        if lo is None:
            lo = pos.min(axis=0) if len(pos) else np.zeros(2)
            hi = pos.max(axis=0) if len(pos) else np.zeros(2)
        self.lo = np.asarray(lo, float) - pad
        shape = tuple(int(v) for v in np.ceil((np.asarray(hi, float) + pad - self.lo) / self.h) + 1)
        self.shape = shape
        w = np.zeros(shape)
        wv = np.zeros((2,) + shape)
        if len(pos):
            g = (pos - self.lo) / self.h
            i0 = np.floor(g).astype(int)
            fr = g - i0
            for dx in (0, 1):  # bilinear deposit
                for dy in (0, 1):
                    wt = (fr[:, 0] if dx else 1 - fr[:, 0]) * (fr[:, 1] if dy else 1 - fr[:, 1])
                    ix, iy = np.clip(i0[:, 0] + dx, 0, shape[0] - 1), np.clip(i0[:, 1] + dy, 0, shape[1] - 1)
                    np.add.at(w, (ix, iy), wt)
                    np.add.at(wv[0], (ix, iy), wt * vel[:, 0])
                    np.add.at(wv[1], (ix, iy), wt * vel[:, 1])
        sig = 0.5 * radius / self.h
        # the filter's peak weight, for the "three samples" threshold
        unit = np.zeros((int(8 * sig) + 1,) * 2)
        unit[unit.shape[0] // 2, unit.shape[1] // 2] = 1.0
        peak = float(ndimage.gaussian_filter(unit, sig, mode="constant").max())
        self.w = ndimage.gaussian_filter(w, sig, mode="constant")
        self.v = np.stack([ndimage.gaussian_filter(c, sig, mode="constant") for c in wv]) / np.maximum(self.w, 1e-300)
        self.on = self.w >= 3.0 * peak

    def __call__(self, q):
        from scipy import ndimage

        g = ((q - self.lo) / self.h).T
        v = np.stack([ndimage.map_coordinates(c, g, order=1, mode="nearest") for c in self.v], axis=1)
        on = ndimage.map_coordinates(self.on.astype(float), g, order=1, mode="constant", cval=0.0) > 0.5
        return np.where(on[:, None], v, 0.0), on


def _carry(field, q0, v0, n_steps, direction):
    """Positions (n_steps + 1, m, 2) of points carried by the field one frame at a time
    (midpoint rule), ``direction`` +1 forward and -1 backward in time; off the field a
    point keeps its own velocity ``v0`` (its fragment's at that end)."""
    path = np.empty((n_steps + 1,) + q0.shape)
    path[0] = q = q0
    for k in range(1, n_steps + 1):
        v1, ok1 = field(q)
        v1 = np.where(ok1[:, None], v1, v0)
        mid = q + 0.5 * direction * v1
        v2, ok2 = field(mid)
        v2 = np.where(ok2[:, None], v2, v0)
        q = q + direction * v2
        path[k] = q
    return path


def _calibrate(frames, pos, vel, seg, starts, stops, horizon, radius, lo, hi, n_folds=4, n_max=1500,
               rng_seed=0):
    """Prediction variance per coordinate against the horizon, measured on the fragments.

    Samples inside the fragments of one fold (fragment index modulo ``n_folds``) are
    carried up to ``horizon`` frames through the field of the other folds' fragments,
    as an end is carried across a gap through the field of the other fragments, and
    compared with where their tracer was ``k`` frames later.  ``s0^2 + q k + b^2 k^2``
    is fitted (non-negative, in relative terms) to the mean squared miss per
    coordinate at the horizons with 20 or more comparisons, and extrapolated beyond.
    Returns the coefficients (None with too little to measure), the sums of squares
    and the counts per horizon.
    """
    from scipy.optimize import nnls

    rng = np.random.default_rng(rng_seed)
    sq = np.zeros(horizon + 1)
    cnt = np.zeros(horizon + 1)
    # rows are sorted by fragment, then frame: one sorted key finds "fragment s at frame f"
    span = int(frames.max() - frames.min()) + horizon + 2
    key = seg.astype(np.int64) * span + (frames - frames.min())
    steps = np.arange(1, horizon + 1)
    fold = seg % n_folds
    for f in range(n_folds):
        inside = (fold == f) & np.all(np.isfinite(vel), axis=1)
        inside[stops - 1] = False  # nothing follows a fragment's last sample
        cand = np.flatnonzero(inside)
        if len(cand) == 0 or np.all(fold == f):
            continue
        if len(cand) > n_max // n_folds:
            cand = np.sort(rng.choice(cand, n_max // n_folds, replace=False))
        field = _Field(pos[fold != f], vel[fold != f], radius, lo, hi)
        path = _carry(field, pos[cand], vel[cand], horizon, +1)  # (horizon + 1, m, 2)
        want = key[cand][:, None] + steps[None, :]  # (m, horizon)
        at = np.clip(np.searchsorted(key, want), 0, len(key) - 1)
        found = key[at] == want
        miss = np.sum((np.transpose(path[1:], (1, 0, 2)) - pos[at]) ** 2, axis=2)  # (m, horizon)
        sq[1:] += 0.5 * np.sum(np.where(found, miss, 0.0), axis=0)
        cnt[1:] += np.sum(found, axis=0)
    k = np.arange(horizon + 1, dtype=float)
    use = cnt >= 20
    if use.sum() < 3:
        return None, sq, cnt
    msq = sq[use] / cnt[use]
    a = np.stack([np.ones(use.sum()), k[use], k[use] ** 2], axis=1)
    wt = np.sqrt(cnt[use]) / msq  # relative misfit, each horizon by its counts
    coef, _ = nnls(a * wt[:, None], msq * wt)
    return coef, sq, cnt


def _end_excess_variance(frames, pos, starts, stops, n_fit=8):
    """Extra variance per coordinate of a fragment's first and last positions.

    A tracer is lost where it fades, merges with a neighbour or nears a cell's rim, so
    the last positions of a fragment (and the first of the next) are worse than the
    ones inside it. Measured as the mean squared miss of each end predicted from the
    ``n_fit`` samples next to it (a quadratic in the frame), less the same miss of a
    sample inside the fragment, half of it per coordinate (0 when not worse).
    """
    def miss(f, p, fit, at):
        ff = f[fit] - f[at]
        coef = np.polyfit(ff, p[fit], 2)
        return float(np.sum((coef[-1] - p[at]) ** 2))

    ends, inner = [], []
    for a, b in zip(starts, stops):
        n = b - a
        if n < 2 * n_fit + 3:
            continue
        f, p = frames[a:b].astype(float), pos[a:b]
        ends.append(miss(f, p, slice(n - 1 - n_fit, n - 1), n - 1))
        ends.append(miss(f, p, slice(1, 1 + n_fit), 0))
        m = n // 2
        inner.append(miss(f, p, slice(m - n_fit, m), m))
        inner.append(miss(f, p, slice(m + 1, m + 1 + n_fit), m))
    if len(ends) < 6:
        return 0.0
    return max(0.0, 0.5 * (float(np.mean(ends)) - float(np.mean(inner))))


def close_gaps_in_flow(tracks, *, max_gap, x="x", y="y", frame="frame", id="particle", radius=0.5,
                       gate=3.0, max_sigma=0.3, ambiguity=2.0, sigma_floor=0.0, min_length=5, calibration=None):
    """Join track fragments across gaps along the steady flow the fragments show.

    For tracks in a frame where the flow is steady, e.g. tracers trapped between the
    two cells of a pair in the pair's co-moving frame. Each fragment's last position
    is carried forward through the velocity field of the other fragments' samples,
    and each fragment's first position backward, to the middle of a gap of up to
    ``max_gap`` missed frames; two fragments are joined when the two predictions meet
    within ``gate`` standard errors of the prediction, the pairs chosen one to one at
    the least total cost (squared miss distance over its variance) by
    ``scipy.optimize.linear_sum_assignment``.

    Parameters
    ----------
    tracks : DataFrame
        Linked positions with columns ``id``, ``frame`` (integers), ``x``, ``y`` (any
        length unit, the same as ``radius``, ``max_sigma`` and ``sigma_floor``); NaN
        positions are ignored.
    max_gap : int
        Most frames missed between two fragments (>= 0).
    x, y, frame, id : str
        Column names.
    radius : float
        Neighbourhood of the velocity field: the samples within ``radius`` of a point
        give its velocity (Gaussian weights, sigma ``radius / 2``). About the spacing
        of neighbouring loops; off the field a point keeps its fragment's velocity.
    gate : float
        Largest miss distance in standard errors (2-D: ``gate**2`` is the chi-square
        bound; 3: 98.9 % of true continuations pass).
    max_sigma : float
        Largest prediction standard error (per coordinate) a join may rest on: gaps
        whose prediction is less certain are not closed, since beyond about half the
        spacing of neighbouring loops the prediction cannot tell them apart.
    ambiguity : float
        A join is refused when the best set of joins without it costs less than
        ``ambiguity`` more (a likelihood ratio of ``exp(ambiguity / 2)``, 2: e): a
        broken track costs an orbit, a wrong join makes a false one.
    sigma_floor : float
        Smallest standard error per coordinate (e.g. the localization noise).
    min_length : int
        Fragments of fewer samples are neither joined nor part of the field: they are
        mostly where two tracers' images overlap (a linker, or a cut at a jump, then
        leaves pieces of a few frames that alternate between them), their positions
        belong to either and they carry no velocity.
    calibration : array_like, optional
        ``(s0^2, q, b^2)`` of the prediction's variance ``s0^2 + q k + b^2 k^2`` at
        ``k`` frames; None: measured on the fragments (see Notes).

    Returns
    -------
    DataFrame
        A copy of ``tracks`` (same index and row order) with ``id`` replaced by the id
        of each chain's first fragment and a column ``n_fragments``. ``attrs["gaps"]``
        holds the calibration (``variance_coef``, ``end_variance``) and the joins made
        (``joins``: end id, start id, frames missed, cost).

    Notes
    -----
    The prediction's uncertainty is measured, not assumed: samples inside the
    fragments are carried k frames forward through the field (their own fragment left
    out, as across a real gap) and compared with where their tracer was, for every k
    up to ``max_gap``; the mean squared miss per coordinate is fitted by ``s0^2 + q k +
    b^2 k^2`` (noise of the two positions, diffusion-like spread, a velocity error)
    and extrapolated past the fragments' lengths. The ends of fragments, where
    tracers are lost, add the excess variance measured by :func:`_end_excess_variance`.
    A join across a gap of g frames, ends carried ``floor(g / 2)`` and
    ``g - floor(g / 2)`` frames, has the sum of the two variances.
    """
    missing = [c for c in (x, y, frame, id) if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lack column {missing[0]!r}")
    if not (int(max_gap) == max_gap and max_gap >= 0):
        raise InputError(f"max_gap must be a non-negative integer, not {max_gap!r}")
    for name, value in (("radius", radius), ("gate", gate), ("max_sigma", max_sigma)):
        if not (np.isfinite(value) and value > 0):
            raise InputError(f"{name} must be positive, not {value!r}")
    max_gap = int(max_gap)
    out = tracks.copy()
    out.attrs["gaps"] = {"variance_coef": None, "end_variance": None, "joins": []}
    if len(out) == 0:
        out["n_fragments"] = pd.Series(dtype=np.int64)
        return out
    clean = out[[id, frame, x, y]].dropna(subset=[x, y])
    clean = clean[clean.groupby(id)[frame].transform("size").to_numpy() >= max(int(min_length), 1)]
    clean = clean.sort_values([id, frame], kind="stable")
    if len(clean) == 0:
        out["n_fragments"] = np.ones(len(out), np.int64)
        return out
    ids = clean[id].to_numpy()
    frames = clean[frame].to_numpy(np.int64)
    pos = clean[[x, y]].to_numpy(float)
    uid, starts = np.unique(ids, return_index=True)
    order = np.argsort(starts)
    uid, starts = uid[order], starts[order]
    stops = np.r_[starts[1:], len(ids)]
    seg = np.repeat(np.arange(len(uid)), stops - starts)
    vel = _segment_velocities(frames, pos, starts, stops)
    lo, hi = pos.min(axis=0), pos.max(axis=0)
    field = _Field(pos, vel, radius, lo, hi)

    if calibration is None:
        coef, _, _ = _calibrate(frames, pos, vel, seg, starts, stops, max(max_gap, 1), radius, lo, hi)
    else:
        coef = np.asarray(calibration, float)
    n = len(uid)
    joins = []
    if coef is not None and n >= 2:
        k = np.arange(max_gap + 2, dtype=float)
        end_var = _end_excess_variance(frames, pos, starts, stops)
        var = np.maximum(coef[0] + coef[1] * k + coef[2] * k**2, sigma_floor**2) + end_var
        out.attrs["gaps"]["variance_coef"] = [float(c) for c in coef]
        out.attrs["gaps"]["end_variance"] = end_var
        first, last = frames[starts], frames[stops - 1]
        gap = first[None, :] - last[:, None]  # frames from end of i to start of j (1: adjacent)
        half_i = gap // 2
        half_j = gap - half_i
        sig_ok = (gap >= 1) & (gap <= max_gap + 1)
        sig_ok &= np.sqrt(var[np.clip(half_i, 0, max_gap + 1)] + var[np.clip(half_j, 0, max_gap + 1)]) \
            <= max_sigma * np.sqrt(2)
        ii, jj = np.nonzero(sig_ok)
        if len(ii):
            steps = int(max(half_i[ii, jj].max(), half_j[ii, jj].max()))
            ends, begs = np.unique(ii), np.unique(jj)
            v_end = _end_velocity(vel, starts, stops, ends, last=True)
            v_beg = _end_velocity(vel, starts, stops, begs, last=False)
            fwd = _carry(field, pos[stops[ends] - 1], v_end, steps, +1)
            bwd = _carry(field, pos[starts[begs]], v_beg, steps, -1)
            ei = np.searchsorted(ends, ii)
            bj = np.searchsorted(begs, jj)
            pi = fwd[half_i[ii, jj], ei]
            pj = bwd[half_j[ii, jj], bj]
            v_ij = var[half_i[ii, jj]] + var[half_j[ii, jj]]
            chi2 = np.sum((pi - pj) ** 2, axis=1) / v_ij
            keep = chi2 <= gate**2
            # the cost is -2 log of the join's likelihood relative to an adjacent frame's
            # (chi2 + 2 log(v / v_1), a 2-D Gaussian): a long gap, whose prediction is
            # vague, must meet more closely than a short one to win over it
            cost = chi2 + 2.0 * np.log(v_ij / (var[0] + var[1]))
            ii, jj, cost = ii[keep], jj[keep], cost[keep]
            joins = _assign(ii, jj, cost, gate**2, ambiguity)
            out.attrs["gaps"]["joins"] = [(uid[i], uid[j], int(gap[i, j] - 1), float(c)) for i, j, c in joins]
    nxt = {i: j for i, j, _ in joins}
    heads = set(range(n)) - set(nxt.values())
    mapping = {}
    for h in heads:
        k = h
        while True:
            mapping[uid[k]] = uid[h]
            if k not in nxt:
                break
            k = nxt[k]
    col = out[id]
    new = col.map(lambda v: mapping.get(v, v)).astype(col.dtype) if joins else col
    out[id] = new
    counts = pd.Series(col.to_numpy()).groupby(new.to_numpy()).nunique()
    out["n_fragments"] = new.map(counts).fillna(1).astype(np.int64)
    return out


def _end_velocity(vel, starts, stops, segs, *, last):
    """Velocity of each fragment ``segs`` at its last (or first) sample; 0 where unknown."""
    rows = (stops[segs] - 1) if last else starts[segs]
    v = vel[rows]
    return np.where(np.isfinite(v), v, 0.0)


def _assign(ii, jj, cost, no_join, ambiguity):
    """One-to-one joins (end i -> start j) at least total cost; a join costs ``cost``,
    leaving an end or a start unjoined ``no_join / 2`` each, so that a lone candidate is
    taken when ``cost <= no_join``.

    A join is kept only when the best assignment without it costs at least
    ``ambiguity`` more (a likelihood ratio of ``exp(ambiguity / 2)`` between the two
    hypotheses): two tracers that meet where one of them was lost (where a linker
    swaps them) are left apart unless the flow tells them apart.
    """
    if len(ii) == 0:
        return []
    ends, ei = np.unique(ii, return_inverse=True)
    begs, bj = np.unique(jj, return_inverse=True)
    ne, nb = len(ends), len(begs)
    big = no_join * 10.0 + 1e6
    m = np.full((ne + nb, nb + ne), big)
    m[ei, bj] = cost
    m[np.arange(ne), nb + np.arange(ne)] = 0.5 * no_join  # end left unjoined
    m[ne + np.arange(nb), np.arange(nb)] = 0.5 * no_join  # start left unjoined
    m[ne:, nb:] = 0.0

    def solve(mat):
        r, c = linear_sum_assignment(mat)
        return r, c, float(mat[r, c].sum())

    r, c, best = solve(m)
    out = []
    for a, b in zip(r, c):
        if not (a < ne and b < nb and m[a, b] < big):
            continue
        alt = m.copy()
        alt[a, b] = big
        if solve(alt)[2] - best < ambiguity:
            continue
        out.append((int(ends[a]), int(begs[b]), float(m[a, b])))
    return out
