"""What a scene's tracks give: the single-cell and pair analyses, and the summary period.

The same code serves ``ptv analyze`` (``ptv.pipeline.analyze_video`` calls it on the
co-moving tracks), notebooks, ``ptv batch`` and ``ptv compare``.  Table wrappers over
the fits of :mod:`ptv.analysis` (sigmoids, orbits, reversal region, flow map); lengths
in um, times in s, velocities in mm/s.
"""

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from ._derivative import derivative_noise_gain
from ._fitting import FitResult

__all__ = ["PeriodSummary", "pair_analysis", "single_cell_analysis", "summary_period", "train_analysis"]

_UM_PER_S_TO_MM_S = 1e-3
_MIN_SIGMOID_POINTS = 15  # frames: four parameters and their errors need a margin
_MAX_GAP_FRAMES = 90  # see pair_analysis
# The fastest orbit a pair's vortex can have, as a multiple of the cells' speed: a tracer
# on Eq. 1's loop (semi-axes 3 um and d_RBC / 2) running at twice v_RBC.  In the cells'
# frame the walls move at v_RBC and the flow between the cells is driven by them; the
# paper's tracers run at 0.11-0.17 v_RBC (its Fig. 4, measured and simulated) and ptv.bim's
# rigid pairs at 0.21: the bound is 12-18x below their speeds.  Inner loops are smaller
# but slower (a vortex's centre turns at a finite rate), so no loop of the vortex is
# faster.  What is faster is not an orbit of the pair: H.264's skipped blocks make
# tracers' images jump back and forth, and 11-17 frames of such jitter fit "half a turn"
# of 2 ms (bench_robustness h264-crf23: eight of them outvoted two orbits seen over two
# whole turns at 30.0 ms, and the period came out at 2.0 ms).
_MAX_ORBIT_SPEED = 2.0


def single_cell_analysis(tracks, cell_summary, *, fps, um_per_px, channel_width_um=12.0):
    """Sigmoid fits, flow map and (behind a slipper) reversal region of co-moving tracks.

    Parameters
    ----------
    tracks : DataFrame
        Co-moving tracks (``ptv.track.comoving`` output): ``particle, t_s, x_rel_um,
        y_rel_um, vx_rel_mm_s, vy_rel_mm_s`` and, for the slipper's noise level, ``ep``
        (px). Only the columns and rows read are copied.
    cell_summary : list of dict
        The scene's cells, each with a ``shape`` ("slipper" adds the reversal region).
    fps : float
        Frame rate (frames/s).
    um_per_px : float
        Pixel size (um/px).
    channel_width_um : float
        The channel's width (um): the slipper's wake, where its rear vortex lies, is
        looked for up to 1.5 widths behind the cell's centre.

    Returns
    -------
    dict
        ``sigmoid`` (the :func:`ptv.analysis.sigmoid_fits` table, transitions sharper
        than one frame refused), ``sigmoid_fits`` (the 20 largest, as SigmoidFit by
        particle), ``sigmoid_summary`` (``n_candidates, n_fitted, n_turning,
        median_amplitude_mm_s``), ``flow_map`` (``ptv.analysis.bin_flow``, 40 x 12 bins
        over the 1-99 % span), ``reversal`` and ``reversal_summary`` (slipper only);
        keys whose analysis had nothing to work on are absent.
    """
    from ._flowfield import bin_flow
    from ._reversal import reversal_region
    from ._sigmoid import SigmoidFit

    out = {}
    # the co-moving rows (``rel``) as a mask; each step copies out only the columns and
    # rows it reads (a long video's tracks are not copied whole)
    rel = (tracks["x_rel_um"].notna() & tracks["vx_rel_mm_s"].notna()).to_numpy()
    if not rel.any():
        return out
    # Every co-moving track long enough for a four-parameter fit is a candidate: the
    # tracers of Fig. 2b pass the cell on a hairpin (approach along a wall, turn, leave
    # towards the axis: v_r,x changes sign) or beside it.  A transition sharper than one
    # frame is a jump (a linking error or a track's edge), not a resolved flow: refused.
    _, track_of, counts = np.unique(tracks["particle"].to_numpy()[rel], return_inverse=True, return_counts=True)
    candidates = rel.copy()
    candidates[rel] = counts[track_of] >= _MIN_SIGMOID_POINTS
    del track_of, counts
    if candidates.any():
        table = _sigmoid_table(tracks, candidates)
        sharp = table["success"] & (table["width_s"] < 1.0 / fps)
        table.loc[sharp, "success"] = False
        table.loc[sharp, "reason"] = "transition sharper than one frame (a jump, not a resolved flow)"
        out["sigmoid"] = table
        ok = table[table["success"]]
        end = ok["offset_mm_s"] + ok["amplitude_mm_s"]
        turning = ok[np.sign(ok["offset_mm_s"]) != np.sign(end)]
        # the fitted curves, for the figure, from the table (no second fit): largest first
        shown = ok.reindex(ok["amplitude_mm_s"].abs().sort_values(ascending=False).index).head(20)
        out["sigmoid_fits"] = {
            r.particle: SigmoidFit(success=True, offset=r.offset_mm_s, amplitude=r.amplitude_mm_s,
                                   centre=r.centre_s, width=r.width_s)
            for r in shown.itertuples()}
        out["sigmoid_summary"] = {
            "n_candidates": int(table["particle"].nunique()),
            "n_fitted": int(len(ok)),
            "n_turning": int(len(turning)),
            "median_amplitude_mm_s": float(ok["amplitude_mm_s"].abs().median()) if len(ok) else None,
        }
    del candidates
    xr, yr = tracks["x_rel_um"].to_numpy()[rel], tracks["y_rel_um"].to_numpy()[rel]
    span = (np.nanpercentile(xr, 1), np.nanpercentile(xr, 99)), (np.nanpercentile(yr, 1), np.nanpercentile(yr, 99))
    if np.all(np.isfinite(span)) and span[0][1] > span[0][0] and span[1][1] > span[1][0]:
        out["flow_map"] = bin_flow(xr, yr, tracks["vx_rel_mm_s"].to_numpy()[rel],
                                   tracks["vy_rel_mm_s"].to_numpy()[rel], bins=(40, 12), range=span)
    del xr, yr
    if any(c.get("shape") == "slipper" for c in cell_summary):
        cols = [c for c in ("particle", "t_s", "x_rel_um", "y_rel_um", "vx_rel_mm_s", "ep") if c in tracks]
        rel = tracks[cols][rel]
        # a reversal must stand out of the velocity noise: 3 x (position noise / dt x the
        # noise gain of the smoothing derivative used by ptv.track.comoving)
        noise = _velocity_noise_mm_s(rel, fps, um_per_px)
        # The rear vortex is a recirculation: its tracers loop, reversing at least twice
        # (a single hairpin is as often a linking error or noise at vx ~ 0); and it lies
        # in the wake: in a duct a cell's disturbance decays over about the half-width,
        # so beyond a width behind its tail (a slipper's half length is 4-5 um: 1.5
        # widths from its centre) the co-moving flow is the undisturbed profile, where
        # no streamline reverses.  Without both, a 600-frame ptv.synth slipper gave a
        # region from -181 to -5.6 um (its vortex loops between -10 and -5.6 um).
        region = reversal_region(rel, x="x_rel_um", y="y_rel_um", vx="vx_rel_mm_s", t="t_s", id="particle",
                                 threshold_mm_s=3 * noise, x_min_um=-1.5 * float(channel_width_um),
                                 min_reversals=2)
        out["reversal"] = region
        out["reversal_summary"] = _fit_dict(region)
    return out


def _sigmoid_table(tracks, rows, *, batch_rows=1 << 16):
    """:func:`ptv.analysis.sigmoid_fits` of the rows ``rows`` (a mask) of ``tracks``.

    Each track is fitted on its own, so the table is the one a single call on
    ``tracks[rows]`` gives (one row per track, in the order of first appearance); the
    call is made on batches of whole tracks of about ``batch_rows`` rows, in that order,
    so that the copies its grouping makes are of a batch, not of all the tracks.
    """
    from ._sigmoid import sigmoid_fits

    cols = ["particle", "t_s", "vx_rel_mm_s"]
    idx = np.flatnonzero(rows)
    if len(idx) <= batch_rows:
        return sigmoid_fits(tracks[cols].take(idx), t="t_s", v="vx_rel_mm_s", id="particle")
    _, first, track_of, counts = np.unique(tracks["particle"].to_numpy()[idx], return_index=True,
                                           return_inverse=True, return_counts=True)
    order = np.argsort(first)  # tracks in order of first appearance
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    sizes = counts[order]
    batch_of_rank = (np.cumsum(sizes) - sizes) // batch_rows  # whole tracks, non-decreasing
    batch = batch_of_rank[rank[track_of]]
    del first, track_of, counts, order, rank, sizes
    tables = [sigmoid_fits(tracks[cols].take(idx[batch == b]), t="t_s", v="vx_rel_mm_s", id="particle")
              for b in range(int(batch_of_rank[-1]) + 1)]
    return pd.concat(tables, ignore_index=True)


def _velocity_noise_mm_s(tracks, fps, um_per_px, window=7, order=2):
    ep = float(np.nanmedian(tracks["ep"])) if "ep" in tracks and len(tracks) else 0.1
    return ep * um_per_px * fps * derivative_noise_gain(window, order) * _UM_PER_S_TO_MM_S


def _fit_dict(result):
    out = {}
    for k, v in vars(result).items():
        if k.startswith("_"):
            continue
        if np.isscalar(v):
            out[k] = v
        elif isinstance(v, tuple) and all(np.isscalar(e) for e in v):
            out[k] = list(v)
    return out


def fastest_period_s(d_rbc_um, v_rbc_mm_s):
    """The shortest period a pair's vortex allows (s): Eq. 1's loop at d_RBC run at
    ``_MAX_ORBIT_SPEED`` times v_RBC; None when either is unknown."""
    from ._period_law import period_law

    if d_rbc_um is None or v_rbc_mm_s is None or not (np.isfinite(d_rbc_um) and np.isfinite(v_rbc_mm_s)):
        return None
    if d_rbc_um <= 0 or v_rbc_mm_s <= 0:
        return None
    return float(period_law(d_rbc_um, _MAX_ORBIT_SPEED * abs(v_rbc_mm_s)))


def pair_analysis(tracks, d_rbc_um, *, v_rbc_mm_s=None):
    """Orbits of the tracers trapped between the two cells of a pair.

    Parameters
    ----------
    tracks : DataFrame
        Co-moving tracks with the pair's columns (``ptv.track.comoving`` output):
        ``particle, frame, t_s, pair, x_gap_um, y_gap_um`` (positions relative to the
        gap's centre, um); rows with ``pair < 0`` or no gap position are ignored.
    d_rbc_um : float or None
        The interior gap (um): tracers trapped between the cells stay within
        ``|x_gap| < d_rbc_um / 2``; None: no bound.
    v_rbc_mm_s : float or None
        The cells' speed: with ``d_rbc_um``, orbits faster than the vortex allows
        (:func:`fastest_period_s`) are no orbits of the pair (``success=False``, the
        reason says so); None: no bound.

    Returns
    -------
    dict
        ``orbits``: :func:`ptv.analysis.orbit_periods` of the trapped tracks (one row per
        track), the orbits faster than the vortex allows and those that
        :func:`summary_period` rejects as outliers against the others marked
        ``success=False`` with the reason; ``trapped``:
        :func:`ptv.analysis.trapped_tracers` of the tracks after gap closing;
        ``period``: the :func:`summary_period` of the orbits (a PeriodSummary).
    """
    from ptv.track._gaps import close_gaps_in_flow
    from ptv.track._link import split_at_jumps

    from ._orbits import orbit_periods, trapped_tracers

    # the columns read below only (close_gaps_in_flow and split_at_jumps copy their input)
    cols = [c for c in ("particle", "frame", "t_s", "x_gap_um", "y_gap_um") if c in tracks]
    gap = tracks[cols][tracks["pair"] >= 0].dropna(subset=["x_gap_um"])
    half = None if d_rbc_um is None else 0.5 * d_rbc_um
    # Trapped tracers are lost for 5-100 frames next to the cells' rims, out of focus or
    # under flicker, which breaks their tracks into fragments of a fifth of a turn or
    # less. The fragments of the tracers that stay between the cells are joined along
    # the flow the fragments themselves show in the gap's frame (steady there), each
    # join within 3 standard errors of the prediction as measured on the fragments
    # (ptv.track._gaps). Gaps are limited to 90 frames (10 ms at 9000 frames/s, a
    # quarter of the shortest period of the paper's pairs) and to predictions good to
    # 0.25 um per coordinate: neighbouring loops run 0.25-0.5 um apart, and a vaguer
    # prediction could not tell their tracers apart.
    inside = trapped_tracers(gap, half_gap_um=half, x="x_gap_um", y="y_gap_um", t="t_s", id="particle",
                             min_points=2, min_extent_um=0.0)
    frag = gap[gap["particle"].isin(inside["particle"][inside["trapped"]])]
    if len(frag) and "frame" in frag:
        # first cut where a track jumps from one tracer to a neighbour on a nested loop
        # (the linker swapped them where they met): 0.25 um over its own motion, 5 x
        # the localization noise; the clean fragments are then joined, and cut again
        # where a join jumps. The floor of 0.05 um per coordinate on the prediction's
        # error is for the fragments' ends, where tracers fade or merge with a
        # neighbour or a rim: on ptv.synth pair videos the true continuations across
        # 3-5 frames missed by 0.1-0.2 um, 3-7 x the error measured inside fragments
        kw = dict(x="x_gap_um", y="y_gap_um", id="particle")
        frag = split_at_jumps(frag, max_jump=0.25, **kw)
        joined = close_gaps_in_flow(frag, max_gap=_MAX_GAP_FRAMES, radius=0.5, gate=3.0, max_sigma=0.25,
                                    sigma_floor=0.05, **kw)
        joined = split_at_jumps(joined.drop(columns="n_fragments"), max_jump=0.25, **kw)
        gap = pd.concat([gap[~gap["particle"].isin(frag["particle"])], joined])
    sel = trapped_tracers(gap, half_gap_um=half, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    trapped = gap[gap["particle"].isin(sel["particle"][sel["trapped"]])]
    orbits = orbit_periods(trapped, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    t_min = fastest_period_s(d_rbc_um, v_rbc_mm_s)
    if t_min is not None:
        fast = orbits["success"].to_numpy(bool) & (orbits["period_s"].to_numpy(float) < t_min)
        for i in np.flatnonzero(fast):
            orbits.iloc[i, orbits.columns.get_loc("reason")] = (
                f"faster than the vortex allows: {1e3 * orbits['period_s'].iat[i]:.3g} ms against "
                f"{1e3 * t_min:.3g} ms (a loop of d_RBC {d_rbc_um:.3g} um at {_MAX_ORBIT_SPEED:g} x v_RBC)")
        orbits.loc[fast, "success"] = False
    period = summary_period(orbits)
    if period.n_rejected:
        # the loops of one pair's vortex share its period: a resolved "orbit" far from
        # the others' (two tracers linked into one track, a tracer on a cell's rim) is
        # not an orbit of this pair
        P = period.period_s
        out = orbits["success"].to_numpy(bool) & ~orbits["particle"].isin(period.consistent).to_numpy()
        for i in np.flatnonzero(out):
            r = orbits.iloc[i]
            orbits.iloc[i, orbits.columns.get_loc("reason")] = (
                f"outlier: {1e3 * r.period_s:.3g} ms against the pair's {1e3 * P:.3g} ms from the other orbits")
        orbits.loc[out, "success"] = False
    return {"orbits": orbits, "trapped": sel, "period": period}


def train_analysis(tracks, pairs, *, same_gap_um=0.5, same_gap_rel=0.05, v_rbc_mm_s=None):
    """Every gap between cells in view, each analysed on its own trapped tracers.

    A train of three or more cells has two or more gaps, each with its own vortex and
    period (Eq. 1: T grows with d_RBC); pooled, the orbits of one gap would be taken for
    outliers of the other's (or, with fewer orbits at the gap whose d_RBC is reported,
    give a period of another gap).  So the gaps are measured apart.  Pairs whose gaps
    agree (within ``same_gap_um`` or ``same_gap_rel`` of d_RBC: the periods then differ
    by less than ~5 %) are one gap seen as several pairs (a cell's track broken in two
    gives two pairs with the same gap, one after the other): their tracers are pooled.

    Parameters
    ----------
    tracks : DataFrame
        Co-moving tracks with the pair's columns (``ptv.track.comoving`` output);
        ``pair`` is the row of ``pairs`` a tracer is between.
    pairs : DataFrame
        One row per pair, in the order of ``tracks["pair"]``: ``leading, trailing``
        (cell ids), ``d_rbc_um`` (NaN: unknown), ``n_frames`` (frames in view together).
    same_gap_um, same_gap_rel : float, optional
        Pairs whose gaps agree within either are one gap (see above).
    v_rbc_mm_s : float or None, optional
        The cells' speed, for :func:`pair_analysis`'s bound on the orbits' speed.

    Returns
    -------
    list of dict
        One per gap with tracers between its cells, in the order of d_RBC: ``pairs``
        (the rows of ``pairs`` pooled), ``cells`` (their (leading, trailing) ids),
        ``d_rbc_um`` (the d_RBC of the gap's pair seen longest; None: unknown),
        ``n_frames`` (summed) and :func:`pair_analysis`'s ``orbits, trapped, period``.
    """
    if "pair" not in tracks or not len(pairs):
        return []
    pairs = pairs.reset_index(drop=True)
    d = pd.to_numeric(pairs["d_rbc_um"], errors="coerce").to_numpy(float)
    known = np.flatnonzero(np.isfinite(d))
    groups = []
    for i in known[np.argsort(d[known], kind="stable")]:
        if groups and d[i] - d[groups[-1][-1]] <= max(same_gap_um, same_gap_rel * d[i]):
            groups[-1].append(int(i))
        else:
            groups.append([int(i)])
    unknown = [int(i) for i in np.flatnonzero(~np.isfinite(d))]
    if len(groups) == 1:  # one gap known: a pair whose gap was not measured is most likely it
        groups[0].extend(unknown)
    else:
        groups.extend([i] for i in unknown)
    codes = tracks["pair"].to_numpy()
    out = []
    for members in groups:
        rows = np.isin(codes, members)
        if not rows.any():
            continue
        n = pairs["n_frames"].to_numpy()[members]
        longest = members[int(np.argmax(n))]
        gap = float(d[longest]) if np.isfinite(d[longest]) else None
        cols = [c for c in ("particle", "frame", "t_s", "pair", "x_gap_um", "y_gap_um") if c in tracks]
        res = pair_analysis(tracks.loc[rows, cols], gap, v_rbc_mm_s=v_rbc_mm_s)
        out.append({"pairs": members, "cells": [(int(pairs.at[i, "leading"]), int(pairs.at[i, "trailing"]))
                                                for i in members],
                    "d_rbc_um": gap, "n_frames": int(n.sum()), **res})
    return out


@dataclass(repr=False)
class PeriodSummary(FitResult):
    """Result of :func:`summary_period`; falsy (``period_s`` None) when no orbit counts.

    Attributes
    ----------
    success : bool
    reason : str
        Why there is no period ("" with one).
    period_s, stderr_s : float or None
        The pair's period and its standard error (s).
    n_orbits : int
        Orbits the period rests on (used in the weighted mean).
    n_consistent : int
        Orbits consistent with it, the partial ones set aside when better ones exist
        included (``n_orbits <= n_consistent``).
    n_rejected : int
        Resolved orbits rejected as outliers against the others.
    partial_only : bool
        True when every orbit used was seen over less than ``min_fraction`` of a turn.
    particles : list
        The ids of the orbits used.
    consistent : list
        The ids of the orbits consistent with the period (used or set aside as partial).
    note : str
        What the user should know about the period ("" when nothing): partial orbits
        only, a single orbit, orbits rejected.
    """

    success: bool
    reason: str = ""
    period_s: float | None = None
    stderr_s: float | None = None
    n_orbits: int = 0
    n_consistent: int = 0
    n_rejected: int = 0
    partial_only: bool = False
    particles: list = field(default_factory=list)
    consistent: list = field(default_factory=list)
    note: str = ""

    def __repr__(self):
        if not self.success:
            return f"PeriodSummary(success=False, reason={self.reason!r})"
        err = "" if self.stderr_s is None else f" +- {self.stderr_s:.2g}"
        return (f"PeriodSummary(period_s={self.period_s:.5g}{err}, n_orbits={self.n_orbits}, "
                f"n_rejected={self.n_rejected}, note={self.note!r})")


def summary_period(orbits, *, min_fraction=0.5, n_sigma=3.0):
    """The pair's period from the periods of its orbits, robust to false orbits.

    Parameters
    ----------
    orbits : DataFrame
        :func:`ptv.analysis.orbit_periods` rows: ``period_s, period_stderr_s,
        fraction_observed`` and, when present, ``success``, ``particle``,
        ``period_stat_stderr_s`` and ``period_shape_stderr_s`` (without these two the
        stated error is taken as statistical). Failed rows and rows without a finite
        positive error are ignored.
    min_fraction : float, optional
        Orbits seen over at least this fraction of a turn are "seen"; partial orbits
        (less) are used only when no orbit consistent with the result is seen.
    n_sigma : float, optional
        An orbit is consistent with a period when it lies within ``n_sigma`` of its
        standard error of it.

    Returns
    -------
    PeriodSummary

    Notes
    -----
    1. **Errors at the common period.** Each orbit's error is its statistical error
       and its relative shape error (the model error of a partly seen loop, which
       scales with the period) times the common period ``P``, in quadrature:
       ``s_i(P) = hypot(stat_i, shape_i / T_i * P)``. Weights ``1 / s_i(P)^2`` taken
       at each orbit's own period would favour the shorter ones (their shape error is
       smaller in seconds) and bias the mean low.
    2. **Consensus.** Every orbit's period is tried as ``P``, refined to the weighted
       mean of its supporters (the orbits with ``|T_i - P| <= n_sigma s_i(P)``) until
       they stay the same. Each orbit votes with the turns it was seen over, up to
       one, and the candidate with the most turns behind it wins: one confident false
       "orbit" (e.g. two tracers linked into one track, 0.55 of a turn) cannot outvote
       two orbits that agree (0.45 each), and four fragments of a third of a turn
       that agree by chance (compression artefacts linked into arcs) cannot outvote an
       orbit seen over two turns and a second one that agrees with it; among as many
       turns, the candidate with more supporters, then the most consistent (least
       chi-square per degree of freedom about ``P``). Then each supporter is tested against the weighted mean of the others
       (leave one out: a confident outlier does not pull the centre it is tested
       against) and the worst removed while beyond ``n_sigma`` of the two errors
       combined, as long as three remain. The orbits outside are rejected.
    3. **Estimate.** The inverse-variance weighted mean of the supporters seen over
       ``min_fraction`` of a turn or more, or, when none is, of all the supporters
       (partial orbits with their stated uncertainty; ``partial_only`` and the note say
       so).
    4. **Error.** The statistical errors of the orbits are independent; their shape
       errors are taken as fully correlated (the loops of a pair are seen over the same
       part of their turn): ``sqrt(sum w_i^2 s_i^2) / sum w_i`` and ``sum w_i h_i /
       sum w_i`` in quadrature, widened by ``sqrt(chi2 / dof)`` when the periods
       scatter more than that.
    """
    good = orbits[orbits["success"].to_numpy(bool)] if "success" in orbits else orbits
    T = good["period_s"].to_numpy(float) if len(good) else np.empty(0)
    if len(good) == 0:
        return PeriodSummary(False, "no resolved orbit")
    err = good["period_stderr_s"].to_numpy(float) if "period_stderr_s" in good else np.full(len(good), np.nan)
    frac = good["fraction_observed"].to_numpy(float)
    if "period_stat_stderr_s" in good and "period_shape_stderr_s" in good:
        stat = good["period_stat_stderr_s"].to_numpy(float)
        shape_rel = good["period_shape_stderr_s"].to_numpy(float) / T
    else:
        stat, shape_rel = err, np.zeros(len(good))
    ids = good["particle"].to_numpy() if "particle" in good else np.arange(len(good))
    ok = np.isfinite(T) & (T > 0) & np.isfinite(stat) & (stat >= 0) & np.isfinite(shape_rel) & np.isfinite(frac)
    ok &= np.hypot(stat, shape_rel * T) > 0
    if not ok.any():
        return PeriodSummary(False, "no orbit with a finite period and standard error")
    T, stat, shape_rel, frac, ids = T[ok], stat[ok], shape_rel[ok], frac[ok], ids[ok]

    def sigma(P):
        return np.hypot(stat, shape_rel * P)

    def support(P):
        return np.abs(T - P) <= n_sigma * sigma(P)

    def weighted(members, P):
        w = 1.0 / sigma(P)[members] ** 2
        return float(np.sum(w * T[members]) / np.sum(w))

    # each orbit's vote: the turns it was seen over, up to one (a track seen longer is
    # no stronger a witness of the period: a second turn may be a neighbour's loop the
    # linker joined to it)
    turns = np.minimum(frac, 1.0)
    best = None
    for P0 in np.unique(T):
        members = support(P0)
        if not members.any():  # pragma: no cover - an orbit always supports its own period
            continue
        P = P0
        for _ in range(20):  # refine to the supporters' mean; converges in a few steps
            P_new = weighted(members, P)
            new = support(P_new)
            P = P_new
            if not new.any() or np.array_equal(new, members):
                break
            members = new
        if not members.any():
            continue
        z2 = (T[members] - P) ** 2 / sigma(P)[members] ** 2
        chi2 = float(np.sum(z2)) / max(int(members.sum()) - 1, 1)
        key = (round(float(np.sum(turns[members])), 9), int(members.sum()), -round(chi2, 9))
        if best is None or key > best[0]:
            best = (key, members, P)
    _, members, P = best
    # then each supporter against the others' weighted mean (leave one out, so that a
    # confident outlier does not pull the centre it is tested against), the worst
    # removed while beyond n_sigma of their combined error; two that disagree are kept
    # (neither is the outlier) and the chi-square widens the error
    while members.sum() >= 3:
        idx = np.flatnonzero(members)
        z = np.empty(len(idx))
        for n, i in enumerate(idx):
            rest = members.copy()
            rest[i] = False
            P_rest = weighted(rest, P)
            w_rest = 1.0 / sigma(P_rest)[rest] ** 2
            z[n] = abs(T[i] - P_rest) / np.hypot(sigma(P_rest)[i], 1.0 / np.sqrt(np.sum(w_rest)))
        if z.max() <= n_sigma:
            break
        members[idx[int(np.argmax(z))]] = False
        P = weighted(members, P)
    seen = members & (frac >= min_fraction)
    partial_only = not seen.any()
    used = members if partial_only else seen
    # the estimate and its errors at the common period
    P = weighted(used, P)
    for _ in range(5):
        P = weighted(used, P)
    s = sigma(P)[used]
    w = 1.0 / s**2
    st, sh = stat[used], (shape_rel * P)[used]
    stderr = float(np.hypot(np.sqrt(np.sum(w**2 * st**2)) / np.sum(w), np.sum(w * sh) / np.sum(w)))
    if used.sum() > 1:
        chi2 = float(np.sum(w * (T[used] - P) ** 2)) / (used.sum() - 1)
        stderr *= np.sqrt(max(chi2, 1.0))
    n_rejected = int(len(T) - members.sum())
    notes = []
    if partial_only:
        notes.append(f"period from partial orbits only (each seen over less than {min_fraction:g} of a turn, "
                     f"at most {frac[used].max():.2f}); its error includes their shape error")
    if used.sum() == 1:
        notes.append("period rests on one orbit")
    if n_rejected:
        notes.append(f"{n_rejected} of {len(T)} orbits rejected as outliers against the others")
    return PeriodSummary(True, period_s=float(P), stderr_s=stderr, n_orbits=int(used.sum()),
                         n_consistent=int(members.sum()), n_rejected=n_rejected, partial_only=partial_only,
                         particles=ids[used].tolist(), consistent=ids[members].tolist(), note="; ".join(notes))
