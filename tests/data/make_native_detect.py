"""Record the numba detection kernels' outputs that tests/test_native_detect.py compares
the compiled (Cython) kernels with: ``tests/data/native_detect.npz``.

Run once against the numba code of h/integ (44d1252, before these kernels were ported),
from a directory without a ``ptv`` package in it::

    cd /tmp && PYTHONPATH=<a checkout of 44d1252, built> python .../make_native_detect.py OUT.npz

The kernels: ptv.detect._mle's ``_mle_kernel``, ``_split_kernel`` and ``_erf_parts``,
ptv.detect._refine's ``_start_kernel`` and ``_segment_close_kernel``,
ptv.detect._centroid's ``_moments_kernel`` and ``_centroid_kernel``,
ptv.detect._candidates' ``_is_extremum``, ``_minus_mean`` and ``_excess``.  Calls of
(1) the README's main job (``analyze_video`` on the first 80 frames of the cluster
sample, one process), (2) bench_foreign's looks ``base`` (dark tracers, 8 bit),
``16bit`` (a 16-bit TIFF), ``fluorescence`` (bright spots) and ``few-photons``
(analyze_video on 30 frames each), (3) locate_tracers on frames of the tests' own
scenes: tests/test_locate_split_gaussian.py's pairs of dark tracers under the Gaussian
and the Poisson model (the split path), tests/test_locate_dense.py's dense Poisson
frames, with ``fit_sigma``, ``refine="fast"`` and ``polarity="auto"``, and (4)
hand-made edge cases (one window, degenerate and saturated windows, candidates at the
image's corners, NaN coordinates, plateaus, float and 16-bit images, n_iter 0 and 1).
Each call is kept with its inputs, outputs and array arguments after the call (see
tests/data/make_native_kernels.py's ``Store``); the large ones reduced to a smaller
call of the same kernel on the same data (``_reduced``): a slice of the windows closed
under the neighbour lists, the frames zeroed outside what the kernel reads.
"""

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))  # tests/: _camera and the scenes of the tests
sys.path.insert(0, str(HERE.parents[1] / "benchmarks"))

from make_native_kernels import Store, _c  # noqa: E402

KERNELS = [
    "ptv.detect._mle:_mle_kernel",
    "ptv.detect._mle:_split_kernel",
    "ptv.detect._mle:_erf_parts",
    "ptv.detect._refine:_start_kernel",
    "ptv.detect._refine:_segment_close_kernel",
    "ptv.detect._centroid:_moments_kernel",
    "ptv.detect._centroid:_centroid_kernel",
    "ptv.detect._candidates:_is_extremum",
    "ptv.detect._candidates:_minus_mean",
    "ptv.detect._candidates:_excess",
]
# called by the other kernels (numba resolves it when it compiles them): not patched, its
# calls made here directly
DIRECT_ONLY = ("ptv.detect._mle:_erf_parts",)
MAX_RECORDED = 4  # calls kept per kernel and run (calls 1, 2, 4, 8, ... of each run)
K_WIN = 96  # windows (candidates) kept of a reduced call
ORIGINALS = {}  # the kernels before the patches


def _kernel(key):
    import importlib

    mod, name = key.split(":")
    return getattr(importlib.import_module(mod), name)


def _cut(ptr, nbr, n, k):
    """The largest ``m <= k`` such that the windows ``0..m-1`` have their neighbours among
    themselves (the slice is a call of its own)."""
    for m in range(min(k, n), 0, -1):
        if ptr[m] == 0 or nbr[:ptr[m]].max() < m:
            return m
    return n


def _window_slice(a, idx, ptr_i, nbr_i, m):
    """Arguments ``idx`` (per window) sliced to the first ``m`` windows, ptr/nbr with them."""
    out = list(a)
    for j in idx:
        out[j] = _c(a[j][:m])
    ptr = a[ptr_i]
    out[ptr_i] = _c(ptr[:m + 1])
    out[nbr_i] = _c(a[nbr_i][:ptr[m]])
    return tuple(out)


def _reduced(name, a, k=K_WIN):
    a = list(a)
    if name == "_mle_kernel":
        m = _cut(a[17], a[18], a[0].shape[0], k)
        return _window_slice(a, (0, 1, 2, 3, 4, 5, 6, 19, 20, 21, 22, 23, 24), 17, 18, m)
    if name == "_split_kernel":
        m = _cut(a[7], a[8], a[0].shape[0], k)
        return _window_slice(a, (0, 1, 2, 3, 4, 5, 6, 9, 10, 15, 18, 19, 20, 21, 22), 7, 8, m)
    if name in ("_moments_kernel", "_centroid_kernel"):
        per = (0, 1, 2, 3, 4, 7, 8) if name == "_moments_kernel" else (0, 1, 2, 3, 4, 10, 11, 12, 13)
        for j in per:
            a[j] = _c(a[j][:k])
        return tuple(a)
    if name == "_start_kernel":
        image, f, fi, cy, cx, r = a[:6]
        fi, cy, cx = fi[:k], cy[:k], cx[:k]
        frames, new_fi = np.unique(fi, return_inverse=True)
        img2 = np.zeros((len(frames),) + image.shape[1:], image.dtype)
        f2 = np.zeros((len(frames),) + f.shape[1:], f.dtype)
        h, w = image.shape[1:]
        for t, y, x in zip(new_fi, cy, cx):
            r0, r1, c0, c1 = max(y - r, 0), min(y + r + 1, h), max(x - r, 0), min(x + r + 1, w)
            img2[t, r0:r1, c0:c1] = image[frames[t], r0:r1, c0:c1]
            f2[t, r0:r1, c0:c1] = f[frames[t], r0:r1, c0:c1]
        n = len(cy)
        ww = 2 * r + 1
        return (img2, f2, new_fi.astype(np.int64), _c(cy), _c(cx), *a[5:8], np.zeros((n, ww, ww)),
                np.zeros((n, ww, ww)), np.zeros(n), np.zeros(n), np.zeros(n), np.zeros(n))
    if name == "_segment_close_kernel":
        # ``out`` is np.empty of n (n - 1) rows: a dry run tells how many are written
        m = ORIGINALS["ptv.detect._refine:_segment_close_kernel"](*a[:7], np.empty_like(a[7]))
        return (*a[:7], np.zeros((m + 2, 2), np.int64))
    if name == "_is_extremum":
        f, sign, pts, dy, dx = a
        pts = _c(pts[:4 * k])
        f2 = np.zeros_like(f)
        rad = int(max(np.abs(dy).max(), np.abs(dx).max())) if len(dy) else 0
        h, w = f.shape
        for j, i in pts:
            r0, r1, c0, c1 = max(i - rad, 0), min(i + rad + 1, h), max(j - rad, 0), min(j + rad + 1, w)
            f2[r0:r1, c0:c1] = f[r0:r1, c0:c1]
        return (f2, sign, pts, dy, dx)
    if name == "_minus_mean":
        rows = slice(None, None, 8)
        return (_c(a[0][rows]), _c(a[1][rows]), a[2], np.zeros_like(a[3][rows]))
    if name == "_excess":
        rows = slice(None, None, 8)
        mask = a[1] if a[1].shape[0] == 0 else _c(a[1][rows])
        return (_c(a[0][rows]), mask, a[2])
    return None


class Recording:
    """The kernels patched where the package looks them up; each run's calls 1, 2, 4, ...
    kept (``every``: all of them), reduced."""

    def __init__(self, store):
        self.store = store
        self.originals = {key: _kernel(key) for key in KERNELS}
        ORIGINALS.update(self.originals)
        self.counts = {}
        self.every = False
        self.total = {key: 0 for key in KERNELS}
        for key, fn in self.originals.items():
            if key in DIRECT_ONLY:
                continue
            wrapped = self._recorder(key, fn)
            for mod in list(sys.modules.values()):
                if getattr(mod, "__name__", "").startswith("ptv"):
                    for attr, val in list(vars(mod).items()):
                        if val is fn:
                            setattr(mod, attr, wrapped)

    def run(self, label, every=False):
        self.counts = {key: [0, 0] for key in KERNELS}
        self.every = every
        self.label = label

    def report(self):
        print(self.label, {k.split(":")[1]: tuple(v) for k, v in self.counts.items() if v[0]}, flush=True)

    def _recorder(self, key, fn):
        name = key.split(":")[1]

        def call(*args):
            c = self.counts[key]
            c[0] += 1
            n = c[0]
            if self.every or (c[1] < MAX_RECORDED and (n & (n - 1)) == 0):
                c[1] += 1
                self.total[key] += 1
                small = _reduced(name, args)
                if small is None:
                    return self.store.call(key, fn, *args)
                self.store.call(key, fn, *small)
            return fn(*args)
        return call


def _sample():
    import ptv

    return Path(ptv.__file__).resolve().parents[1] / "sample_videos" / "cluster.avi"


def record_main_job(rec):
    import ptv

    rec.run("main job")
    video = ptv.open_video(_sample())
    ptv.analyze_video(video[:80], processes=1)
    rec.report()


def record_foreign(rec, tmp):
    import bench_foreign

    import ptv

    for name in ("base", "16bit", "fluorescence", "few-photons"):
        scene, _, path, _ = bench_foreign.written_case(name, 30, tmp)
        rec.run(f"foreign {name}")
        ptv.analyze_video(ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px), processes=1)
        rec.report()


def record_scenes(rec):
    import test_locate_dense as dense
    import test_locate_split_gaussian as split

    from ptv import locate_tracers

    rng = np.random.default_rng(15)
    img, _, _ = dense._dense(rng, n=120)
    rec.run("dense poisson")
    locate_tracers(img, 7)
    rec.report()
    rec.run("dense fit_sigma")
    locate_tracers(img, 7, fit_sigma=True)
    rec.report()
    rec.run("dense fast")
    locate_tracers(img, 7, refine="fast")
    rec.report()
    for noise in ("gaussian", "poisson"):
        kw = (dict(noise="gaussian", read_noise=np.sqrt(split.VAR)) if noise == "gaussian"
              else dict(noise="poisson", gain=split.GAIN, offset=0.0, read_noise=split.GAIN * split.READ_E))
        frame, _, _ = split._frame(np.random.default_rng(3), 2.5)
        rec.run(f"split pairs {noise}")
        locate_tracers(frame, 5, sigma=split.SIGMA, **kw)
        rec.report()
        rec.run(f"split pairs {noise} auto, fast")
        locate_tracers(frame, 5, polarity="auto", refine="fast", **kw)
        rec.report()


def record_edge_cases(rec, store):
    from ptv.detect import _candidates, _centroid, _mle, _refine

    rng = np.random.default_rng(14)
    rec.run("edge cases", every=True)

    def direct(key, *args):
        return store.call(key, rec.originals[key], *args)

    w = 7
    r = 3
    # _erf_parts: centres in and outside the window, small and large sigma
    u = np.arange(-r, r + 1, dtype=np.float64)
    for c, s in ((0.0, 1.0), (0.37, 0.3), (-2.9, 2.5), (5.0, 0.8), (-0.5, 1e-3)):
        e, d1, d2 = np.zeros(w), np.zeros(w), np.zeros(w)
        direct("ptv.detect._mle:_erf_parts", u, c, s, e, d1, d2)
    # fits: one window, degenerate windows (all zero, all weights zero, saturated), the
    # noise models, n_iter 0 and 1, fit_sigma, dark spots, pairs of touching spots
    from ptv.synth import spot_expectation

    for sign in (1.0, -1.0):
        n = 9
        img = spot_expectation((w * n, w), [(r + rng.uniform(-0.5, 0.5), r + w * k + rng.uniform(-0.5, 0.5))
                                            for k in range(n)], sigma_px=1.1, counts=400.0, background=50.0,
                               polarity="bright" if sign > 0 else "dark")
        img = rng.poisson(img).astype(np.float64)
        win = np.ascontiguousarray(img.reshape(n, w, w))
        wt = np.ones_like(win)
        win[0] = 0.0  # all zero
        wt[1] = 0.0  # nothing used
        win[2, 3:5, 2:5] = 255.0  # saturated core
        wt[3, :, :2] = 0.0  # at the image's edge
        x0, y0 = rng.uniform(-0.4, 0.4, n), rng.uniform(-0.4, 0.4, n)
        A0 = sign * rng.uniform(50, 500, n)
        b0 = np.full(n, 50.0)
        pairs = np.array([[4, 5], [5, 4], [5, 6], [6, 5]])
        cy = np.arange(n, dtype=np.int64) * w + r
        cx = np.full(n, r, np.int64)
        cy[5] = cy[4] + 2
        cy[6] = cy[5] + 3
        for noise in ((1.0, 0.0, 0.0), (0.0, 0.0, 25.0), (0.085, 3.0, 0.3)):
            for kw in (dict(), dict(fit_sigma=True), dict(n_iter=0), dict(n_iter=1), dict(saturation=200.0),
                       dict(pairs=pairs, cy=cy, cx=cx), dict(stall_after=np.arange(n) % 4 + 1),
                       dict(pairs=pairs, cy=cy, cx=cx, fit_sigma=True, saturation=180.0)):
                params, cov, ok = _mle.fit_mle(win, wt.copy(), x0, y0, A0, b0, 1.1, sign=sign, noise=noise, **kw)
                disp = np.where(np.arange(n) % 2, 1.0, 1.7)
                for gate, check in ((0.0, np.ones(n, bool)), (np.inf, ok), (3.0, np.arange(n) % 3 > 0)):
                    _mle.split_scan(win, wt, params, kw.get("pairs"), cy, cx, sign=sign, noise=noise, check=check,
                                    min_distance=1.5, gate=gate, dispersion=disp)
            _mle.fit_mle(win[:1], wt[:1], x0[:1], y0[:1], A0[:1], b0[:1], 0.9, sign=sign, noise=noise)
            _centroid.fit_centroid(win, wt, x0, y0, 1.1, sign=sign, noise=noise)
            _centroid.fit_centroid(win, wt, x0, y0, np.linspace(0.5, 2.0, n), sign=sign, noise=noise, n_iter=0)
        for radius in (0.0, 2.5, 10.0):
            _centroid.shape_moments(win, wt, x0, y0, b0, sign, radius)
        _centroid.shape_moments(win, wt, x0, y0, b0 + 1e4 * sign, sign, 3.0)  # nothing above the level
    # windows and starts: candidates at the corners, saturation, the image dtypes
    for dtype in (np.uint8, np.uint16, np.float32, np.float64, np.int16):
        img = (rng.random((20, 30)) * (200 if dtype != np.int16 else 400) - (0 if dtype != np.int16 else 200))
        img = img.astype(dtype)
        f = rng.normal(size=(20, 30)).astype(np.float32)
        f[5, 5:8] = 1.0  # a flat top: the parabola's denominator 0
        cy = np.array([0, 19, 0, 19, 10, 5, 1], np.int64)
        cx = np.array([0, 0, 29, 29, 15, 6, 28], np.int64)
        for sat, sign in ((None, 1.0), (150.0, -1.0)):
            _refine.windows_and_start(img, f, cy, cx, 3, sat, sign)
            _refine.windows_and_start(img, f.astype(np.float64), cy, cx, 1, sat, sign)
        _refine.windows_and_start(np.stack([img, img[::-1]]), np.stack([f, f[::-1]]), cy, cx, 2, None, 1.0,
                                  frame=np.arange(7) % 2)
    _refine.windows_and_start(np.zeros((8, 8), np.uint8), np.zeros((8, 8), np.float32), [], [], 2)
    # pairs: NaN, ties, one point, both orders, skipped segments, the sweep along y
    for n in (2, 3, 17, 60):
        x, y = rng.uniform(0, 20, n), rng.uniform(0, 8, n)
        if n > 3:
            x[1] = np.nan
            x[5], y[5] = x[4], y[4]
            x[6] = x[4] + 1.5
        for both in (False, True):
            _refine.close_pairs(x, y, 2.0, both=both)
            _refine.close_pairs(y, x, 1.5, both=both)
            seg = np.array([0, n // 3, n // 3, n], np.int64)
            _refine.segment_close_pairs(x, y, seg, 3.0, both=both)
            _refine.segment_close_pairs(x, y, seg, 3.0, both=both, skip=np.array([True, False, False]))
    # extrema: plateaus, the edges, either sign
    for sign in (1.0, -1.0):
        f = np.round(rng.normal(size=(24, 40)) * 2).astype(np.float32)
        f[0, 0] = 9.0
        f[23, 39] = -9.0
        pts = np.argwhere(np.abs(f) >= 2.0)[:, ::-1].astype(np.int32)
        pts = np.concatenate([pts, np.array([[0, 0], [39, 23]], np.int32)])
        for sep in (1, 2, 4):
            dy, dx = _candidates._disc_offsets(sep)
            direct("ptv.detect._candidates:_is_extremum", f, sign, _c(pts), dy, dx)
        direct("ptv.detect._candidates:_is_extremum", f, sign,
                   np.zeros((0, 2), np.int32), *_candidates._disc_offsets(2))
    # the local mean: the filtered frame less the box sums' mean, odd sizes, extremes
    for shape in ((1, 1), (3, 17), (16, 40)):
        g = (rng.normal(size=shape) * 100).astype(np.float32)
        total = rng.integers(-2**31, 2**31 - 1, size=shape, dtype=np.int64).astype(np.int32)
        for box in (1, 11, 31):
            direct("ptv.detect._candidates:_minus_mean", g, total, 1.0 / (box * box),
                       np.zeros(shape, np.float32))
    # the polarity's excess: with and without a mask, NaN, exact ties at the level
    z = rng.normal(size=(16, 24)).astype(np.float32) * 4
    z[0, 0] = np.nan
    z[1, :4] = 3.0
    z[2, :4] = -3.0
    mask = rng.random((16, 24)) < 0.7
    for level in (0.0, 3.0, 4.5, 100.0):
        direct("ptv.detect._candidates:_excess", z, np.ones((0, 0), bool), level)
        direct("ptv.detect._candidates:_excess", z, mask, level)
    rec.report()


if __name__ == "__main__":
    import tempfile

    import ptv

    print("ptv from", ptv.__file__)
    store = Store()
    import ptv._compile
    import ptv.pipeline  # noqa: F401  (every module that holds or imports the kernels, before patching)

    ptv._compile.ensure_compiled()  # before the patches (it looks the kernels up by name); then a no-op
    ptv._compile._load = lambda key, sig: True
    rec = Recording(store)
    record_edge_cases(rec, store)
    record_scenes(rec)
    record_main_job(rec)
    with tempfile.TemporaryDirectory() as tmp:
        record_foreign(rec, Path(tmp))
    store.save(sys.argv[1])
    print(len(store.meta), "calls", {k.split(":")[1]: v for k, v in rec.total.items()})
