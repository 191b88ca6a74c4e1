"""What a scene's tracks give: the single-cell and pair analyses, and the summary period.

The same code serves ``ptv analyze`` (``ptv.pipeline.analyze_video`` calls it on the
co-moving tracks), notebooks, ``ptv batch`` and ``ptv compare``.  Table wrappers over
the fits of :mod:`ptv.analysis` (sigmoids, orbits, reversal region, flow map); lengths
in um, times in s, velocities in mm/s.
"""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ._derivative import derivative_noise_gain
from ._fitting import FitResult

__all__ = ["PeriodSummary", "pair_analysis", "single_cell_analysis", "summary_period"]

_UM_PER_S_TO_MM_S = 1e-3
_MIN_SIGMOID_POINTS = 15  # frames: four parameters and their errors need a margin


def single_cell_analysis(tracks, cell_summary, *, fps, um_per_px):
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
        region = reversal_region(rel, x="x_rel_um", y="y_rel_um", vx="vx_rel_mm_s", t="t_s", id="particle",
                                 threshold_mm_s=3 * noise)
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


def pair_analysis(tracks, d_rbc_um):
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

    Returns
    -------
    dict
        ``orbits``: :func:`ptv.analysis.orbit_periods` of the trapped tracks (one row per
        track); ``trapped``: :func:`ptv.analysis.trapped_tracers` of the tracks after
        gap closing. Combine the periods with :func:`summary_period`.
    """
    from ptv.track._link import close_gaps, split_at_jumps

    from ._orbits import orbit_periods, trapped_tracers

    # the columns read below only (close_gaps and split_at_jumps copy their input)
    cols = [c for c in ("particle", "frame", "t_s", "x_gap_um", "y_gap_um") if c in tracks]
    gap = tracks[cols][tracks["pair"] >= 0].dropna(subset=["x_gap_um"])
    half = None if d_rbc_um is None else 0.5 * d_rbc_um
    # Trapped tracers are lost for 5-20 frames next to the cells' rims, which breaks
    # their tracks; in the gap's frame they move ~0.03 um/frame, so fragments of the
    # tracers that stay between the cells are joined across up to 20 missed frames
    # when their ends, extrapolated to the middle of the gap, meet within 0.5 um.
    inside = trapped_tracers(gap, half_gap_um=half, x="x_gap_um", y="y_gap_um", t="t_s", id="particle",
                             min_points=2, min_extent_um=0.0)
    frag = gap[gap["particle"].isin(inside["particle"][inside["trapped"]])]
    if len(frag) and "frame" in frag:
        joined = close_gaps(frag, max_gap=20, max_distance=0.5, x="x_gap_um", y="y_gap_um", id="particle")
        # then cut where a track (linked or joined) jumps from one tracer to a neighbour
        # on a nested loop: 0.25 um over its own motion, 5 x the localization noise
        joined = split_at_jumps(joined.drop(columns="n_fragments"), max_jump=0.25, x="x_gap_um",
                                y="y_gap_um", id="particle")
        gap = pd.concat([gap[~gap["particle"].isin(frag["particle"])], joined])
    sel = trapped_tracers(gap, half_gap_um=half, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    trapped = gap[gap["particle"].isin(sel["particle"][sel["trapped"]])]
    orbits = orbit_periods(trapped, x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    return {"orbits": orbits, "trapped": sel}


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
        Orbits the period rests on.
    note : str
        What the user should know about the period ("" when nothing).
    """

    success: bool
    reason: str = ""
    period_s: float | None = None
    stderr_s: float | None = None
    n_orbits: int = 0
    note: str = ""

    def __repr__(self):
        if not self.success:
            return f"PeriodSummary(success=False, reason={self.reason!r})"
        err = "" if self.stderr_s is None else f" +- {self.stderr_s:.2g}"
        return f"PeriodSummary(period_s={self.period_s:.5g}{err}, n_orbits={self.n_orbits}, note={self.note!r})"


def summary_period(orbits):
    """The pair's period from the periods of its orbits.

    Parameters
    ----------
    orbits : DataFrame
        :func:`ptv.analysis.orbit_periods` rows (``period_s, fraction_observed,
        period_stderr_s`` and, when present, ``success``, ``period_stat_stderr_s``,
        ``period_shape_stderr_s``); failed rows are ignored.

    Returns
    -------
    PeriodSummary

    Notes
    -----
    The median period of the resolved orbits seen over at least half a turn: a median,
    not an inverse-variance mean, since one mislinked track (two tracers joined) can be
    a confident orbit of the wrong period, and would pull a weighted mean.

    The error: the statistical errors of the orbits are independent; their shape errors
    (the model error of a partly seen loop, ``period_shape_stderr_s``) are taken as
    fully correlated, since all the loops of a pair are seen over the same part of
    their turn: ``sqrt(sum w_i^2 s_i^2) / sum w_i`` and ``sum w_i h_i / sum w_i`` in
    quadrature, ``w = 1 / stderr^2``, widened by ``sqrt(chi2 / dof)`` when the periods
    scatter more than that and by 1.25 (the efficiency of a median) for three orbits
    or more.
    """
    good = orbits[orbits["success"]] if "success" in orbits else orbits
    seen = good[good["fraction_observed"] >= 0.5]
    if len(seen) == 0:
        return PeriodSummary(False, "no orbit seen over half a turn")
    period = float(np.median(seen["period_s"]))
    return PeriodSummary(True, period_s=period, stderr_s=_median_stderr(seen), n_orbits=len(seen))


def _median_stderr(seen):
    if "period_stderr_s" not in seen:
        return None
    T = seen["period_s"].to_numpy(float)
    err = seen["period_stderr_s"].to_numpy(float)
    stat = seen["period_stat_stderr_s"].to_numpy(float) if "period_stat_stderr_s" in seen else err
    shape = seen["period_shape_stderr_s"].to_numpy(float) if "period_shape_stderr_s" in seen else 0 * err
    if not np.all(np.isfinite(err) & (err > 0)):
        return None
    w = 1.0 / err**2
    mean = np.sum(w * T) / np.sum(w)
    out = float(np.hypot(np.sqrt(np.sum(w**2 * stat**2)) / np.sum(w), np.sum(w * shape) / np.sum(w)))
    if len(T) > 1:
        chi2 = float(np.sum(w * (T - mean) ** 2)) / (len(T) - 1)
        out *= np.sqrt(max(chi2, 1.0))
    return out * (1.2533 if len(T) >= 3 else 1.0)
