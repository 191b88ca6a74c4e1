"""The campaign's period law: speed groups, Eq. 1 per group and over all pairs, the figure.

Table wrappers over :func:`ptv.analysis.fit_period_law` (no IO here but the figure).
"""

import math

import numpy as np
import pandas as pd

from ptv.analysis import fit_period_law

__all__ = ["speed_groups", "campaign_law", "period_law_figure", "SPEED_GAP"]

# Cells of one campaign condition (one pump pressure) scatter in speed by some 10-20 %;
# the paper's conditions are 2.2, 4.7 and 8.6 mm/s, factors of ~2 apart.  Sorted
# speeds are split where the next is more than 25 % faster (single-linkage clusters of
# log v_RBC at that distance): well above the scatter within a condition, well below
# the step between conditions.
SPEED_GAP = 0.25
A_UM = 3.0  # semi-minor axis of the orbit (um): a quarter of the 12 um channel, as the paper


def speed_groups(v_mm_s, *, gap=SPEED_GAP):
    """Group labels (0, 1, ... from the slowest) of cell speeds; -1 where not finite.

    Parameters
    ----------
    v_mm_s : (n,) array_like
        Cell speeds v_RBC (mm/s).
    gap : float
        Relative step between consecutive sorted speeds that starts a new group
        (0.25: the next speed is more than 25 % faster).

    Returns
    -------
    labels : (n,) ndarray of int
    """
    v = np.asarray(v_mm_s, dtype=float)
    labels = np.full(v.shape, -1, dtype=int)
    ok = np.isfinite(v) & (v > 0)
    if not ok.any():
        return labels
    # single-linkage clustering in one dimension is cutting the sorted values at the
    # gaps wider than the threshold (scipy's fcluster would number the clusters in an
    # arbitrary order; numbered here from the slowest)
    idx = np.flatnonzero(ok)
    order = idx[np.argsort(v[idx], kind="stable")]
    logv = np.log(v[order])
    starts = np.concatenate([[0], np.cumsum(np.diff(logv) > math.log1p(gap))])
    labels[order] = starts
    return labels


def _fit(d, T, err, *, a_um):
    """Eq. 1 on (d, T): weighted when every period has an error, widened by the scatter.

    Weighted by the per-video standard errors (absolute), then the standard error is
    multiplied by sqrt(chi2_reduced) when the periods scatter more than their errors
    say (the Birge ratio; the same rule as the per-video combined period).  Without
    errors for every point: unweighted, the error from the residual scatter.
    """
    weighted = err is not None and len(err) > 0 and np.all(np.isfinite(err) & (err > 0))
    fit = fit_period_law(d, T, a_um=a_um, T_err_s=err if weighted else None)
    if not fit:
        return fit, None, weighted
    stderr = fit.stderr
    if weighted and fit.n_points > 1:
        stderr *= math.sqrt(max(1.0, fit.chi2_reduced))
    return fit, stderr, weighted


def _law_dict(fit, stderr, weighted, n, *, scaled=None):
    out = {"v_t_mm_s": None, "v_t_stderr_mm_s": None, "n_videos": int(n)}
    if fit:
        out.update(v_t_mm_s=float(fit.v_t_mm_s), v_t_stderr_mm_s=float(stderr))
    else:
        out["reason"] = fit.reason
    if scaled is not None:
        sfit, sstd, _ = scaled
        out["v_t_over_v_rbc"] = float(sfit.v_t_mm_s) if sfit else None
        out["v_t_over_v_rbc_stderr"] = float(sstd) if sfit else None
    out["weighted"] = bool(weighted)
    out["chi2_reduced"] = float(fit.chi2_reduced) if fit and np.isfinite(fit.chi2_reduced) else None
    return out


def campaign_law(table, *, group_by=None, gap=SPEED_GAP, a_um=A_UM):
    """Speed groups and Eq. 1 fits of a campaign table.

    Parameters
    ----------
    table : DataFrame
        One row per video with ``status, v_rbc_mm_s, d_rbc_um, period_s,
        period_stderr_s`` (and the ``group_by`` column).
    group_by : str, optional
        A label column whose values are the groups; None: clusters of v_RBC
        (:func:`speed_groups`).
    gap : float
        Relative speed step between groups (clusters of v_RBC only).
    a_um : float
        Semi-minor axis of the orbit in Eq. 1 (um), fixed.

    Returns
    -------
    group : Series of str (object), index of ``table``
        Each video's group (None for a failed video or one without a speed).
    groups : list of dict
        Per group, slowest first: ``group, v_rbc_mm_s`` (mean), ``v_rbc_min_mm_s,
        v_rbc_max_mm_s, n_in_group``, and the fit over its pairs: ``v_t_mm_s,
        v_t_stderr_mm_s, n_videos`` (videos with a gap and a period), ``v_t_over_v_rbc,
        weighted, chi2_reduced`` (``reason`` when the fit failed).
    period_law : dict or None
        Eq. 1 over every pair: ``v_t_mm_s, v_t_stderr_mm_s, n_videos``, and the fit of
        ``T v_RBC`` (the periods scaled to 1 mm/s), ``v_t_over_v_rbc`` and its
        ``_stderr``; ``a_um``, ``n_groups``, a ``note`` when the pairs span several
        speed groups.  None without any pair with a period.
    """
    ok = table["status"].eq("ok")
    v = pd.to_numeric(table["v_rbc_mm_s"], errors="coerce").where(ok)
    group = pd.Series([None] * len(table), index=table.index, dtype=object)
    if group_by is None:
        labels = speed_groups(v.to_numpy(float), gap=gap)
        names = {}
        for k in np.unique(labels[labels >= 0]):
            names[k] = f"{np.median(v.to_numpy(float)[labels == k]):.3g} mm/s"
        for i, k in zip(table.index, labels):
            if k >= 0:
                group[i] = names[k]
        ordered = [names[k] for k in sorted(names)]
    else:
        values = table[group_by].where(ok)
        for i, val in values.items():
            if val is not None and not (isinstance(val, float) and math.isnan(val)):
                group[i] = str(val)
        present = [g for g in group.dropna().unique()]
        mean_v = {g: np.nanmean(v[group == g]) if v[group == g].notna().any() else np.inf for g in present}
        ordered = sorted(present, key=lambda g: (mean_v[g], g))

    d = pd.to_numeric(table["d_rbc_um"], errors="coerce")
    T = pd.to_numeric(table["period_s"], errors="coerce")
    err = pd.to_numeric(table["period_stderr_s"], errors="coerce")
    pair = ok & d.gt(0) & T.gt(0) & v.gt(0)
    groups = []
    for g in ordered:
        member = group.eq(g)
        sel = member & pair
        fit = _fit(d[sel].to_numpy(), T[sel].to_numpy(), err[sel].to_numpy(), a_um=a_um)
        vs = v[member].dropna()
        info = {"group": g,
                "v_rbc_mm_s": float(vs.mean()) if len(vs) else None,
                "v_rbc_min_mm_s": float(vs.min()) if len(vs) else None,
                "v_rbc_max_mm_s": float(vs.max()) if len(vs) else None,
                "n_in_group": int(member.sum())}
        info.update(_law_dict(*fit, int(sel.sum())))
        info["v_t_over_v_rbc"] = (info["v_t_mm_s"] / info["v_rbc_mm_s"]
                                  if info["v_t_mm_s"] is not None and info["v_rbc_mm_s"] else None)
        groups.append(info)

    if not pair.any():
        return group, groups, None
    dd, TT, ee, vv = (s[pair].to_numpy(float) for s in (d, T, err, v))
    overall = _fit(dd, TT, ee, a_um=a_um)
    # T = C(d) / v_t with v_t = r v_RBC: T v_RBC = C(d) / r, the law of the periods
    # scaled to a cell speed of 1 mm/s, whose "v_t" is the ratio r (dimensionless)
    scaled = _fit(dd, TT * vv, ee * vv, a_um=a_um)
    law = _law_dict(*overall, int(pair.sum()), scaled=scaled)
    law["a_um"] = float(a_um)
    law["exact"] = False
    n_groups = len({g for g in group[pair]})
    law["n_groups"] = n_groups
    if n_groups > 1:
        law["note"] = (f"the pairs span {n_groups} speed groups: v_t_mm_s mixes their speeds; "
                       f"the groups' own fits and v_t_over_v_rbc describe them")
    return group, groups, law


def period_law_figure(table, groups, *, a_um=A_UM, ax=None):
    """T against d_RBC, one colour per group with its Eq. 1 fit (the paper's Fig. 4)."""
    import matplotlib.pyplot as plt

    from ptv.analysis import period_law

    if ax is None:
        _, ax = plt.subplots(figsize=(6, 4.5), layout="constrained")
    ok = table["status"].eq("ok")
    d = pd.to_numeric(table["d_rbc_um"], errors="coerce")
    T = pd.to_numeric(table["period_s"], errors="coerce")
    err = pd.to_numeric(table["period_stderr_s"], errors="coerce")
    pair = ok & d.gt(0) & T.gt(0)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    dmax = float(d[pair].max()) if pair.any() else 10.0
    dd = np.linspace(0.5, 1.1 * dmax, 200)
    for i, info in enumerate(groups):
        sel = pair & table["group"].eq(info["group"])
        if not sel.any():
            continue
        c = colours[i % len(colours)]
        e = err[sel].to_numpy(float)
        n = int(sel.sum())
        label = f"{info['group']}, {n} video{'s' if n > 1 else ''}"
        fitted = info["v_t_mm_s"] is not None
        ax.errorbar(d[sel], T[sel] * 1e3, yerr=np.where(np.isfinite(e), e, 0.0) * 1e3, fmt="o", ms=4, color=c,
                    capsize=2, label=None if fitted else label)
        if fitted:
            ax.plot(dd, period_law(dd, info["v_t_mm_s"], a_um=a_um) * 1e3, "-", color=c,
                    label=f"{label}: v_t = {info['v_t_mm_s']:.3g} +- {info['v_t_stderr_mm_s']:.2g} mm/s")
    ax.set_xlim(0, 1.1 * dmax)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("d_RBC (um)")
    ax.set_ylabel("T (ms)")
    ax.set_title("orbit period against the gap, Eq. 1 per speed group")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8)
    return ax
