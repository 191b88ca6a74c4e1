"""Record the numba kernels' outputs that tests/test_native_kernels.py compares the
compiled (Cython) kernels with: ``tests/data/native_kernels.npz``.

Run once, from outside any repository directory, against the numba code of main
(56b9958, before the kernels were ported)::

    git -C /work/main worktree add /tmp/native-a/old 56b9958
    cd /tmp && PYTHONPATH=/tmp/native-a/old python /work/wt/native-a/tests/data/make_native_kernels.py OUT.npz

Two kinds of calls per kernel: those of the main job (``analyze_video`` on the first
80 frames of the cluster sample, one process: a few calls per kernel, spread over the
run; each replaced by a smaller call of the kernel on its data, see ``_reduced``), and hand-made edge cases (empty and one-element inputs, NaNs where the kernel
may see them, the dtypes the pipeline passes).  Each call is stored with its inputs,
its outputs and its array arguments after the call (the kernels that write into
their arguments).
"""

import hashlib
import json
import sys

import numpy as np

KERNELS = [
    "ptv.detect.cells.axial:_axis_edges",
    "ptv.detect.cells.axial:_band_profile",
    "ptv.detect.cells.axial:_find_peaks",
    "ptv.detect.cells.segment:_big_components",
    "ptv.detect.cells.segment:_flatfield",
    "ptv.detect.cells.segment:_ratio_at",
    "ptv.detect.cells.segment:_clip_count",
    "ptv.detect.cells.segment:_clipped_ratio",
    "ptv.detect.cells.segment:_threshold",
    "ptv.detect.cells.dimple:_cusp_model",
    "ptv.detect.cells.measure:_bilinear2",
    "ptv.detect.cells.measure:_mirror_asymmetry",
    "ptv.detect.cells.measure:_moments",
    "ptv.detect._background:_sorted_mad",
    "ptv.detect._background:_count_beyond",
    "ptv.detect._background:_window_median",
    "ptv.detect._noise:_clipped_pass",
]
MAX_RECORDED = 6  # calls of the main job kept per kernel (spread: every 1st, 2nd, 4th, ... call)


def _kind(v):
    if v is None:
        return "x"
    if isinstance(v, np.ndarray):
        return "a"
    if isinstance(v, (bool, np.bool_)) and not isinstance(v, np.generic):
        return "b"
    if isinstance(v, np.generic):
        return "n"
    if isinstance(v, int):
        return "i"
    if isinstance(v, float):
        return "f"
    raise TypeError(type(v))


class Store:
    """The calls, each array stored once (by content: a video's background is an argument
    of every frame's call)."""

    def __init__(self):
        self.arrays = {}
        self.names = {}
        self.meta = []

    def _put(self, a):
        a = np.asarray(a)
        key = (hashlib.sha1(a.tobytes()).hexdigest(), a.dtype.str, a.shape)
        if key not in self.names:
            self.names[key] = f"a{len(self.names)}"
            self.arrays[self.names[key]] = a
        return self.names[key]

    def add(self, key, args, out, post):
        kinds = [_kind(a) for a in args]
        outs = out if isinstance(out, tuple) else (out,)
        self.meta.append({"kernel": key, "args": kinds,
                          "readonly": [bool(isinstance(a, np.ndarray) and not a.flags.writeable) for a in args],
                          "tuple": isinstance(out, tuple), "outs": [_kind(o) for o in outs],
                          "in": [self._put(a) if k != "x" else None for a, k in zip(args, kinds)],
                          "post": [self._put(p) if k == "a" else None for p, k in zip(post, kinds)],
                          "out": [self._put(o) if o is not None else None for o in outs]})

    def call(self, key, fn, *args):
        before = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in args)
        for b, a in zip(before, args):
            if isinstance(a, np.ndarray) and not a.flags.writeable:
                b.flags.writeable = False
        out = fn(*args)
        post = [a.copy() if isinstance(a, np.ndarray) else None for a in args]
        outs = tuple(o.copy() if isinstance(o, np.ndarray) else o for o in out) if isinstance(out, tuple) else (
            out.copy() if isinstance(out, np.ndarray) else out)
        self.add(key, before, outs, post)
        return out

    def save(self, path):
        np.savez_compressed(path, meta=np.array(json.dumps(self.meta)), **self.arrays)


def _c(a, readonly_like=None):
    a = np.ascontiguousarray(a).copy()
    if readonly_like is not None and not readonly_like.flags.writeable:
        a.flags.writeable = False
    return a


def _boxed(image, rows, cols):
    """``image`` zeroed outside rows[0]..rows[1], cols[0]..cols[1] (what a kernel reads)."""
    out = np.zeros_like(image)
    r0, r1 = max(int(rows[0]), 0), min(int(rows[1]) + 1, image.shape[0])
    c0, c1 = max(int(cols[0]), 0), min(int(cols[1]) + 1, image.shape[1])
    out[r0:r1, c0:c1] = image[r0:r1, c0:c1]
    return out


def _band_box(image, line, xs, half):
    rows, cols = image.shape
    r = np.clip(np.concatenate([line - half, line + half]), 0, rows - 1)
    c = np.clip(xs, 0, cols - 1)
    return _boxed(image, (np.floor(r.min()), np.floor(r.max()) + 1), (np.floor(c.min()), np.floor(c.max()) + 1))


def _reduced(name, args):
    """A smaller call of the same kernel on a real call's data (the npz stays small): the
    per-pixel kernels on every 64th pixel or 16th column, the per-cell ones with the image
    zeroed outside what they read.  None: the call as it is."""
    a = list(args)
    every = slice(None, None, 64)
    if name == "_clipped_pass":
        return (_c(a[0][:, every]), _c(a[1][:, every]), a[2], _c(a[3][every]), _c(a[4][every]),
                _c(a[5][every]), _c(a[6][every]), _c(a[7][every]))
    if name == "_count_beyond":
        return (_c(a[0][:, every]), a[1], _c(a[2][every]), _c(a[3][every]), a[4], _c(a[5][every]),
                _c(a[6][every]), a[7])
    if name in ("_sorted_mad", "_window_median"):
        return (_c(a[0][every]), _c(a[1][every]), *a[2:])
    cols = slice(None, None, 16)
    if name == "_flatfield":
        return (_c(a[0][:, cols]), _c(a[1][:, cols], a[1]), _c(a[2][:, cols], a[2]), *a[3:7], _c(a[7][:, cols]),
                _c(a[8][:, cols]))
    if name == "_threshold":
        return (_c(a[0][:, cols]), a[1], _c(a[2][:, cols], a[2]), _c(a[3][:, cols]))
    if name == "_clip_count":
        return (_c(a[0][:, cols]), _c(a[1][:, cols], a[1]), a[2])
    if name == "_ratio_at":
        raw = np.zeros_like(a[0])
        raw[a[1]] = a[0][a[1]]
        return (raw, *a[1:])
    if name == "_band_profile":
        return (_band_box(a[0], a[1], a[2], a[3]), *a[1:])
    if name == "_axis_edges":
        return (a[0], _band_box(a[1], a[4], a[5], 3 * a[6]), *a[2:])
    if name == "_moments":
        return (a[0], a[1], _boxed(a[2], (a[0].min(), a[0].max()), (a[1].min(), a[1].max())))
    return None


def _kernel(key):
    import importlib

    mod, name = key.split(":")
    return getattr(importlib.import_module(mod), name)


def record_main_job(store):
    """Patch the kernels where the pipeline looks them up, run the main job on 80 frames."""
    import ptv
    from ptv._compile import ensure_compiled

    import ptv._compile

    ensure_compiled()  # before the patches (it looks the kernels up by name); then a no-op
    ptv._compile._load = lambda key, sig: True
    originals = {key: _kernel(key) for key in KERNELS}
    counts = {key: 0 for key in KERNELS}
    kept = {key: 0 for key in KERNELS}

    def recorder(key, fn):
        def call(*args):
            counts[key] += 1
            n = counts[key]
            if kept[key] < MAX_RECORDED and (n & (n - 1)) == 0:  # calls 1, 2, 4, 8, ...
                kept[key] += 1
                small = _reduced(key.split(":")[1], args)
                if small is None:
                    return store.call(key, fn, *args)
                store.call(key, fn, *small)
            return fn(*args)
        return call

    for key, fn in originals.items():
        wrapped = recorder(key, fn)
        for mod in list(sys.modules.values()):
            if getattr(mod, "__name__", "").startswith("ptv"):
                for attr, val in list(vars(mod).items()):
                    if val is fn:
                        setattr(mod, attr, wrapped)
    video = ptv.open_video(_sample())
    ptv.analyze_video(video[:80] if hasattr(video, "__getitem__") else video, processes=1)
    print({k.split(":")[1]: (counts[k], kept[k]) for k in KERNELS})


def _sample():
    from pathlib import Path

    import ptv

    return Path(ptv.__file__).resolve().parents[1] / "sample_videos" / "cluster.avi"


def record_edge_cases(store):
    rng = np.random.default_rng(14)
    k = {key.split(":")[1]: (key, _kernel(key)) for key in KERNELS}

    def call(name, *args):
        key, fn = k[name]
        return store.call(key, fn, *args)

    # _band_profile, _find_peaks: one column, a line outside the image, NaN, float64 image
    img = rng.random((12, 20)).astype(np.float32)
    call("_band_profile", img, np.array([-3.0]), np.array([25.0]), 2)
    call("_band_profile", img, np.array([5.5, np.nan, 30.0]), np.array([1.25, 2.0, -1.0]), 0)
    call("_band_profile", img, np.empty(0), np.empty(0), 1)
    call("_band_profile", rng.random((12, 20)), rng.uniform(-2, 14, 15), rng.uniform(-2, 22, 15), 1)
    for x in (np.empty(0), np.array([1.0]), np.array([0.0, 1.0, 0.0]), np.array([0.0, 2.0, 2.0, 2.0, 0.0, 1.0, 0.5]),
              rng.normal(size=60).cumsum(), np.array([0.0, 1.0, np.nan, 3.0, 1.0, 0.0])):
        call("_find_peaks", x, 0.1, 0.2, 3)
    # _axis_edges: cells as in tests/test_cells_kernels.py, a cell off the line, one column
    rows, cols = 40, 90
    yy, xx = np.mgrid[0:rows, 0:cols]
    for t in range(40):
        xc, yc = rng.uniform(20, 70), rng.uniform(12, 28)
        a, b = rng.uniform(5, 18), rng.uniform(4, 12)
        e = np.sqrt(((xx - xc) / a) ** 2 + ((yy - yc) / b) ** 2)
        signed = (rng.uniform(0, 0.3) * (e <= 1) + rng.uniform(0, 0.5) * np.exp(-0.5 * ((e - 1) * a / 1.2) ** 2)
                  + rng.normal(0, rng.uniform(0.002, 0.05), e.shape)).astype(np.float32)
        own_full = e <= 1.0 + rng.uniform(0, 0.15)
        x0, x1 = int(xx[own_full].min()), int(xx[own_full].max())
        c0, c1 = max(x0 - 10, 0), min(x1 + 11, cols)
        own = np.ascontiguousarray(own_full[:, c0:c1])
        xs = np.arange(max(x0 - 8, 0), min(x1 + 9, cols), dtype=float)
        off = rng.uniform(-3, 3) if t % 10 else 25.0  # every 10th: the line misses the cell
        line = np.ascontiguousarray(yc + off + rng.normal(0, 0.03) * (xs - xc))
        half = int(rng.integers(0, 3))
        noise, mean_c = rng.uniform(0.001, 0.03), float(rng.uniform(0.0, 0.3))
        if t == 7:
            noise = float("nan")  # sig_px may be NaN (measure._measure)
        clip = (-np.inf, np.inf) if t % 3 else tuple(float(v) for v in np.sort(rng.uniform(x0 - 5, x1 + 5, 2)))
        if t == 5:
            xs, line = xs[:1].copy(), line[:1].copy()
        prof = k["_band_profile"][1](signed, line, xs, half)
        call("_axis_edges", prof, signed, own, c0, line, xs, half, noise, mean_c, float(clip[0]), float(clip[1]))
    # _big_components: empty, one pixel, noise, rings (holes), words or none
    from ptv.detect.cells.segment import _NO_WORDS

    for shape, kind in (((0, 8), "z"), ((1, 1), "one"), ((5, 16), "z"), ((24, 64), "noise"), ((30, 37), "noise"),
                        ((40, 64), "rings"), ((33, 48), "rings")):
        if kind == "z":
            m = np.zeros(shape, np.uint8)
        elif kind == "one":
            m = np.ones(shape, np.uint8)
        elif kind == "noise":
            m = (rng.random(shape) < 0.5).astype(np.uint8)
        else:
            e = np.hypot(*(np.mgrid[0:shape[0], 0:shape[1]] - np.array(shape)[:, None, None] / 2.0))
            m = (((e > 4) & (e < 9)) | ((e > 12) & (e < 14)) | (rng.random(shape) < 0.05)).astype(np.uint8)
        for fill in (False, True):
            for min_area in (1.0, 5.0, 20.5):
                words = m.view(np.uint64) if shape[1] % 8 == 0 and shape[0] > 0 else _NO_WORDS
                call("_big_components", m, words, min_area, fill)
                if words is not _NO_WORDS:
                    call("_big_components", m, _NO_WORDS, min_area, fill)
    # _flatfield, _ratio_at, _clip_count, _clipped_ratio, _threshold: the pipeline's dtypes
    for dtype in (np.uint8, np.uint16, np.float32):
        top = 255 if dtype == np.uint8 else 4000
        for bdt in (np.float32, np.float64):
            shape = (int(rng.integers(5, 30)), int(rng.integers(8, 50)))
            bg = (rng.uniform(0.3, 0.9, shape) * top).astype(bdt)
            bg[0, 0] = 0.0  # a zero background pixel: inf and NaN (the numpy error model)
            sig = np.maximum(rng.uniform(0.5, 3.0, shape).astype(bdt), 1e-3)
            raw = np.clip(bg * 1.05 + rng.normal(0, 3, shape), 0, top)
            raw[rng.random(shape) < 0.1] = top
            raw = raw.astype(dtype)
            if dtype == np.float32:
                raw[1, 1] = np.nan
            bg.flags.writeable = False
            sig.flags.writeable = False
            p0, p1 = 1, shape[0] - 1
            for mode in (0, 1, 2):
                contrast = np.empty(shape, np.float32)
                z = np.empty((p1 - p0, shape[1]), np.result_type(np.float32, bdt))
                call("_flatfield", raw, bg, sig, np.float32(1.07), p0, p1, mode, contrast, z)
            ins = rng.random(shape) < 0.8
            ins.flags.writeable = False
            if dtype != np.float32:
                call("_clip_count", raw, ins, top)
                call("_clip_count", raw, ins, 2**62)
                idx = np.flatnonzero(ins)[::5]
                call("_ratio_at", raw.reshape(-1), idx, np.ascontiguousarray(bg.reshape(-1)[idx]))
                call("_ratio_at", raw.reshape(-1), idx[:0], np.ascontiguousarray(bg.reshape(-1)[idx[:0]]))
                call("_clipped_ratio", raw, bg, ins, float(top))
            zs = rng.normal(0, 2, shape).astype(np.float32)
            zs[2, 2] = np.nan
            out = np.empty(shape, np.uint8)
            for thr in (np.float32(1.41047396), np.float64(0.2)):
                call("_threshold", zs, thr, ins, out)
    call("_clip_count", np.zeros((0, 4), np.uint8), np.zeros((0, 4), bool), 255)
    # _cusp_model: as tests/test_cells_kernels.py, the kink on a grid sample, one sample
    from ptv.detect.cells.dimple import _gauss_weights

    for t in range(12):
        u = np.sort(rng.uniform(-20, 0, int(rng.integers(5, 120)) if t else 1))
        fine = np.arange(u[0] - 4.0, u[-1] + 4.0, 0.05)
        p = [rng.uniform(-1, 2), rng.uniform(0, 2), rng.uniform(-1, 1), rng.uniform(u[0], u[-1]), rng.uniform(0.2, 3)]
        if t % 5 == 0:
            p[3] = fine[int(rng.integers(fine.size))]
        call("_cusp_model", u, fine, *[float(v) for v in p[:4]], _gauss_weights(p[4] / 0.05))
    # measure: _bilinear2 on small patches and outside; _moments, _mirror_asymmetry
    for shape in ((1, 1), (1, 5), (2, 2), (7, 9)):
        a, b = rng.normal(size=(2, *shape))
        for py, px in ((-1.0, -1.0), (0.3, 0.7), (shape[0] + 1.0, 2.5), (0.5, 1e9)):  # (NaN: an index out of bounds)
            call("_bilinear2", a, b, py, px)
    signed = (rng.random((40, 50)) - 0.2).astype(np.float32)
    Y, X = np.mgrid[0:40, 0:50]
    for t in range(8):
        own = ((X - rng.uniform(10, 40)) / rng.uniform(1, 12)) ** 2 + ((Y - rng.uniform(5, 35)) / rng.uniform(1, 9)) ** 2 <= 1
        if t == 0:
            own[:] = False
            own[20, 20] = True  # one pixel
        yy, xx = np.nonzero(own)
        mr = 2 * (rng.uniform(15, 25) + rng.normal() * 0.02 * xx) - yy
        call("_moments", yy, xx, signed)
        call("_mirror_asymmetry", signed[:, 5:45], own[:, 5:45].copy(), yy, xx - 5, np.asarray(mr, float))
    call("_mirror_asymmetry", signed, np.zeros((40, 50), bool), np.empty(0, np.int64), np.empty(0, np.int64),
         np.empty(0))
    # background: sorted rows of 8- and 16-bit and float32 samples, one sample, NaN sigma
    for dtype, k_ in ((np.uint8, 31), (np.uint16, 30), (np.float32, 25), (np.uint8, 1), (np.uint8, 2)):
        n = 50
        srt = np.sort((rng.normal(100, 10, (n, k_)).clip(0, 250)).astype(dtype), axis=1)
        med = np.median(srt.astype(np.float32), axis=1).astype(np.float32)
        call("_sorted_mad", srt, med)
        sig = rng.uniform(1, 10, n).astype(np.float32)
        sig[3] = np.nan
        call("_window_median", srt, sig, k_ // 2)
        sample = np.ascontiguousarray(srt.T)
        scale = rng.uniform(0.9, 1.1, k_).astype(np.float32)
        sigma = rng.uniform(1, 10, n).astype(np.float32)
        sigma[0] = 0.0  # a zero sigma: inf and NaN deviations (the numpy error model)
        for both in (False, True):
            n_hi = np.zeros(n, np.int64)
            n_lo = np.zeros(n, np.int64)
            call("_count_beyond", sample, scale, med, sigma, np.float32(2.5), n_hi, n_lo, both)
    call("_sorted_mad", np.zeros((0, 5), np.uint8), np.zeros(0, np.float32))
    # _clipped_pass: 8/16-bit and float samples, nothing kept in a pixel, one frame
    for dtype, nf in ((np.uint8, 20), (np.uint16, 20), (np.float64, 20), (np.float32, 1), (np.int16, 5)):
        npx = 30
        sample = rng.normal(100, 5, (nf, npx)).clip(0, 250).astype(dtype)
        keep = (rng.random((nf, npx)) < 0.9).astype(np.uint8)
        keep[:, 0] = 0
        gains = rng.uniform(0.95, 1.05, nf)
        centre = rng.normal(100, 1, npx)
        half = rng.uniform(5, 15, npx)
        half[1] = 0.0
        mean, msq, frac = np.empty(npx), np.empty(npx), np.empty(npx)
        call("_clipped_pass", sample, keep, gains, centre, half, mean, msq, frac)


if __name__ == "__main__":
    import ptv

    print("ptv from", ptv.__file__)
    store = Store()
    record_edge_cases(store)
    record_main_job(store)
    store.save(sys.argv[1])
    print(len(store.meta), "calls")
