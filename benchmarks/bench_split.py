"""Close pairs of tracers the detector reports as one spot (issue 15), by the gate that kept the split from firing.

Run:  python benchmarks/bench_split.py [--cases a,b,...] [--frames N] [--set MODULE.NAME=VALUE]

Each case of ``benchmarks/bench_foreign.py`` is analysed as there (``ptv.analyze_video(
video, processes=1)``) with ``ptv.detect._fits._split_frames`` wrapped: per frame its
candidates before the split, the windows' chi-square, the frame's dispersion and sigma,
the score statistic of a second spot over every window (gate or not, and with no minimum
distance), the candidates on a blob, and the spots after the split.  A close pair is two
truth tracers in one frame, both visible and in focus (|z| < 1 um), 1-3 px apart; it is
"merged" when a detection after the split is within 1.5 px of both and no two
detections are each within 1 px of one of them.  Each merged pair is put in the first class that holds,
in the order of the split's gates:

* ``nocand``: no converged fit within 1.5 px of the pair's midpoint;
* ``blob``: the candidate is on a blob (a cell and its margin): no split tried;
* ``notall``: the frame's noise model and polarity allow no split (``_split_allowed``);
* ``disp``: the frame's lower-quartile chi-square per dof is above ``_MAX_SPLIT_DISPERSION``;
* ``chi``: the window's chi-square is within the gate (``_SPLIT_GATE`` sd of its dof);
* ``T``: the score statistic of a second spot stays below ``_SPLIT_T``; ``T_mind``: of
  those, would pass with no minimum distance from the fitted centre;
* ``undone``: a split was tried there but undone (its refit failed or did not explain
  the window) or the new spot landed elsewhere.

Columns per case: frames, close pairs per separation bin (1-1.5, 1.5-2, 2-2.5, 2.5-3 px)
as merged / all, then the classes of the merged ones (all bins), the median
chi-square gate statistic and T of the merged pairs' windows, and the frame's sigma
(median) against the truth's in-focus sigma.
"""

import argparse
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import ptv  # noqa: E402
import ptv.detect as detect  # noqa: E402
import ptv.detect._fits as fits_mod  # noqa: E402
import ptv.detect._locate_block as lb  # noqa: E402
from ptv.detect._mle import split_scan  # noqa: E402

BINS = [(1.0, 1.5), (1.5, 2.0), (2.0, 2.5), (2.5, 3.0)]
DEBUG = [8]
CLASSES = ["nocand", "blob", "notall", "disp", "chi", "T", "undone"]


class Recorder:
    """Wrappers around locate_block (its ``start``), _locate_batch (its frames ``ks``) and
    _split_frames (what the split saw and did)."""

    def __init__(self):
        self.start = 0
        self.ks = None
        self.frames = {}  # frame -> dict
        self.first_round = None

    def install(self):
        self._orig = (detect.locate_block, lb._locate_batch, lb._split_frames)
        o_block, o_batch, o_split = self._orig
        rec = self

        def block(frames, diameter, *, start=0, **k):
            rec.start = int(start)
            return o_block(frames, diameter, start=start, **k)

        def batch(blk, ks, *a, **k):
            rec.ks = list(ks)
            return o_batch(blk, ks, *a, **k)

        def split(fr, fits, chi, sig, *, sign, allowed, r, threshold, noise_model, saturation, fit_sigma,
                  max_iter, pairs=False, gate=None):
            rec.observe(fr, fits, sig, sign, allowed, noise_model, saturation)
            rec._orig_round.last = rec.first_round = None
            out = o_split(fr, fits, chi, sig, sign=sign, allowed=allowed, r=r, threshold=threshold,
                          noise_model=noise_model, saturation=saturation, fit_sigma=fit_sigma,
                          max_iter=max_iter, pairs=pairs, gate=gate)
            rec.after(out, allowed)
            last = rec.first_round  # (the first round's)
            if last is not None:
                for q, fl, lo in zip(last["parents"], last["failed"], last["lost"]):
                    t = fr.fi[q]
                    rec.frames[rec.start + rec.ks[t]]["fate"][q - fr.seg[t]] = (
                        "failed" if fl else ("unexpl" if lo else "kept"))
            return out

        o_round = fits_mod._split_round
        self._orig_round = o_round

        def split_round(*a, **k):
            out = o_round(*a, **k)
            if rec.first_round is None:
                rec.first_round = getattr(split_round, "last", None)
            return out

        detect.locate_block, lb._locate_batch, lb._split_frames = block, batch, split
        fits_mod._split_round = split_round

    def uninstall(self):
        detect.locate_block, lb._locate_batch, lb._split_frames = self._orig
        fits_mod._split_round = self._orig_round

    def observe(self, fr, fits, sig, sign, allowed, noise_model, saturation):
        win, wt, params, _, _, ok = fits
        pairs = fits_mod._segment_pairs(fr.cy, fr.cx, fr.seg, (win.shape[1] - 1) // 2)
        kw = dict(sign=sign, noise=noise_model, min_distance=max(fits_mod._SPLIT_MIN_DISTANCE,
                                                                   fits_mod._SPLIT_MIN_SIGMAS * sig))
        check = ok.copy()
        _, _, _, chi = split_scan(win, wt, params, pairs, fr.cy, fr.cx, gate=np.inf, check=check, **kw)
        dof = np.maximum(wt.sum(axis=(1, 2)) - 4.0, 1.0)
        n_fr = len(fr.seg) - 1
        quart, n_good = fits_mod._frame_quantile(chi, fr.fi, n_fr, fits_mod._DISP_QUANTILE)
        disp = np.where(n_good >= 5, np.maximum(quart, 1.0), 1.0)
        dw = disp[fr.fi]
        z = (chi * dof / dw - dof) / np.sqrt(2.0 * dof)
        T, px, py, _ = split_scan(win, wt, params, pairs, fr.cy, fr.cx, gate=-np.inf, check=check,
                                  dispersion=dw, **kw)
        kw0 = dict(kw, min_distance=0.0)
        T0, _, _, _ = split_scan(win, wt, params, pairs, fr.cy, fr.cx, gate=-np.inf, check=check,
                                 dispersion=dw, **kw0)
        off = fits_mod._off_blobs(fr)
        for t in range(n_fr):
            f = self.start + self.ks[t]
            a, b = fr.seg[t], fr.seg[t + 1]
            s = slice(a, b)
            self.frames[f] = dict(
                x=fr.cx[s] + params[s, 0], y=fr.cy[s] + params[s, 1], ok=ok[s].copy(), z=z[s], T=T[s], T0=T0[s],
                px=fr.cx[s] + px[s], py=fr.cy[s] + py[s], blob=(~off[s] if off is not None else np.zeros(b - a, bool)),
                fate={}, allowed=bool(allowed[t]), disp=float(disp[t]), sig=float(sig),
                sat=(np.any(win[s] >= saturation, axis=(1, 2)) if saturation is not None else np.zeros(b - a, bool)))

    def after(self, out, allowed):
        fr2, fits2, _, n_new, _ = out
        params, ok = fits2[2], fits2[5]
        for t in range(len(fr2.seg) - 1):
            f = self.start + self.ks[t]
            a, b = fr2.seg[t], fr2.seg[t + 1]
            d = self.frames[f]
            d["x2"] = fr2.cx[a:b] + params[a:b, 0]
            d["y2"] = fr2.cy[a:b] + params[a:b, 1]
            d["ok2"] = ok[a:b].copy()
            d["n_new"] = int(n_new[t])


def classify(rec, truth, final):
    """Close pairs per bin (merged, all), classes of the merged, their z and T."""
    tr = truth["tracers"]
    t = tr[tr["visible"] & (tr["z_um"].abs() < 1.0)]
    allp = np.zeros(len(BINS), int)
    merged = np.zeros(len(BINS), int)
    cls = dict.fromkeys(CLASSES, 0)
    n_tmind = 0
    zs, Ts, sigs = [], [], []
    fate = dict(failed=0, unexpl=0, kept=0, none=0)
    for f, g in t.groupby("frame"):
        f = int(f)
        xy = g[["x", "y"]].to_numpy(float)
        if len(xy) < 2:
            continue
        prs = cKDTree(xy).query_pairs(3.0, output_type="ndarray")
        if not len(prs):
            continue
        det = final.get(f, np.zeros((0, 2)))
        d = rec.frames.get(f)
        for i, j in prs:
            sep = float(np.hypot(*(xy[i] - xy[j])))
            k = np.searchsorted([b for _, b in BINS], sep, side="right")
            if sep < 1.0 or k >= len(BINS):
                continue
            allp[k] += 1
            if len(det) == 0:
                continue
            di = np.hypot(*(det - xy[i]).T)
            dj = np.hypot(*(det - xy[j]).T)
            both = (di <= 1.5) & (dj <= 1.5)
            ni, nj = np.flatnonzero(di <= 1.0), np.flatnonzero(dj <= 1.0)
            own = len(ni) and len(nj) and (len(np.union1d(ni, nj)) >= 2)
            if not both.any() or own:
                continue
            merged[k] += 1
            mid = 0.5 * (xy[i] + xy[j])
            c = None
            if d is None:
                c = "notall"
            else:
                dm = np.hypot(d["x"] - mid[0], d["y"] - mid[1])
                dm[~d["ok"]] = np.inf
                q = int(np.argmin(dm)) if len(dm) else -1
                if q < 0 or dm[q] > 1.5:
                    c = "nocand"
                else:
                    zs.append(d["z"][q])
                    Ts.append(d["T"][q])
                    sigs.append(d["sig"])
                    if d["blob"][q]:
                        c = "blob"
                    elif not d["allowed"] or d["sat"][q]:
                        c = "notall"
                    elif d["disp"] > fits_mod._MAX_SPLIT_DISPERSION:
                        c = "disp"
                    elif d["z"][q] < fits_mod._SPLIT_GATE:
                        c = "chi"
                    elif d["T"][q] <= fits_mod._SPLIT_T:
                        c = "T"
                        n_tmind += d["T0"][q] > fits_mod._SPLIT_T
                    else:
                        c = "undone"
                        fate[d["fate"].get(q, "none")] += 1
                        if DEBUG and d["fate"].get(q) == "kept" and DEBUG[0] > 0:
                            DEBUG[0] -= 1
                            near = np.hypot(det[:, 0] - mid[0], det[:, 1] - mid[1]) < 3
                            print(f"f{f} sep {sep:.2f} truth {xy[i].round(2)} {xy[j].round(2)} before "
                                  f"{np.c_[d['x'], d['y']][q].round(2)} T {d['T'][q]:.1f} at ({d['px'][q]},{d['py'][q]}) "
                                  f"after {det[near].round(2).tolist()}")
            cls[c] += 1
    return allp, merged, cls, n_tmind, zs, Ts, sigs, fate


def main(argv=None):
    from bench_foreign import CASES, written_case

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default="base,train-3,enter,100x-0.15um,d6-T25,fluorescence")
    ap.add_argument("--frames", type=int, default=270)
    ap.add_argument("--set", action="append", default=[], metavar="MODULE.NAME=VALUE")
    args = ap.parse_args(argv)
    from bench_recall_loss import apply_sets

    apply_sets(ap, args.set)
    names = args.cases.split(",")
    unknown = sorted(set(names) - set(CASES))
    if unknown:
        ap.error(f"unknown case {unknown[0]!r}")
    bins = " ".join(f"{f'{a:g}-{b:g}':>9s}" for a, b in BINS)
    print(f"{'case':20s} {bins} | " + " ".join(f"{c:>6s}" for c in CLASSES)
          + f" {'Tmind':>5s} {'z_med':>6s} {'T_med':>6s} {'sig':>5s} {'sig_t':>5s} {'time':>5s}")
    workdir = Path(tempfile.mkdtemp(prefix="bench_split."))
    for name in names:
        t1 = time.perf_counter()
        scene, truth, path, _ = written_case(name, args.frames, workdir)
        video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
        rec = Recorder()
        rec.install()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                res = ptv.analyze_video(video, processes=1)
        finally:
            rec.uninstall()
        # the detections after the split, per frame (before the cells' and the stale filters)
        final = {f: np.column_stack([d["x2"][d["ok2"]], d["y2"][d["ok2"]]]) for f, d in rec.frames.items()
                 if "x2" in d}
        allp, merged, cls, n_tmind, zs, Ts, sigs, fate = classify(rec, truth, final)
        med = (lambda v: f"{np.median(v):6.2f}" if len(v) else f"{'-':>6s}")
        sig_t = 0.17 / scene.um_per_px
        print(f"{name:20s} " + " ".join(f"{f'{m}/{a}':>9s}" for m, a in zip(merged, allp)) + " | "
              + " ".join(f"{cls[c]:6d}" for c in CLASSES)
              + f" {n_tmind:5d} {med(zs)} {med(Ts)} {med(sigs)[1:]:>5s} {sig_t:5.2f} "
              f"{time.perf_counter() - t1:5.0f}  undone: " + " ".join(f"{k} {v}" for k, v in fate.items()), flush=True)
        del res


if __name__ == "__main__":
    main()
