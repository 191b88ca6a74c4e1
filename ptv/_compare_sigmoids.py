"""ptv compare's sigmoids: measured and virtual tracers' sigmoid fits, side by side.

(Moved from ptv/compare.py.)  The virtual tracers' velocities come from the very
estimator the measured ones do; an amplitude is compared only where both fits resolve
the whole transition (:func:`_sigmoids`).
"""

import numpy as np
import pandas as pd

# A sigmoid's amplitude is compared when its track goes on for 3 widths on either side of
# the centre: the logistic is within 5 % of its plateaus there (expit(3) = 0.953), so the
# step is seen, not extrapolated from one side (_sigmoids)
_PLATEAU_WIDTHS = 3.0


def _velocities(tr):
    """vx along each simulated tracer from its sampled positions (mm/s).

    The very estimator the measured tracks' velocities come from
    (:func:`ptv.analysis.velocity` with :func:`ptv.track.comoving`'s window and order),
    on tracers sampled at the measured frame interval, so that its smoothing bias
    is the same on both sides.
    """
    import inspect

    from ptv.analysis import velocity
    from ptv.track import comoving

    par = inspect.signature(comoving).parameters
    window, order = par["window"].default, par["order"].default
    out = []
    for _, g in tr.groupby("particle", sort=False):
        t = g["t_s"].to_numpy()
        x = g["x_um"].to_numpy()
        v = velocity(t, x, window=window, order=order) if len(t) >= order + 2 else np.full(len(t), np.nan)
        out.append(pd.Series(v, index=g.index))
    return pd.concat(out) if out else pd.Series(dtype=float)


def whole_passes(tracks, ids, extents, x):
    """The tracks among ``ids`` that pass a whole cell: their co-moving ``x`` range covers a
    cell's axial extent ``(lo, hi)`` (um, in the same frame) from end to end."""
    if not extents or x not in tracks or not len(ids):
        return []
    g = tracks[tracks["particle"].isin(ids)].dropna(subset=[x])
    lo, hi = g.groupby("particle")[x].min(), g.groupby("particle")[x].max()
    ok = np.zeros(len(lo), bool)
    for a, b in extents:
        ok |= (lo.to_numpy() <= a) & (hi.to_numpy() >= b)
    return [int(p) if isinstance(p, (int, np.integer)) else p for p in lo.index[ok]]


def _goal(difference, ids, passes, reason):
    """``difference["sigmoid_goal"]``: whether the amplitudes could be compared, on which
    tracks, how many whole passes the measured tracks hold, and why not when not."""
    rows = difference.get("sigmoid_amplitude_ratio") or []
    compared = [r["particle"] for r in rows if r["resolved"]]
    difference["sigmoid_goal"] = {
        "measurable": bool(compared), "tracks_near_cells": len(ids), "whole_passes": len(passes),
        "whole_pass_tracks": list(passes), "tracks_compared": compared,
        "amplitude_ratio_median": difference.get("sigmoid_amplitude_ratio_median"),
        "reason": None if compared else reason}


def _sigmoids(sim_run, tracks, ids, experiment, simulation, difference, notes, *, fps=None, extents=None, x=None):
    """Sigmoid fits of the measured tracks ``ids`` and of their virtual tracers, compared.

    An amplitude is compared only where both fits resolve the whole transition: the
    centre at least ``_PLATEAU_WIDTHS`` widths from either end of its own track.  A
    fit whose transition runs into a track's end has seen one plateau only and
    extrapolates the other (``ptv.analysis.fit_sigmoid`` accepts a centre anywhere
    inside the observed times): its amplitude is not a measurement of the step.  Such
    pairs are listed (``resolved`` False) but left out of the median.  As in ``ptv
    analyze`` (:func:`ptv.analysis.single_cell_analysis`), a measured track of fewer
    than 15 samples is not fitted and a transition sharper than one frame (``fps``) is
    refused on either side: a jump, not a resolved flow.  ``extents`` (the cells' axial
    extents in the tracks' co-moving ``x``): the tracks that pass a whole cell are counted
    (``difference["sigmoid_goal"]``, which says "not measurable" and why when no pair of
    fits resolves its transition).
    """
    from ptv.analysis import sigmoid_fits

    sim_run = sim_run.copy()
    sim_run["vx_rel_mm_s"] = _velocities(sim_run) if len(sim_run) else np.zeros(0)
    empty = pd.DataFrame(columns=["particle", "success", "amplitude_mm_s", "width_s", "centre_s"])
    sim_ok = sim_run.dropna(subset=["vx_rel_mm_s"]) if len(sim_run) else sim_run
    fits = sigmoid_fits(sim_ok, t="t_s", v="vx_rel_mm_s", id="particle") if len(sim_ok) else empty
    from ptv.analysis._scene import _MIN_SIGMOID_POINTS

    meas = tracks[tracks["particle"].isin(ids)].dropna(subset=["vx_rel_mm_s"])
    meas = meas[meas.groupby("particle")["t_s"].transform("size").to_numpy() >= _MIN_SIGMOID_POINTS]
    meas_fits = sigmoid_fits(meas, t="t_s", v="vx_rel_mm_s", id="particle") if len(meas) else empty
    if fps:
        for f in (fits, meas_fits):
            if len(f):
                f.loc[f["success"].astype(bool) & (f["width_s"] < 1.0 / fps), "success"] = False
    simulation["sigmoid"] = _sigmoid_summary(fits)
    experiment["sigmoid"] = _sigmoid_summary(meas_fits)
    fits = _with_resolved(fits, sim_ok)
    meas_fits = _with_resolved(meas_fits, meas)
    both = meas_fits[meas_fits["success"].astype(bool)].merge(fits[fits["success"].astype(bool)], on="particle",
                                                            suffixes=("_meas", "_sim"))
    resolved = (both["resolved_meas"] & both["resolved_sim"]).to_numpy(bool) if len(both) else np.zeros(0, bool)
    difference["sigmoid_tracks_fitted_both"] = int(len(both))
    difference["sigmoid_tracks_compared"] = int(resolved.sum())
    passes = whole_passes(tracks, ids, extents, x) if x is not None else []
    if not len(both):
        n_m, n_s = int(meas_fits["success"].sum()), int(fits["success"].sum())
        why = (f"of {len(ids)} measured tracks near the cells ({len(passes)} passing a whole cell), {n_m} "
               f"measured and {n_s} simulated sigmoid fits succeeded, none on the same track (a sigmoid "
               "needs a track followed while it passes a cell, both plateaus seen)")
        notes.append("sigmoid amplitudes not compared: " + why)
        _goal(difference, ids, passes, why)
        return
    ratio = both["amplitude_mm_s_meas"] / both["amplitude_mm_s_sim"]
    ratio_se = _ratio_stderr(both, ratio)
    difference["sigmoid_amplitude_ratio"] = [
        {"particle": p, "ratio": float(r), "resolved": bool(k), "amplitude_measured_mm_s": float(am),
         "amplitude_simulated_mm_s": float(as_), "ratio_stderr": float(se)}
        for p, r, k, am, as_, se in zip(both["particle"], ratio, resolved, both["amplitude_mm_s_meas"],
                                        both["amplitude_mm_s_sim"], ratio_se)]
    if not resolved.any():
        why = (f"the {len(both)} tracks fitted on both sides ({len(passes)} of the {len(ids)} near the cells "
               f"passing a whole cell) show a transition that runs into a track's end (centre within "
               f"{_PLATEAU_WIDTHS:g} widths of it: one plateau seen, the amplitude extrapolated)")
        notes.append("sigmoid amplitudes not compared: " + why + "; their ratios are listed, not summarised")
        _goal(difference, ids, passes, why)
        return
    if not resolved.all():
        notes.append(f"sigmoid amplitudes compared on {int(resolved.sum())} of the {len(both)} tracks fitted on "
                     f"both sides: the others' transitions run into a track's end (one plateau seen)")
    difference["sigmoid_amplitude_ratio_median"] = amp = float(np.median(ratio[resolved]))
    _weighted(ratio.to_numpy(float)[resolved], ratio_se[resolved], both["particle"].to_numpy()[resolved],
              difference, notes)
    difference["sigmoid_width_ratio_median"] = float(np.median((both["width_s_meas"] / both["width_s_sim"])[resolved]))
    if not 0.5 <= amp <= 2.0:
        notes.append(f"measured and simulated sigmoid amplitudes differ {amp:.3g}-fold on the same tracks")
    _goal(difference, ids, passes, None)


# A ratio whose own standard error exceeds this cannot test the 10 % goal on its own
_GOAL = 0.1


def _ratio_stderr(both, ratio):
    """The standard error of each amplitude ratio measured / simulated: the two fits'
    amplitude errors (``ptv.analysis.fit_sigmoid``'s, from the residuals: the
    localization noise of the measured track) in quadrature, relative; NaN where a fit
    gives none."""
    rel = np.zeros(len(both))
    for side in ("meas", "sim"):
        col = f"amplitude_stderr_mm_s_{side}"
        a = both[f"amplitude_mm_s_{side}"].to_numpy(float)
        se = both[col].to_numpy(float) if col in both else np.full(len(both), np.nan)
        rel = rel + (se / np.where(a != 0, a, np.nan)) ** 2
    return np.abs(ratio.to_numpy(float)) * np.sqrt(rel)


def _weighted(ratio, se, particles, difference, notes):
    """The compared ratios' mean weighted by their fits' errors, and a note when some of
    them are too uncertain to test the goal alone.

    A small step (0.05-0.15 mm/s) fitted on a track whose transition lies a few widths
    from its end has its amplitude to 15-20 % (the closed loop's single croissant,
    benchmarks/bench_closed_loop.py: its tracers' own true positions with the measured
    localization noise give amplitudes scattered 0.7-1.4 and beyond): the median of a
    few such ratios is not a 10 % measurement.
    """
    ok = np.isfinite(se) & (se > 0)
    if not ok.any():
        return
    w = 1.0 / se[ok] ** 2
    mean = float(np.sum(w * ratio[ok]) / np.sum(w))
    difference["sigmoid_amplitude_ratio_weighted"] = mean
    difference["sigmoid_amplitude_ratio_weighted_stderr"] = err = float(1.0 / np.sqrt(np.sum(w)))
    loose = ok & (se > _GOAL * np.abs(ratio))
    if loose.any():
        which = ", ".join(f"{p} ({r:.3g} +- {e:.2g})" for p, r, e in zip(particles[loose], ratio[loose], se[loose]))
        notes.append(f"sigmoid amplitude ratios of tracks {which} are uncertain by more than {_GOAL:.0%} (the fit's "
                     f"own error: a small step under the localization noise), so alone they cannot test a "
                     f"{_GOAL:.0%} agreement; weighted by their errors the compared ratios give {mean:.3g} +- {err:.2g}")


def _with_resolved(fits, samples):
    """``fits`` with ``resolved``: the fitted transition lies ``_PLATEAU_WIDTHS`` widths
    inside the time span of its track's ``samples`` on both sides (both plateaus seen)."""
    if not len(fits):
        return fits.assign(resolved=pd.Series(dtype=bool))
    span = samples.groupby("particle")["t_s"].agg(["min", "max"]).reindex(fits["particle"])
    c = fits["centre_s"].to_numpy(float)
    w = fits["width_s"].to_numpy(float)
    ok = (c - _PLATEAU_WIDTHS * w >= span["min"].to_numpy(float)) & (c + _PLATEAU_WIDTHS * w <= span["max"].to_numpy(float))
    return fits.assign(resolved=ok)


def _sigmoid_summary(fits):
    ok = fits[fits["success"]] if len(fits) else fits
    return {"n_fitted": int(len(ok)), "n_tracks": int(len(fits)),
            "median_amplitude_mm_s": float(ok["amplitude_mm_s"].abs().median()) if len(ok) else None,
            "median_width_s": float(ok["width_s"].median()) if len(ok) else None}


def sigmoid_depth_range(trace, seeds, depths, difference, notes, *, fps=None, goal=0.1):
    """The compared sigmoids' amplitude ratio over their tracks' allowed depths, and the goal judged on it.

    A passing tracer's simulated amplitude depends on its depth, which a video does not
    show (``ptv/_compare_depth.py``: the depth is fitted from the track's velocities and
    its tracers' images, with a range).  Each compared track's virtual tracer is traced
    again from ``depth_lo_um`` and ``depth_hi_um`` (and the middle of the two); the ratio's
    range is the measured amplitude over the simulated ones' extremes.

    Parameters
    ----------
    trace : callable
        ``trace(seeds (m, 3), spans (m,), n_samples)`` -> DataFrame ``seed, t_s, x_um, ...``
        (3D, in the frame the compared run was traced in).
    seeds : dict
        Per compared track, ``(x_um, y_um, span_s)`` of its virtual tracer's start.
    depths : DataFrame
        :func:`ptv._compare_field.track_depths`' table.
    goal : float
        The amplitudes' goal (relative): ``sigmoid_goal["verdict"]`` says "met" when the
        median ratio is within it, "met within the depth's range" when only the range
        reaches it, else "not met".
    """
    from ptv.analysis import sigmoid_fits

    if "depth_lo_um" not in depths:
        return
    rows = [r for r in difference.get("sigmoid_amplitude_ratio") or []
            if r["resolved"] and r["particle"] in seeds and r["particle"] in depths.index]
    if not rows:
        return
    pids = [r["particle"] for r in rows]
    levels = []
    for pid in pids:
        lo, hi = float(depths.at[pid, "depth_lo_um"]), float(depths.at[pid, "depth_hi_um"])
        levels.append((lo, 0.5 * (lo + hi), hi))
    pts, spans = [], []
    for pid, lv in zip(pids, levels):
        x, y, span = seeds[pid]
        for z in lv:
            pts.append((x, y, z))
            spans.append(span)
    n = int(round(max(spans) * fps)) + 1 if fps else 120
    tr = trace(np.array(pts, float), np.array(spans, float), max(n, 8))
    tr = tr.assign(particle=tr["seed"])
    tr["vx_rel_mm_s"] = _velocities(tr)
    fits = sigmoid_fits(tr.dropna(subset=["vx_rel_mm_s"]), t="t_s", v="vx_rel_mm_s", id="particle").set_index("particle")
    lows, highs = [], []
    for i, (r, lv) in enumerate(zip(rows, levels)):
        amps = [r["amplitude_simulated_mm_s"]]
        for j in range(3):
            k = 3 * i + j
            if k in fits.index and bool(fits.at[k, "success"]) and (not fps or fits.at[k, "width_s"] >= 1.0 / fps):
                amps.append(float(fits.at[k, "amplitude_mm_s"]))
        q = [r["amplitude_measured_mm_s"] / a for a in amps if a != 0 and np.isfinite(a)]
        r["depth_um"] = float(depths.at[r["particle"], "depth_um"])
        r["depth_range_um"] = [lv[0], lv[2]]
        r["ratio_range"] = [float(min(q)), float(max(q))] if q else None
        r["depth_levels_fitted"] = len(amps) - 1
        if q:
            lows.append(min(q))
            highs.append(max(q))
    g = difference.get("sigmoid_goal")
    if g is None or not lows:
        return
    amp = difference.get("sigmoid_amplitude_ratio_median")
    lo, hi = float(np.median(lows)), float(np.median(highs))
    g["amplitude_ratio_range"] = [lo, hi]
    met = amp is not None and abs(amp - 1.0) <= goal
    reach = lo <= 1.0 + goal and hi >= 1.0 - goal
    g["verdict"] = "met" if met else ("met within the depth's range" if reach else "not met")
    g["verdict_how"] = (f"amplitude ratio median within {100 * goal:g} % of 1; the range: the simulated amplitudes "
                        "of each compared track's virtual tracer started at the ends (and middle) of its depth range "
                        "(ptv/_compare_depth.py), medians over the tracks")
    if not met:
        notes.append(f"sigmoid amplitude ratio {amp:.3f}, {lo:.3f}-{hi:.3f} over the compared tracks' depth ranges: "
                     + ("within the goal somewhere in the range (the depth the video does not show decides it)"
                        if reach else "outside the goal over the whole range"))
