"""ptv compare's pairs: the gap the analysis reports (a train's too), its orbits, its passing tracks.

(Moved from ptv/compare.py.)  Coordinates: the gap frame of the scene, x = 0 halfway
between the trailing cell's nose and the leading cell's rear surface on the axis.
"""

import numpy as np

# a single cell's seeds come within this of its centroid (a croissant is 3-4 um long), a
# pair's passing tracks within this of a cell's axial extent
_NEAR_CELL_UM = 6.0


def _pair_orbits(summary, tracks):
    """The analysis' orbits (``summary["orbits"]``) and those its period set aside as outliers.

    :func:`ptv.analysis.summary_period` rejects a resolved orbit whose period is far
    from the others' (two tracers linked into one track, a tracer on a rim); but the
    loops of a pair's vortex do not share one period in a Stokes flow (on the bim-flow
    pair at d = 10 um, three whole loops of 28.5-35 ms were set aside against one of
    27 ms).  The simulation traces each seed, so each such orbit is compared with its
    own simulated period, marked ``rejected`` (the reason), beside the analysis' ones.
    """
    from ptv.analysis import pair_analysis

    orbits = [dict(o) for o in summary.get("orbits") or []]
    if len(summary.get("gaps") or []) > 1 and "pair" in tracks and orbits:
        # a train: each gap has its own vortex and period (ptv.analysis.train_analysis),
        # so only the reported gap's tracers are analysed here (the pairs its orbits are
        # in); pooled, the other gap's loops would be taken for this one's outliers and
        # compared with this gap's simulation
        ids = {o["particle"] for o in orbits}
        codes = set(tracks.loc[tracks["particle"].isin(ids) & (tracks["pair"] >= 0), "pair"].unique())
        tracks = tracks[tracks["pair"].isin(codes)]
    table = pair_analysis(tracks, summary["d_rbc_um"], v_rbc_mm_s=summary.get("v_rbc_mm_s"))["orbits"]
    seen = {o["particle"] for o in orbits}
    out = table[table["reason"].astype(str).str.startswith("outlier") & ~table["particle"].isin(seen)
                & np.isfinite(table["period_s"].to_numpy(float))]
    for r in out.itertuples(index=False):
        orbits.append({"particle": r.particle, "period_s": float(r.period_s),
                       "fraction_observed": float(r.fraction_observed), "used": False, "rejected": str(r.reason)})
    return orbits


def _reported_gap_cells(summary):
    """(leading, trailing) cell ids of the gap whose d_RBC summary.json gives (a train's
    ``gaps`` entry with that d_RBC, its pair seen longest), or None."""
    d = summary.get("d_rbc_um")
    gaps = [g for g in summary.get("gaps") or [] if g.get("d_rbc_um") is not None and g.get("cells")]
    if d is None or not gaps:
        return None
    g = min(gaps, key=lambda g: abs(float(g["d_rbc_um"]) - float(d)))
    if abs(float(g["d_rbc_um"]) - float(d)) > 1e-6:
        return None
    lead, trail = g["cells"][0]  # its pairs agree on the gap: the first
    return int(lead), int(trail)


def _pair_frame(tracks, scene, info):
    """``tracks`` with ``x_pair_um, y_pair_um``: every sample in the gap frame of the scene.

    The analysis gives gap coordinates (``x_gap_um``) to the samples in the gap only;
    elsewhere a sample's position relative to its cell's centroid (``x_rel_um``) plus
    that cell's centroid in the scene (on the pair's samples in the gap the two agree
    within 0.1 um, the model's centroid against the measured one).
    """
    cen = {int(f["cell"]): c.position_um[:2] + c.shape.centroid()[:2] for f, c in zip(info["cells"], scene.cells)}
    x = np.full(len(tracks), np.nan)
    y = np.full(len(tracks), np.nan)
    if {"cell", "x_rel_um", "y_rel_um"} <= set(tracks.columns):
        cid = tracks["cell"].to_numpy()
        for c, xy in cen.items():
            sel = cid == c
            x[sel] = tracks["x_rel_um"].to_numpy(float)[sel] + xy[0]
            y[sel] = tracks["y_rel_um"].to_numpy(float)[sel] + xy[1]
    gap = tracks["x_gap_um"].notna().to_numpy()
    x[gap] = tracks["x_gap_um"].to_numpy(float)[gap]
    y[gap] = tracks["y_gap_um"].to_numpy(float)[gap]
    return tracks.assign(x_pair_um=x, y_pair_um=y)


def _axial_extents(scene):
    """Each simulated cell's extent along the axis, ``(lo, hi)`` um, in the scene's frame."""
    return [(float(c.shape.extent()[0][0] + c.position_um[0]), float(c.shape.extent()[1][0] + c.position_um[0]))
            for c in scene.cells]


def _passing_tracks(tracks, scene, *, exclude, max_seeds):
    """A pair's measured tracks that pass a cell (``x_pair_um``): the longest of those whose x
    range reaches within ``_NEAR_CELL_UM`` of a cell's axial extent, orbits and tracks seen in
    the gap only excluded."""
    if "x_pair_um" not in tracks:
        return tracks.iloc[:0]
    g = tracks.dropna(subset=["x_pair_um", "y_pair_um", "vx_rel_mm_s"])
    g = g[~g["particle"].isin(exclude)]
    if "x_gap_um" in g:
        # a track seen only in the gap (every sample between the trailing cell's nose and the
        # leading cell's rear) passes no cell: a trapped tracer's orbit, or a piece of one,
        # that is not among the analysis' orbits (on the bim-flow pair at d = 10 um, four of
        # the eight tracks compared as "passing" were such orbits: no sigmoid)
        in_gap = g["x_gap_um"].notna().groupby(g["particle"]).transform("all").to_numpy(bool)
        g = g[~in_gap]
    if not len(g):
        return g
    ext = _axial_extents(scene)
    lo = g.groupby("particle")["x_pair_um"].min()
    hi = g.groupby("particle")["x_pair_um"].max()
    near = np.zeros(len(lo), bool)
    for a, b in ext:
        near |= (lo.to_numpy() <= b + _NEAR_CELL_UM) & (hi.to_numpy() >= a - _NEAR_CELL_UM)
    span = g.groupby("particle")["t_s"].agg(lambda t: t.max() - t.min())[lo.index[near]]
    ids = list(span.sort_values(ascending=False).index[:max_seeds])
    return g[g["particle"].isin(ids)].sort_values(["particle", "t_s"])
