"""Pair orbits of the synthetic kinematic flow next to the boundary-integral (bim) traces.

Usage::

    python benchmarks/bench_synth_orbits.py [--bim /tmp/bimorb.parquet]
    python benchmarks/bench_synth_orbits.py --videos DIR [--d 6 10 16] [--seeds 1 2]

For the cluster scene (v = 3.64 mm/s) at d_RBC = 6, 10 and 15 um, tracers are seeded in
the central plane z = 0 on the line through the vortex centre and followed exactly
(RK4, noise-free) in the co-moving frame for 2.2 prescribed periods.  Per loop: x and y
span (um), max/min speed along the loop, the period error of the loop against the
prescribed one (from the times between returns to the seed's x line in the same
direction, full orbits), and the error of
``ptv.analysis.fit_orbit`` from 0.5, 0.6 and 0.8 of a period (median over 8 start
phases).  The same numbers for the bim traces (their true periods: the angle over
their whole span) close the table.

``--videos DIR``: the chain from tracks to the pair's period on rendered pair videos
(cluster scene, v = 3.64 mm/s, 540 frames, 80 x 1152 px so that the pair stays in view,
3 % lamp flicker, 6 trapped tracers; rendered into DIR once and reused) at each d:
``analyze_video``'s tracks, as they are and degraded (13 % of the positions dropped
and each track cut every 40 frames on average, as a detector with recall 0.87 and a
linker with memory 3 leave them: fragments of a tenth of a turn), through four
chains side by side: before (ends extrapolated in straight lines, 20 frames, 0.5 um;
the median of the orbits seen over half a turn), gap closing along the flow only
(``ptv.track._gaps.close_gaps_in_flow``), robust combination only
(``ptv.analysis.summary_period``), and both (``ptv.analysis.pair_analysis`` as the
pipeline runs it).  Per row: the period error against the synth's prescribed period
and the number of orbits the period rests on.
"""

import argparse

import numpy as np
import pandas as pd

from ptv.analysis import fit_orbit
from ptv.synth import make_scene
from ptv.synth._flow import follow_comoving
from ptv.synth._scene import _build_flow

FRACTIONS = (0.5, 0.6, 0.8)


def follow(flow, seeds, duration_s, n_steps):
    return np.arange(n_steps + 1) * (duration_s / n_steps), follow_comoving(flow, seeds, duration_s / n_steps, n_steps)


def loop_stats(t, x, y, T_true):
    """Spans, speed ratio (first full turn), true period from the turning angle, fit_orbit errors."""
    vx, vy = np.gradient(x, t), np.gradient(y, t)
    sp = np.hypot(vx, vy)
    # True period: times between crossings of the seed's x line in the seed's direction
    # (linear interpolation between samples).
    f = (x - x[0]) * np.sign(vx[0])
    k = np.nonzero((f[:-1] < 0) & (f[1:] >= 0))[0]
    tc = t[k] + (t[k + 1] - t[k]) * (-f[k]) / (f[k + 1] - f[k])
    tc = np.concatenate([[0.0], tc])
    T_meas = float(np.mean(np.diff(tc))) if len(tc) > 1 else np.nan
    one = t <= (T_meas if np.isfinite(T_meas) else t[-1])
    row = dict(x_span=x.max() - x.min(), y_span=y.max() - y.min(), y_mid=0.5 * (y.max() + y.min()),
               speed_ratio=sp[one].max() / max(sp[one].min(), 1e-12), speed_mm_s=np.median(sp) / 1000,
               T_ms=T_meas * 1e3, T_err=T_meas / T_true - 1 if T_true else np.nan)
    for f in FRACTIONS:
        errs = []
        for start in np.linspace(0, 1, 8, endpoint=False):
            sel = (t >= start * T_meas) & (t <= (start + f) * T_meas)
            if sel.sum() < 20:
                continue
            idx = np.nonzero(sel)[0][:: max(1, sel.sum() // 200)]
            r = fit_orbit(t[idx], x[idx], y[idx])
            errs.append(abs(r.period_s / T_meas - 1) if r else np.nan)
        row[f"fit{f}"] = np.nanmedian(errs) if np.isfinite(errs).any() else np.nan
        row[f"fail{f}"] = int(np.sum(~np.isfinite(errs)))
    return row


def synth_rows(d, n_seeds=6):
    scene = make_scene("cluster", d_rbc_um=d, v_rbc_mm_s=3.64)
    flow = _build_flow(scene)
    T = flow.vortex_periods_s[0]
    trail, lead = flow.cells
    # Seeds on the line x = x_c, z = 0, y > 0 across the trapped region.
    xs = np.linspace(flow._pairs[0].x_lo, flow._pairs[0].x_hi, 121)
    ys = np.linspace(0.05, flow.a - 0.05, 241)
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([X.ravel(), Y.ravel(), np.zeros(X.size)], -1)
    tr = flow.trapped(pts).reshape(X.shape)
    psi = flow.stream_function(pts).reshape(X.shape)
    i, j = np.unravel_index(np.argmax(np.where(tr, psi, -np.inf)), X.shape)
    ycol = Y[i][tr[i]]
    seeds_y = np.linspace(ycol.min(), Y[i, j], n_seeds + 1)[:-1]
    seeds = np.column_stack([np.full(n_seeds, X[i, j]), seeds_y, np.zeros(n_seeds)])
    t, path = follow(flow, seeds, 2.2 * T, 2400)
    rows = []
    for k in range(n_seeds):
        row = loop_stats(t, path[:, k, 0], path[:, k, 1], T)
        row.update(source=f"synth d={d:g}", seed=k, trapped=bool(flow.trapped(path[:, k]).all()))
        rows.append(row)
    return rows, T


def bim_rows(path):
    df = pd.read_parquet(path)
    rows = []
    for s, g in df.groupby("seed"):
        row = loop_stats(g.t_s.values, g.x_um.values, g.y_um.values, None)
        row.update(source="bim d=10 (u=1 mm/s)", seed=int(s), trapped=True)
        rows.append(row)
    return rows


def _render_pair(path, d, seed):
    from ptv.synth import cell_axis_extent, write_synthetic
    from ptv.synth._optics import Optics

    shape = (80, 1152)
    probe = make_scene("cluster", d_rbc_um=d, v_rbc_mm_s=3.64, frame_shape=shape)
    trail, lead = probe.cells
    cell_x = cell_axis_extent(lead)[1] - cell_axis_extent(trail)[0] + 1.0  # the pair starts in view
    scene = make_scene("cluster", d_rbc_um=d, v_rbc_mm_s=3.64, frame_shape=shape, cell_x_um=cell_x,
                       trapped_tracers=6, optics=Optics(flicker=0.03))
    write_synthetic(path, scene, 540, seed=seed)


def _degrade(tracks, rng, *, drop=0.13, cut_every=40):
    """Positions dropped at random and tracks cut at random (ids renumbered per piece)."""
    keep = rng.random(len(tracks)) >= drop
    out = tracks[keep].sort_values(["particle", "frame"], kind="stable").copy()
    new_track = np.r_[True, out["particle"].to_numpy()[1:] != out["particle"].to_numpy()[:-1]]
    cut = rng.random(len(out)) < 1.0 / cut_every
    out["particle"] = np.cumsum(new_track | cut)
    return out


def _chain(tracks, d, *, flow_gaps, robust):
    """The pair's period (s) and the orbits it rests on, with the old or new steps."""
    from ptv.analysis import orbit_periods, summary_period, trapped_tracers
    from ptv.track._gaps import close_gaps_in_flow
    from ptv.track._link import close_gaps, split_at_jumps

    cols = ["particle", "frame", "t_s", "x_gap_um", "y_gap_um"]
    gap = tracks[cols][tracks["pair"] >= 0].dropna(subset=["x_gap_um"])
    kw = dict(x="x_gap_um", y="y_gap_um", t="t_s", id="particle")
    inside = trapped_tracers(gap, half_gap_um=d / 2, min_points=2, min_extent_um=0.0, **kw)
    frag = gap[gap["particle"].isin(inside["particle"][inside["trapped"]])]
    if flow_gaps and robust:  # the pipeline's own chain
        from ptv.analysis import pair_analysis

        out = pair_analysis(tracks, d)
        res = out["period"]
        return res.period_s, res.n_orbits, int(out["orbits"]["success"].sum() + res.n_rejected)
    if flow_gaps:  # as pair_analysis: cut at jumps, join along the flow
        frag = split_at_jumps(frag, max_jump=0.25, x="x_gap_um", y="y_gap_um")
        joined = close_gaps_in_flow(frag, max_gap=90, x="x_gap_um", y="y_gap_um", radius=0.5, max_sigma=0.25,
                                    sigma_floor=0.05)
    else:
        joined = close_gaps(frag, max_gap=20, max_distance=0.5, x="x_gap_um", y="y_gap_um")
    joined = split_at_jumps(joined.drop(columns="n_fragments"), max_jump=0.25, x="x_gap_um", y="y_gap_um")
    gap = pd.concat([gap[~gap["particle"].isin(frag["particle"])], joined])
    sel = trapped_tracers(gap, half_gap_um=d / 2, **kw)
    orbits = orbit_periods(gap[gap["particle"].isin(sel["particle"][sel["trapped"]])], **kw)
    good = orbits[orbits["success"]]
    if robust:
        res = summary_period(good)
        return res.period_s, res.n_orbits, len(good)
    seen = good[good["fraction_observed"] >= 0.5]  # the former rule: the median of these
    return (float(np.median(seen["period_s"])) if len(seen) else None), len(seen), len(good)


def video_rows(directory, gaps, seeds):
    import tomllib
    from pathlib import Path

    from ptv import analyze_video

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    rows = []
    for d in gaps:
        for seed in seeds:
            path = directory / f"pair_d{d:g}_s{seed}.avi"
            if not path.exists():
                _render_pair(path, d, seed)
            T = tomllib.loads(path.with_suffix(".toml").read_text())["synthetic"]["vortex_period_s"]
            a = analyze_video(path, processes=1)
            rng = np.random.default_rng(seed)
            for tracks_name, tracks in (("as analysed", a.tracks), ("degraded", _degrade(a.tracks, rng))):
                row = dict(d_um=d, seed=seed, d_rbc_um=a.summary["d_rbc_um"], T_ms=T * 1e3, tracks=tracks_name)
                for name, flow_gaps, robust in (("before", False, False), ("gaps", True, False),
                                                ("robust", False, True), ("both", True, True)):
                    P, n_used, n_good = _chain(tracks, a.summary["d_rbc_um"], flow_gaps=flow_gaps, robust=robust)
                    row[f"{name}_err"] = (P / T - 1) if P is not None else np.nan
                    row[f"{name}_n"] = f"{n_used}/{n_good}"
                rows.append(row)
                print(" ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()),
                      flush=True)
    return pd.DataFrame(rows)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bim", default="/tmp/bimorb.parquet")
    ap.add_argument("--d", type=float, nargs="*", default=None)
    ap.add_argument("--videos", default=None, help="pair videos' folder: the tracks-to-period chain on them")
    ap.add_argument("--seeds", type=int, nargs="*", default=[1])
    args = ap.parse_args(argv)
    if args.videos:
        df = video_rows(args.videos, args.d or [6.0, 10.0, 16.0], args.seeds)
        with pd.option_context("display.width", 200, "display.max_columns", 30):
            print(df.to_string(index=False, float_format=lambda v: f"{v:+.3f}"))
        print("period error |err| <= 5 %:",
              {c: int((df[c].abs() <= 0.05).sum()) for c in ("before_err", "gaps_err", "robust_err", "both_err")},
              f"of {len(df)}")
        return
    args.d = args.d or [6.0, 10.0, 15.0]
    rows = []
    for d in args.d:
        r, T = synth_rows(d)
        print(f"d = {d:g} um: prescribed T = {T * 1e3:.2f} ms")
        rows += r
    try:
        rows += bim_rows(args.bim)
    except FileNotFoundError:
        print(f"(no bim traces at {args.bim})")
    df = pd.DataFrame(rows)
    cols = ["source", "seed", "trapped", "x_span", "y_span", "y_mid", "speed_ratio", "speed_mm_s", "T_ms", "T_err"]
    cols += [f"fit{f}" for f in FRACTIONS] + [f"fail{f}" for f in FRACTIONS]
    with pd.option_context("display.width", 200, "display.max_columns", 30):
        print(df[cols].to_string(index=False, float_format=lambda v: f"{v:.3f}"))
        print(df.groupby("source", sort=False)[cols[3:]].median().to_string(float_format=lambda v: f"{v:.3f}"))


if __name__ == "__main__":
    main()
