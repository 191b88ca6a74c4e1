"""The compiled steps of the cell segmentation against their definitions.

Each fast path of ``ptv.detect.cells`` replaces numpy, scipy or OpenCV calls; here it
is compared with those calls (or with the definition in the docstring) on random
inputs, bit for bit: the segmentation's output must not change with its speed.
"""

import math

import cv2
import numpy as np
import pytest
from scipy import ndimage

from ptv.detect.cells import cell_bodies, near_labels
from ptv.detect.cells.axial import _axis_edges, _band_profile
from ptv.detect.cells.masks import _near_from_parts
from ptv.detect.cells.measure import _axis_python
from ptv.detect.cells.segment import _NO_WORDS, _big_components, _flatfield, _gain, _median, _threshold


def _blobs(rng, shape, n, *, rmax=9.0):
    """A 0/1 image of n random ellipses (some with holes: rings), uint8."""
    yy, xx = np.mgrid[0:shape[0], 0:shape[1]]
    m = np.zeros(shape, bool)
    for _ in range(n):
        yc, xc = rng.uniform(-3, shape[0] + 3), rng.uniform(-3, shape[1] + 3)
        a, b = rng.uniform(0.5, rmax, 2)
        e = ((xx - xc) / a) ** 2 + ((yy - yc) / b) ** 2
        m |= (e <= 1) & ((e >= 0.3) if rng.random() < 0.3 else True)
    return m.astype(np.uint8)


def test_big_components_are_opencvs_4_connected_components():
    # the components with at least min_area pixels, in raster order of their first
    # pixel, each one's pixels in raster order: np.nonzero over OpenCV's labels; with
    # fill, of the image with its holes filled (ndimage.binary_fill_holes)
    rng = np.random.default_rng(1)
    for t in range(150):
        shape = (int(rng.integers(1, 40)), int(rng.choice([8, 16, 64, 13, 1, 37])))
        mask = _blobs(rng, shape, int(rng.integers(0, 12)))
        if t % 7 == 0:
            mask = (rng.random(shape) < 0.5).astype(np.uint8)  # noise: many runs, diagonal contacts
        min_area = float(rng.choice([1, 5, 20.5, 60]))
        for fill in (False, True):
            img = ndimage.binary_fill_holes(mask).astype(np.uint8) if fill else mask
            n, lab = cv2.connectedComponents(img, connectivity=4, ltype=cv2.CV_32S)
            ref = []
            for k in range(1, n):
                yy, xx = np.nonzero(lab == k)
                if yy.size >= min_area:
                    ref.append((yy, xx))
            ref.sort(key=lambda c: (int(c[0][0]), int(c[1][0])))
            for words in ((mask.view(np.uint64) if shape[1] % 8 == 0 else _NO_WORDS), _NO_WORDS):
                yy, xx, offs = _big_components(mask, words, min_area, fill)
                assert offs.size - 1 == len(ref)
                for q, (ry, rx) in enumerate(ref):
                    np.testing.assert_array_equal(yy[offs[q]:offs[q + 1]], ry)
                    np.testing.assert_array_equal(xx[offs[q]:offs[q + 1]], rx)


def _labels(rng, shape, n):
    lab = np.zeros(shape, np.int32)
    for k in range(1, n + 1):
        lab[_blobs(rng, shape, 1, rmax=14.0).astype(bool) & (lab == 0)] = k
    return lab


def _bodies_reference(lab, r):
    """Each label opened on its own by OpenCV's disc of radius r, the image's edge
    replicated beyond its border (the definition in cell_bodies' docstring)."""
    out = lab.copy()
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    for k in np.unique(lab[lab > 0]):
        m = np.pad((lab == k).astype(np.uint8), r + 1, mode="edge")
        opened = cv2.morphologyEx(m, cv2.MORPH_OPEN, disc)[r + 1:-r - 1, r + 1:-r - 1]
        out[(lab == k) & (opened == 0)] = 0
    return out


def test_near_labels_and_bodies_against_the_distance_transform():
    # near_labels dilates each body on its own box; the definition is the label of
    # the nearest body pixel (distance_transform_edt on the whole image) where it is
    # within the margin.  Where two cells are equally near a pixel either may be given.
    rng = np.random.default_rng(2)
    for _t in range(60):
        shape = (int(rng.integers(20, 60)), int(rng.integers(20, 90)))
        lab = _labels(rng, shape, int(rng.integers(0, 5)))
        body_px = float(rng.choice([0.0, 2.0, 4.0]))
        margin = float(rng.choice([0.0, 0.7, 1.0, 1.5, 2.5, 4.0]))
        bodies = _bodies_reference(lab, round(body_px)) if body_px > 0 else lab
        np.testing.assert_array_equal(cell_bodies(lab, body_px), bodies)
        got = near_labels(lab, margin, body_px=body_px)
        # the same image from the cells' pixels, as detect_cells_block makes it
        parts = [(k, *np.nonzero(lab == k)) for k in np.unique(lab[lab > 0])]
        out = np.zeros(shape, np.int32)
        _near_from_parts(parts, margin, body_px, out)
        np.testing.assert_array_equal(out, got)
        if not bodies.any():
            assert not got.any()
            continue
        d, (iy, ix) = ndimage.distance_transform_edt(bodies == 0, return_indices=True)
        ref = np.where(d <= margin, bodies[iy, ix], 0)
        # pixels with one nearest label: exactly the reference
        dists = np.stack([ndimage.distance_transform_edt(bodies != k) for k in range(1, bodies.max() + 1)])
        ties = ((dists == d[None]) & (d[None] <= margin)).sum(axis=0) > 1
        np.testing.assert_array_equal(got[~ties], ref[~ties])
        if ties.any():  # a tie: one of the equally near labels
            assert (dists[got[ties] - 1, np.nonzero(ties)[0], np.nonzero(ties)[1]] == d[ties]).all()
    assert not near_labels(lab, -1.0).any()


def test_axis_edges_compiled_equal_the_python_steps():
    # the compiled edges, rim shifts and rim peaks of a cell's axial profile against
    # _outer_edge, _rim_shift, _gauss_vertex, _rim_peaks and map_coordinates (order 0),
    # bit for bit, on cells drawn as a dark rim over a grey body with noise
    rng = np.random.default_rng(3)
    rows, cols = 40, 90
    yy, xx = np.mgrid[0:rows, 0:cols]
    for t in range(300):
        xc, yc = rng.uniform(20, 70), rng.uniform(12, 28)
        a, b = rng.uniform(5, 18), rng.uniform(4, 12)
        e = np.sqrt(((xx - xc) / a) ** 2 + ((yy - yc) / b) ** 2)
        signed = (rng.uniform(0, 0.3) * (e <= 1) + rng.uniform(0, 0.5) * np.exp(-0.5 * ((e - 1) * a / 1.2) ** 2)
                  + rng.normal(0, rng.uniform(0.002, 0.05), e.shape)).astype(np.float32)
        own_full = e <= 1.0 + rng.uniform(0, 0.15)
        x0, x1 = int(xx[own_full].min()), int(xx[own_full].max())
        c0, c1 = max(x0 - 10, 0), min(x1 + 11, cols)
        own = own_full[:, c0:c1]
        xs = np.arange(max(x0 - 8, 0), min(x1 + 9, cols), dtype=float)
        line = np.ascontiguousarray(yc + rng.uniform(-3, 3) + rng.normal(0, 0.03) * (xs - xc))
        half = int(rng.integers(0, 3))
        noise, mean_c = rng.uniform(0.001, 0.03), float(rng.uniform(0.0, 0.3))
        clip = (-np.inf, np.inf) if t % 3 else tuple(np.sort(rng.uniform(x0 - 5, x1 + 5, 2)))
        args = (own, c0, line, xs, half, noise, mean_c, float(clip[0]), float(clip[1]))
        fast = _axis_edges(_band_profile(signed, line, xs, half), signed, *args)
        ref = _axis_python(_band_profile(signed, line, xs, half), signed, *args)
        for f, r in zip(fast, ref):
            np.testing.assert_array_equal(np.asarray(f, float), np.asarray(r, float))


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_gain_and_flat_field_are_numpys(dtype):
    # the frame's gain (median ratio to the background over every 5th usable channel
    # pixel) and the contrast and residual images, as the numpy expressions have them
    rng = np.random.default_rng(4)
    top = 255 if dtype == np.uint8 else 4000
    for t in range(40):
        shape = (int(rng.integers(5, 40)), int(rng.integers(8, 70)))
        bg = rng.uniform(0.3, 0.9, shape).astype(rng.choice([np.float32, np.float64])) * top
        sigma = np.maximum(rng.uniform(0.5, 3.0, shape).astype(bg.dtype), 1e-3)
        raw = bg * rng.uniform(0.8, 1.2) + rng.normal(0, 3, shape)
        if t % 2:
            raw[rng.random(shape) < rng.uniform(0, 0.7)] = top  # clipped pixels
        raw = np.clip(raw, 0, top).astype(dtype) if dtype != np.float32 else raw.astype(np.float32)
        ins = rng.random(shape) < 0.8 if t % 3 else None
        integer = np.issubdtype(raw.dtype, np.integer)
        sat = top if integer else (float(top) if t % 4 else None)
        clipped = (raw >= sat) if sat is not None else np.zeros(shape, bool)
        if integer:
            clipped |= raw <= 0
        usable = ~clipped if ins is None else ins & ~clipped
        ratio = raw.ravel()[np.flatnonzero(usable)[::5]].astype(np.float32) / bg.ravel()[np.flatnonzero(usable)[::5]]
        n_in = ins.sum() if ins is not None else raw.size
        want = (float("nan") if np.count_nonzero(clipped if ins is None else clipped & ins) > 0.5 * n_in
                else float(np.median(ratio)) if ratio.size else 1.0)
        got = _gain(raw, bg, ins, sat, integer, True)
        assert got == want or (math.isnan(got) and math.isnan(want))
        gain = float(np.median(bg.ravel()[::3] / np.maximum(bg.ravel()[::3], 1))) + rng.uniform(0.5, 1.5)
        p0, p1 = sorted(int(v) for v in rng.integers(0, shape[0] + 1, 2))
        f = raw.astype(np.float32)
        f /= gain
        diff = np.subtract(bg, f, out=f)
        z_ref = diff[p0:p1] / sigma[p0:p1]
        c_ref = np.divide(diff, bg, out=diff)
        for mode, sign in enumerate((lambda z: z, np.negative, np.abs)):
            contrast = np.empty(shape, np.float32)
            z = np.empty((p1 - p0, shape[1]), np.result_type(np.float32, sigma.dtype))
            _flatfield(raw, bg, sigma, np.float32(gain), p0, p1, mode, contrast, z)
            np.testing.assert_array_equal(contrast, c_ref)
            np.testing.assert_array_equal(z, sign(z_ref))
        # the threshold compares in numpy's type for zs > thr (a Python float takes
        # zs's dtype): thresholds between neighbouring float32 values decide alike
        zs = z_ref.astype(np.float32)
        inside = rng.random(zs.shape) < 0.9
        for thr in (1.4104739588693906, float(np.nextafter(np.float32(0.2), np.float32(1))) - 2.0**-30):
            out = np.empty(zs.shape, np.uint8)
            _threshold(zs, np.result_type(zs, thr).type(thr), inside, out)
            np.testing.assert_array_equal(out, ((zs > thr) & inside).view(np.uint8))


def test_median_by_one_partition_is_numpys():
    rng = np.random.default_rng(5)
    for n in (1, 2, 3, 4, 7, 10, 101, 1000):
        for dtype in (np.float32, np.float64):
            a = rng.normal(size=(n,)).astype(dtype)
            assert _median(a) == float(np.median(a))
            a[rng.integers(n)] = np.nan
            assert math.isnan(_median(a))
    box = rng.random((13, 17)).astype(np.float32)[2:9, 3:11]  # a strided view, as a cell's box
    assert _median(box) == float(np.median(box))


def test_cusp_model_compiled_is_numpy_and_scipys():
    # the dimple's blurred cusp (gaussian_filter1d, mode "nearest", then np.interp),
    # bit for bit: its least-squares fit must take the same steps; the kink on a
    # sample of the fine grid too (sqrt of an exact 0)
    from ptv.detect.cells.dimple import _cusp_model, _cusp_model_numpy, _gauss_weights

    rng = np.random.default_rng(7)
    for t in range(400):
        u = np.sort(rng.uniform(-20, 0, int(rng.integers(5, 120))))
        fine = np.arange(u[0] - 4.0, u[-1] + 4.0, 0.05)
        p = [rng.uniform(-1, 2), rng.uniform(0, 2), rng.uniform(-1, 1), rng.uniform(u[0], u[-1]), rng.uniform(0.2, 3)]
        if t % 5 == 0:
            p[3] = fine[int(rng.integers(fine.size))]
        got = _cusp_model(u, fine, *[float(v) for v in p[:4]], _gauss_weights(p[4] / 0.05))
        np.testing.assert_array_equal(got, _cusp_model_numpy(u, fine, p))


def test_bilinear_pair_is_map_coordinates_order_1_nearest():
    # the gradient read at an edge point: bilinear, clamped to the patch (float
    # rounding only: a sum of four products in another order, 1e-15 on values ~1)
    from ptv.detect.cells.measure import _bilinear2

    rng = np.random.default_rng(8)
    for _ in range(300):
        a, b = rng.normal(size=(2, int(rng.integers(2, 12)), int(rng.integers(2, 12))))
        py, px = rng.uniform(-1, a.shape[0]), rng.uniform(-1, a.shape[1])
        got = _bilinear2(a, b, py, px)
        for g, img in zip(got, (a, b)):
            assert g == pytest.approx(float(ndimage.map_coordinates(img, [[py], [px]], order=1, mode="nearest")[0]),
                                      abs=1e-12)


def test_blocks_segmented_in_threads_equal_one_by_one():
    # the compiled steps release the GIL and the caches are shared: two blocks of the
    # cluster sample (two cells per frame, touching at times) segmented by two threads
    # at once give the tables and near-label images of one thread, block after block
    from concurrent.futures import ThreadPoolExecutor
    from pathlib import Path

    import ptv
    from ptv.detect import estimate_background, find_walls
    from ptv.detect.cells import detect_cells_block

    path = Path(__file__).resolve().parents[1] / "sample_videos" / "cluster.avi"
    if not path.exists():
        pytest.skip(f"sample video {path.name} not present")
    video = ptv.open_video(path)
    frames = np.stack(list(video[:96]))
    bg = estimate_background(frames)
    walls = find_walls(bg, um_per_px=video.um_per_px, warn=False)

    def run(s):
        return detect_cells_block(frames[s:s + 24], bg, walls, start=s, margin_px=1.0, um_per_px=video.um_per_px)

    starts = [0, 24, 48, 72]
    one = [run(s) for s in starts]
    with ThreadPoolExecutor(2) as pool:
        two = list(pool.map(run, starts))
    assert sum(len(c) for c, _, _ in one) >= 150  # two cells in most frames: the test sees cells
    for (c1, l1, n1), (c2, l2, n2) in zip(one, two):
        pd_equal = c1.drop(columns="profile").equals(c2.drop(columns="profile"))
        assert pd_equal and all(np.array_equal(a, b) for a, b in zip(c1["profile"], c2["profile"]))
        np.testing.assert_array_equal(l1, l2)
        np.testing.assert_array_equal(n1, n2)
