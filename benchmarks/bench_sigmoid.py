"""Sigmoid fits: ptv.analysis.fit_sigmoid against the former three-start MINPACK fit.

The former fit (a frozen copy below, ``minpack_fit_sigmoid``: three
``scipy.optimize.least_squares(method="lm")`` starts) and the current one (a
variable-projection grid plus a compiled Levenberg-Marquardt polish) are timed side by
side in the same run, alternating, best of ``--repeats``, on

(a) synthetic tracks like the pipeline's (15-400 samples at 9000 fps): logistic steps
    with widths from 0.02 sample spacings to half the window, centres from before to
    after the window, noise from none to the amplitude, plus flat noise, constants,
    ramps and outliers;
(b) the co-moving tracks (>= 15 points) of the bundled croissant sample
    (``ptv.analyze_video``), i.e. what the pipeline fits.

For each set it prints the time per fit of both, their ratio, the success agreement,
the least-squares costs (wherever the former fit succeeded the current cost should not
be higher, to 1e-9 relative; counted apart where its fit was resolved: a width of a
sample spacing or more and a centre known to better than the window) and the
parameter differences in standard errors; for (b) also the ``sigmoid_fits`` table
against the former per-group loop.

    python benchmarks/bench_sigmoid.py [--cases 400] [--repeats 3] [--no-video]
    python benchmarks/bench_sigmoid.py --against OLD_DIR   # the kernels of OLD_DIR/ptv against these

``--against``: the fit's kernels (``_fit_scaled`` on the scaled inputs fit_sigmoid gives
it, ``_jacobian`` at its end point) and the whole ``fit_sigmoid``, OLD_DIR's
ptv/analysis/_sigmoid.py (e.g. numba's, before the Cython port) against this one, on the
synthetic tracks, taking turns, best of ``--repeats``; and whether all their outputs are
identical.

Measured (2026-12-24, 09:28 UTC, load 4.5: two helpers' jobs; ``--against`` a copy of
56b9958, numba's kernels, ``--repeats 3``): 400 synthetic tracks, 349 kernel calls;
``_fit_scaled`` 534 ms (numba) against 465 ms (Cython, 0.87x), ``_jacobian`` 2.4 against
3.8 ms (1.54x: 349 calls of a few microseconds, the call overhead), ``fit_sigmoid`` 611
against 590 ms (0.97x); all outputs identical.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from scipy import optimize, special

from ptv.analysis import SigmoidFit, fit_sigmoid, sigmoid
from ptv.analysis._fitting import covariance_from_jacobian

_NAMES = ("offset", "amplitude", "centre", "width")
FPS = 9000.0


def minpack_fit_sigmoid(t_s, v_mm_s, *, sigma=None, min_points=6, max_width_fraction=0.25):
    """The fit_sigmoid of ptv 1b49aef (three MINPACK starts), frozen for comparison."""
    t = np.asarray(t_s, dtype=float).ravel()
    v = np.asarray(v_mm_s, dtype=float).ravel()
    s = np.ones_like(v) if sigma is None else np.broadcast_to(np.asarray(sigma, float), v.shape)
    ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(s)
    t, v, s = t[ok], v[ok], s[ok]
    order = np.argsort(t, kind="stable")
    t, v, s = t[order], v[order], s[order]
    base = dict(n_points=int(t.size), t_s=t, v=v)
    if t.size < max(min_points, 5):
        return SigmoidFit(False, f"too few finite points ({t.size})", **base)
    if np.any(s <= 0):
        return SigmoidFit(False, "non-positive sigma", **base)
    span = float(t[-1] - t[0])
    if not span > 0:
        return SigmoidFit(False, "zero time span", **base)
    w = 1.0 / s
    t0 = 0.5 * (t[0] + t[-1])
    scale_v = float(np.std(v)) or 1.0
    n_edge = max(2, t.size // 5)
    lo_v, hi_v = float(np.median(v[:n_edge])), float(np.median(v[-n_edge:]))
    dt_min = float(np.min(np.diff(t)[np.diff(t) > 0])) if np.any(np.diff(t) > 0) else span
    tau = (t - t0) / span
    ws = w * scale_v
    vs = v / scale_v

    def inv_width(p):
        return np.exp(-np.clip(p[3], -50.0, 50.0))

    def resid(p):
        return (p[0] + p[1] * special.expit((tau - p[2]) * inv_width(p)) - vs) * ws

    def jac(p):
        z = (tau - p[2]) * inv_width(p)
        e = special.expit(z)
        de = e * (1.0 - e)
        return np.stack([ws, e * ws, -p[1] * de * inv_width(p) * ws, -p[1] * de * z * ws], axis=1)

    best = None
    log_w_min = np.log(0.05 * dt_min / span)
    for c0 in (-0.25, 0.0, 0.25):
        p0 = [lo_v / scale_v, (hi_v - lo_v) / scale_v, c0, np.log(0.05)]
        try:
            sol = optimize.least_squares(resid, p0, jac=jac, method="lm")
        except (ValueError, np.linalg.LinAlgError):
            continue
        if not (sol.success and np.all(np.isfinite(sol.x))):
            continue
        if sol.x[3] < log_w_min or abs(sol.x[2]) > 2.0:
            continue
        if best is None or sol.cost < best.cost:
            best = sol
    if best is None:
        return SigmoidFit(False, "the least-squares fit did not converge to a transition", **base)
    cov = covariance_from_jacobian(best.jac, best.fun, absolute_sigma=sigma is not None)
    pv = best.x.copy()
    pv[3] = np.exp(pv[3])
    if cov is not None:
        g = np.diag([1.0, 1.0, 1.0, pv[3]])
        cov = g @ cov @ g.T
    scales = np.array([scale_v, scale_v, span, span])
    par = pv * scales + np.array([0.0, 0.0, t0, 0.0])
    rms = float(np.sqrt(np.mean((v - sigmoid(t, *par)) ** 2)))
    base.update(dict(zip(_NAMES, (float(p) for p in par))), rms=rms)
    if cov is None:
        return SigmoidFit(False, "no transition (parameters not determined: singular covariance)",
                          **base)
    cov = cov * np.outer(scales, scales)
    err = np.sqrt(np.diag(cov))
    base.update({f"{k}_stderr": float(e) for k, e in zip(_NAMES, err)}, cov=cov)
    if not abs(par[1]) >= 3.0 * err[1]:
        return SigmoidFit(False, "no transition (amplitude below 3 standard errors)", **base)
    if not t[0] <= par[2] <= t[-1]:
        return SigmoidFit(False, "transition centre outside the observed times", **base)
    if par[3] > max_width_fraction * span:
        return SigmoidFit(False, "transition wider than the observed window allows", **base)
    return SigmoidFit(True, "", **base)


def groupby_sigmoid_fits(tracks, fit, t="t_s", v="vx_rel_mm_s", id="particle"):
    """The former sigmoid_fits table loop (one pandas group per track), frozen."""
    rows = []
    for pid, g in tracks.groupby(id, sort=False):
        f = fit(g[t].to_numpy(float), g[v].to_numpy(float))
        rows.append([pid, bool(f), f.reason, f.offset, f.offset_stderr, f.amplitude,
                     f.amplitude_stderr, f.centre, f.centre_stderr, f.width, f.width_stderr,
                     f.n_points, f.rms])
    return rows


def synthetic_tracks(n_cases, rng):
    """``(kind, t_s, v_mm_s)`` tracks like the pipeline's: 15-400 samples at FPS."""
    kinds = ["sigmoid"] * 6 + ["flat", "constant", "ramp", "outliers"]
    out = []
    for _ in range(n_cases):
        kind = kinds[rng.integers(len(kinds))]
        n = int(rng.integers(15, 401))
        frames = np.arange(int(n * rng.uniform(1.0, 1.3)))
        frames = np.sort(rng.choice(frames, n, replace=False))  # missed detections: gaps
        t = frames / FPS
        span = t[-1] - t[0]
        amp = rng.choice([-1.0, 1.0]) * rng.uniform(0.2, 3.0)
        offset = rng.uniform(-2.0, 2.0)
        width = np.exp(rng.uniform(np.log(0.02 / FPS), np.log(0.5 * span)))
        centre = t[0] + rng.uniform(-0.1, 1.1) * span
        noise = abs(amp) * np.exp(rng.uniform(np.log(1e-3), np.log(1.0))) * (rng.random() > 0.05)
        if kind == "flat":
            v = offset + 0.05 * rng.standard_normal(n)
        elif kind == "constant":
            v = np.full(n, offset)
        elif kind == "ramp":
            v = offset + amp * (t - t[0]) / span + noise * rng.standard_normal(n)
        else:
            v = sigmoid(t, offset, amp, centre, width) + noise * rng.standard_normal(n)
            if kind == "outliers":
                k = rng.integers(1, 4)
                v[rng.choice(n, k, replace=False)] += rng.choice([-1, 1], k) * 5 * abs(amp)
        out.append((kind, t, v))
    return out


def video_tracks():
    """The co-moving tracks of >= 15 points of the croissant sample, as the pipeline fits them."""
    import ptv

    path = Path(__file__).resolve().parents[1] / "sample_videos" / "croissant.avi"
    tracks = ptv.analyze_video(path).tracks.dropna(subset=["vx_rel_mm_s"])
    tracks = tracks[tracks.groupby("particle")["t_s"].transform("size") >= 15]
    cases = [("video", g["t_s"].to_numpy(float), g["vx_rel_mm_s"].to_numpy(float))
             for _, g in tracks.groupby("particle", sort=False)]
    return tracks, cases


def compare_tables(tracks, repeats):
    """sigmoid_fits on the whole table against the former per-group loop and fit."""
    from ptv.analysis import sigmoid_fits

    sigmoid_fits(tracks)
    times = {"old": np.inf, "new": np.inf}
    for _ in range(repeats):
        for key, fn in (("old", lambda: groupby_sigmoid_fits(tracks, minpack_fit_sigmoid)),
                        ("new", lambda: sigmoid_fits(tracks))):
            start = time.perf_counter()
            fn()
            times[key] = min(times[key], time.perf_counter() - start)
    n = tracks["particle"].nunique()
    print(f"  sigmoid_fits table of {n} tracks: old (groupby + MINPACK) {times['old'] * 1e3:.1f} ms,"
          f" new {times['new'] * 1e3:.1f} ms, speed-up {times['old'] / times['new']:.1f}x")


def chi2(f, t, v):
    return float(np.sum((v - sigmoid(t, *f.params)) ** 2)) if np.all(np.isfinite(f.params)) else np.inf


def compare(name, cases, repeats, max_shown=4):
    times = {"old": np.inf, "new": np.inf}
    fits = {}
    fit_sigmoid(*cases[0][1:])  # first call outside the timing
    for _ in range(repeats):
        for key, fn in (("old", minpack_fit_sigmoid), ("new", fit_sigmoid)):
            start = time.perf_counter()
            res = [fn(t, v) for _, t, v in cases]
            times[key] = min(times[key], (time.perf_counter() - start) / len(cases))
            fits[key] = res
    old_ok = np.array([bool(f) for f in fits["old"]])
    new_ok = np.array([bool(f) for f in fits["new"]])
    c_old = np.array([chi2(f, t, v) for f, (_, t, v) in zip(fits["old"], cases)])
    c_new = np.array([chi2(f, t, v) for f, (_, t, v) in zip(fits["new"], cases)])
    # "to rounding": 1e-9 of the cost, or of the data's sum of squares for exact fits
    ss = np.array([float(np.sum((v - v.mean()) ** 2)) for _, t, v in cases])
    worse = old_ok & (c_new > c_old * (1 + 1e-9) + 1e-12 * ss)
    # old successes with a resolved width (a sample spacing or more) and a centre known
    # to better than the window, i.e. not a sharp step with undetermined centre
    resolved = np.array([bool(f) and f.width >= np.median(np.diff(t)) and f.centre_stderr < t[-1] - t[0]
                         for f, (_, t, _) in zip(fits["old"], cases)])
    better = np.isfinite(c_old) & (c_new < c_old * (1 - 1e-6) - 1e-12 * ss)
    print(f"\n{name}: {len(cases)} tracks")
    print(f"  time per fit   old {times['old'] * 1e3:8.3f} ms   new {times['new'] * 1e3:8.3f} ms"
          f"   speed-up {times['old'] / times['new']:.1f}x")
    print(f"  success        both {np.sum(old_ok & new_ok)}, old only {np.sum(old_ok & ~new_ok)},"
          f" new only {np.sum(~old_ok & new_ok)}, neither {np.sum(~old_ok & ~new_ok)}")
    print(f"  cost           new higher where old succeeded: {int(worse.sum())}"
          f" (where its fit was resolved, width >= 1 sample spacing: {int((worse & resolved).sum())} of"
          f" {int(resolved.sum())}); new lower by > 1e-6: {int(better.sum())}"
          f" (of which old succeeded {int((better & old_ok).sum())})")
    print(f"  success of resolved old fits: new agrees on {int((resolved & new_ok).sum())} of {int(resolved.sum())}")
    both = old_ok & new_ok
    if both.any():
        for k in _NAMES:
            a = np.array([getattr(f, k) for f in fits["old"]])[both]
            b = np.array([getattr(f, k) for f in fits["new"]])[both]
            e = np.array([getattr(f, k + "_stderr") for f in fits["new"]])[both]
            print(f"  {k:<10}     |new - old| / stderr where both succeeded: median {np.median(np.abs(b - a) / e):.1e},"
                  f" max {np.max(np.abs(b - a) / e):.1e}")
    for i in np.flatnonzero(old_ok != new_ok)[:max_shown]:
        print(f"    {cases[i][0]:<9} n={cases[i][1].size:3d}  old: {fits['old'][i]!r}\n"
              f"{'':20} new: {fits['new'][i]!r}")
    return fits


def against(old_dir, cases, repeats):
    """The kernels and fit_sigmoid of ``old_dir``'s _sigmoid against this one's, on ``cases``."""
    import importlib.util

    from ptv.analysis import _sigmoid as new

    # in the package ptv.analysis, so that its relative imports (._fitting) resolve
    spec = importlib.util.spec_from_file_location("ptv.analysis._sigmoid_old",
                                                  Path(old_dir) / "ptv/analysis/_sigmoid.py")
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    inputs, ends = [], []
    real = new._fit_scaled

    def capture(*args):
        out = real(*args)
        inputs.append(args)
        ends.append(out[0] if np.all(np.isfinite(out[0])) else out[1])
        return out

    new._fit_scaled = capture
    try:
        for _, t, v in cases:
            new.fit_sigmoid(t, v)
    finally:
        new._fit_scaled = real
    for mod in (old, new):  # numba's (cached on disk) compiled outside the timing
        mod.fit_sigmoid(*cases[0][1:])
        mod._jacobian(*inputs[0][:3], ends[0])
    jobs = {"_fit_scaled": lambda mod: [mod._fit_scaled(*a) for a in inputs],
            "_jacobian": lambda mod: [mod._jacobian(*a[:3], p) for a, p in zip(inputs, ends)],
            "fit_sigmoid": lambda mod: [mod.fit_sigmoid(t, v).params for _, t, v in cases]}
    print(f"{len(cases)} synthetic tracks ({len(inputs)} kernel calls), best of {repeats}, old = {old_dir}")
    print(f"  {'':12} {'old ms':>9} {'new ms':>9} {'new/old':>8}  outputs identical")
    for name, job in jobs.items():
        best = {"old": np.inf, "new": np.inf}
        outs = {}
        for r in range(repeats):
            for key, mod in (("old", old), ("new", new))[:: -1 if r % 2 else 1]:
                start = time.perf_counter()
                outs[key] = job(mod)
                best[key] = min(best[key], time.perf_counter() - start)
        flat = [[np.concatenate([np.ravel(x) for x in (o if isinstance(o, tuple) else (o,))]) for o in outs[k]]
                for k in ("old", "new")]
        same = all(np.array_equal(a, b, equal_nan=True) for a, b in zip(*flat))
        print(f"  {name:12} {best['old'] * 1e3:9.2f} {best['new'] * 1e3:9.2f} {best['new'] / best['old']:8.2f}  {same}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", type=int, default=400)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--no-video", action="store_true")
    ap.add_argument("--against", metavar="OLD_DIR", help="time the fit's kernels against OLD_DIR/ptv's instead")
    args = ap.parse_args()
    if args.against:
        against(args.against, synthetic_tracks(args.cases, np.random.default_rng(args.seed)), args.repeats)
        return
    compare("(a) synthetic tracks", synthetic_tracks(args.cases, np.random.default_rng(args.seed)),
            args.repeats)
    if not args.no_video:
        tracks, cases = video_tracks()
        compare("(b) croissant sample, co-moving tracks", cases, args.repeats, max_shown=len(cases))
        compare_tables(tracks, args.repeats)


if __name__ == "__main__":
    main()
