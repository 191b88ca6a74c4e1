"""Background, walls and per-frame cell segmentation on images drawn here.

Every image is drawn on a 5x finer grid and block-averaged (pixel integration), so
the true outline is known analytically: a cell is an ellipse (or half of one) whose
outline carries a dark rim line (Gaussian across the outline) over a grey body, the
bright-field look of a red blood cell.
"""

import warnings

import numpy as np
import pytest
from scipy import ndimage

from ptv.detect._background import Background, ChannelScaleWarning, estimate_background, find_walls
from ptv.detect.cells import cell_mask, detect_cells

OS = 5  # oversampling of the drawings
ROWS, COLS = 64, 200
AXIS = (ROWS - 1) / 2
LEVEL = 150.0


def _walls_background(rows=ROWS, cols=COLS, *, half_width=24.0, tilt=0.0, axis=AXIS):
    """Background with dark wall lines at axis +- half_width (px), tilted by dy/dx = tilt."""
    y = np.arange(rows)[:, None]
    x = np.arange(cols)[None, :]
    ax = axis + tilt * (x - (cols - 1) / 2)
    d = np.abs(y - ax) - half_width
    level = np.where(d > 0, 0.85, 1.0) * LEVEL
    return level * (1 - 0.5 * np.exp(-0.5 * (d / 1.3) ** 2))


def _cell_contrast(xc, yc, a, b, *, rows=ROWS, cols=COLS, body=0.2, rim=0.4, rim_px=1.0, half=None):
    """Contrast map (0-1) of an ellipse cell with semi-axes a (x), b (y) px.

    half : None, "front" or "rear"
        Keep only the front (x >= xc) or rear half: a D-shaped cell whose flat side is
        at x = xc.
    Returns the pixel-integrated contrast and the exact (rear, nose) on the row yc.
    """
    fy = (np.arange(rows * OS) + 0.5) / OS - 0.5
    fx = (np.arange(cols * OS) + 0.5) / OS - 0.5
    X, Y = np.meshgrid(fx, fy)
    inside = ((X - xc) / a) ** 2 + ((Y - yc) / b) ** 2 <= 1
    rear, nose = xc - a, xc + a
    if half == "front":
        inside &= X >= xc
        rear = xc
    d_in = ndimage.distance_transform_edt(inside) / OS
    d_out = ndimage.distance_transform_edt(~inside) / OS
    d_edge = np.where(inside, d_in, d_out)
    c = body * inside + rim * np.exp(-0.5 * (d_edge / rim_px) ** 2)
    c = np.clip(c, 0, 0.95)
    c = c.reshape(rows, OS, cols, OS).mean(axis=(1, 3))
    return c, (rear, nose)


def _frames(contrasts, bg, rng, noise=2.0, dtype=np.uint8):
    out = []
    for c in contrasts:
        f = bg * (1 - c) + rng.normal(0, noise, bg.shape)
        out.append(np.clip(np.rint(f), 0, np.iinfo(dtype).max).astype(dtype))
    return np.array(out)


def _background(bg, noise=2.0):
    return Background(image=bg.astype(np.float32), sigma=np.full(bg.shape, noise, np.float32),
                      frames_used=np.arange(1))


# -- background ------------------------------------------------------------------------------
def test_background_median_ignores_passing_cells_and_gets_the_noise():
    rng = np.random.default_rng(1)
    bg = _walls_background()
    # A cell crossing the field: any pixel is covered in < 20 % of the 100 frames.
    c0 = _cell_contrast(10.0, AXIS, 8, 18, body=0.3)[0]
    cs = [np.roll(c0, 2 * k, axis=1) for k in range(100)]
    frames = _frames(cs, bg, rng, noise=2.0)
    model = estimate_background(frames, n_frames=100)
    inner = slice(12, 52)
    err = model.image[inner] - bg[inner]
    # The median of 100 samples of N(0, 2) has sd 1.25 * 2 / 10 = 0.25; the median of
    # integers is an integer or a half (+-0.25 more), and a pixel under the cell in
    # 10 of the frames has its median shifted by ~0.14 sd = 0.3: rms < 0.5.
    assert np.sqrt(np.mean(err**2)) < 0.5
    # Without the cells the cell-covered pixels would not stand out: no pixel is off
    # by more than the cell's contrast would make it (0.3 * 150 = 45 counts) / 10.
    assert np.abs(err).max() < 4.5
    # Noise: 1.4826 MAD estimates sd = sqrt(2^2 + 1/12) = 2.02; where the cell covers a
    # pixel in 10 % of the frames those samples are outliers, which raise the MAD to
    # the 0.5 / 0.9 quantile: 0.765 / 0.674 = 1.13 times; the median over the image
    # lies between the two.
    assert 2.02 * 0.95 < np.median(model.sigma[inner]) < 2.02 * 1.13 * 1.05


def test_background_of_a_video_reads_at_most_n_frames(tmp_path):
    from ptv.io import write_avi

    import ptv

    rng = np.random.default_rng(2)
    bg = _walls_background()
    frames = _frames([np.zeros(bg.shape)] * 40, bg, rng)
    path = tmp_path / "v.avi"
    write_avi(path, iter(frames), fps=1000.0)
    with ptv.open_video(path, fps=1000.0, um_per_px=0.25) as video:
        model = estimate_background(video, n_frames=10)
    assert len(model.frames_used) == 10
    assert model.frames_used[0] == 0 and model.frames_used[-1] == 39
    assert np.abs(model.image - bg)[12:52].max() < 3.5  # 10 samples: the median of N(0, 2) within 3 sd


# -- walls -----------------------------------------------------------------------------------
@pytest.mark.parametrize("tilt", [0.0, 0.01])
def test_walls_give_axis_tilt_and_width(tilt):
    bg = _walls_background(half_width=24.0, tilt=tilt)
    walls = find_walls(bg, um_per_px=12.0 / 48.0)
    assert walls
    # Dark lines on a step (darker outside): the minimum of each line shifts outwards by
    # the same amount on both sides, so the axis is unbiased; 0.05 px covers the
    # parabola's interpolation error.
    assert walls.axis_y((COLS - 1) / 2) == pytest.approx(AXIS, abs=0.05)
    assert walls.tilt == pytest.approx(tilt, abs=2e-3)  # 8 blocks of 25 columns, rows to ~0.05 px
    # The width carries twice the outward shift of a line minimum on a step (a line of
    # sigma 1.3 px, 15 % darker outside: about 0.3 px each): 48.6 px, within 2 %.
    assert walls.width_px == pytest.approx(48.0 / np.sqrt(1 + tilt**2), rel=0.02)
    assert walls.um_per_px_from_width == pytest.approx(0.25, rel=0.02)


def test_walls_warn_when_the_pixel_size_disagrees_with_the_width():
    bg = _walls_background(half_width=24.0)
    with pytest.warns(ChannelScaleWarning, match="pixel size would be"):
        walls = find_walls(bg, um_per_px=0.25 * 1.2)  # 20 % off: 48 px would be 13.8 um
    assert walls.um_per_px_from_width == pytest.approx(0.25, rel=0.02)  # as above
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        find_walls(bg, um_per_px=0.25 * 1.03)  # 3 % (plus the 1.3 % bias): silent


def test_no_walls_is_a_falsy_result_not_an_error():
    walls = find_walls(np.full((40, 100), 100.0))
    assert not walls and "no pair" in walls.reason
    assert walls.axis_y(0) == pytest.approx(19.5)


# -- segmentation ------------------------------------------------------------------------------
def _one(frame, model, walls, **kw):
    cells, labels = detect_cells(frame, model, walls, um_per_px=0.25, **kw)
    return cells, labels


@pytest.mark.parametrize("xc", [80.0, 80.3, 80.5, 80.8])
def test_nose_and_tail_of_a_rimmed_ellipse(xc):
    rng = np.random.default_rng(int(xc * 10))
    bg = _walls_background()
    c, (rear, nose) = _cell_contrast(xc, AXIS, 9.0, 17.0, rim_px=0.8)
    frame = _frames([c], bg, rng)[0]
    model = _background(bg)
    cells, labels = _one(frame, model, find_walls(bg, um_per_px=0.25))
    assert len(cells) == 1
    r = cells.iloc[0]
    # The rim line is centred on the outline; the body inside it shifts the rim's
    # maximum inwards by a fraction of the rim width (0.8 px): 0.35 px allows that
    # plus the noise (2 counts on a 60-count rim, 3-row band: ~0.05 px).
    assert r.nose_x == pytest.approx(nose, abs=0.35)
    assert r.tail_x == pytest.approx(rear, abs=0.35)
    assert r.rear_x == r.tail_x  # per frame the rear surface is the outline (the track finds dimples)
    assert r.x == pytest.approx(xc, abs=0.3)  # mask centroid of a symmetric cell
    assert r.y == pytest.approx(AXIS, abs=0.3)
    assert r.asymmetry < 0.05  # mirror-symmetric: only noise and pixelization remain
    assert abs(r.offset_y) < 0.3
    assert not r.partial and r.n_rims == 2
    # The mask covers the outline (area of the ellipse 481 px) plus the rim's outer
    # flank down to the threshold (5 x 0.28 x 2 counts of a 60-count rim: out to
    # 2 rim widths, 1.6 px, plus 1 px of smoothing: 2.6 px all round): the ellipse
    # with semi-axes 11.6 and 19.6 has 1.49 x as much; at most 1.8 x.
    assert 1.0 * np.pi * 9 * 17 < r.area < 1.8 * np.pi * 9 * 17
    assert labels.max() == 1 and (labels == 1).sum() == r.area


def test_step_edge_without_rim_uses_half_contrast():
    rng = np.random.default_rng(3)
    bg = _walls_background()
    c, (rear, nose) = _cell_contrast(100.2, AXIS, 10.0, 16.0, body=0.3, rim=0.0)
    c = ndimage.gaussian_filter(c, 0.8)  # an optical blur; the edge stays at the half level
    frame = _frames([c], bg, rng)[0]
    cells, _ = _one(frame, _background(bg), find_walls(bg, um_per_px=0.25))
    r = cells.iloc[0]
    # Half the plateau crossed on a blurred step of an ellipse: the curvature of the
    # outline across the 3-row band and the blur move it by < 0.2 px; noise 0.05 px.
    assert r.nose_x == pytest.approx(nose, abs=0.3)
    assert r.tail_x == pytest.approx(rear, abs=0.3)


def test_flow_towards_minus_x_swaps_nose_and_tail():
    rng = np.random.default_rng(4)
    bg = _walls_background()
    c, (rear, nose) = _cell_contrast(90.0, AXIS, 9.0, 17.0, rim_px=0.8)
    frame = _frames([c], bg, rng)[0]
    walls = find_walls(bg, um_per_px=0.25)
    plus, _ = _one(frame, _background(bg), walls)
    minus, _ = _one(frame, _background(bg), walls, flow_direction="-x")
    assert minus.nose_x.iloc[0] == plus.tail_x.iloc[0]
    assert minus.tail_x.iloc[0] == plus.nose_x.iloc[0]


def test_off_axis_cell_is_asymmetric_with_its_offset():
    rng = np.random.default_rng(5)
    bg = _walls_background()
    c, _ = _cell_contrast(90.0, AXIS + 8.0, 14.0, 7.0)
    cells, _ = _one(_frames([c], bg, rng)[0], _background(bg), find_walls(bg, um_per_px=0.25))
    r = cells.iloc[0]
    assert r.offset_y == pytest.approx(8.0, abs=0.3)
    # Mirror about the axis: the ellipse (half-height 7) and its image (16 px lower)
    # overlap nowhere: asymmetry 1 (no contrast in common).
    assert r.asymmetry > 0.9


def test_off_axis_cell_is_measured_on_the_channel_axis():
    # An ellipse (semi-axes 14 x 7 px) 4 px below the axis: the axis row crosses its
    # outline at x = xc +- 14 sqrt(1 - (4/7)^2), obliquely (the outline's normal 55
    # degrees from the row), where nose and tail are defined (DESIGN: on the axis).
    rng = np.random.default_rng(15)
    bg = _walls_background()
    half = 14.0 * np.sqrt(1.0 - (4.0 / 7.0) ** 2)
    noses, tails = [], []
    for k in range(8):
        xc = 60.0 + 10.3 * k
        c, _ = _cell_contrast(xc, AXIS + 4.0, 14.0, 7.0)
        cells, _ = _one(_frames([c], bg, rng)[0], _background(bg), find_walls(bg, um_per_px=0.25))
        noses.append(cells.nose_x.iloc[0] - (xc + half))
        tails.append(cells.tail_x.iloc[0] - (xc - half))
    # Not on the cell's own row (which would put them 2.5 px further out): within the
    # goal, 0.5 px (median over sub-pixel positions), on both ends.
    assert abs(np.median(noses)) < 0.5 and abs(np.median(tails)) < 0.5
    # A cell that does not reach the axis (its outline ends 3 px short of it) has no
    # nose or tail there.
    c, _ = _cell_contrast(100.0, AXIS + 10.0, 14.0, 7.0)
    cells, _ = _one(_frames([c], bg, rng)[0], _background(bg), find_walls(bg, um_per_px=0.25))
    r = cells.iloc[0]
    assert np.isnan(r.nose_x) and np.isnan(r.tail_x) and r.n_rims == 0
    assert r.offset_y == pytest.approx(10.0, abs=0.3)


def test_without_walls_the_edges_are_on_the_centroid_row():
    # No walls known: no channel axis, so nose and tail are read on the row through
    # the centroid; there the outline of the ellipse 10 px below the middle is crossed
    # at right angles, at xc +- 9 (the tolerance of the rimmed ellipse above), not at
    # xc +- 6.7 where the middle row crosses it.
    rng = np.random.default_rng(17)
    bg = np.full((ROWS, COLS), LEVEL)
    c, (rear, nose) = _cell_contrast(100.0, AXIS + 10.0, 9.0, 15.0, rim_px=0.8)
    cells, _ = _one(_frames([c], bg, rng)[0], _background(bg), None)
    r = cells.iloc[0]
    assert r.nose_x == pytest.approx(nose, abs=0.35)
    assert r.tail_x == pytest.approx(rear, abs=0.35)


def test_tilted_cell_has_a_skew():
    rng = np.random.default_rng(6)
    bg = _walls_background()
    fy, fx = np.mgrid[0:ROWS, 0:COLS]
    ang = np.radians(15.0)
    u = (fx - 100) * np.cos(ang) + (fy - AXIS) * np.sin(ang)
    v = -(fx - 100) * np.sin(ang) + (fy - AXIS) * np.cos(ang)
    c = 0.3 * ((u / 16) ** 2 + (v / 6) ** 2 <= 1)
    cells, _ = _one(_frames([ndimage.gaussian_filter(c, 0.7)], bg, rng)[0], _background(bg),
                    find_walls(bg, um_per_px=0.25))
    # The principal axis of the mask is the ellipse's, 15 degrees from x (towards +y);
    # pixelization of a 16 x 6 px ellipse: about 1 degree.
    assert cells.skew_deg.iloc[0] == pytest.approx(15.0, abs=1.5)


def test_cut_by_the_border_is_partial_with_nan_edge():
    rng = np.random.default_rng(7)
    bg = _walls_background()
    c, (rear, nose) = _cell_contrast(COLS - 4.0, AXIS, 9.0, 17.0)
    cells, _ = _one(_frames([c], bg, rng)[0], _background(bg), find_walls(bg, um_per_px=0.25))
    r = cells.iloc[0]
    assert r.partial and np.isnan(r.nose_x)
    assert r.tail_x == pytest.approx(rear, abs=0.35)  # the rear edge is whole (as above)


def test_no_cells_and_tracers_only_give_an_empty_table():
    rng = np.random.default_rng(8)
    bg = _walls_background()
    model = _background(bg)
    walls = find_walls(bg, um_per_px=0.25)
    blank = _frames([np.zeros(bg.shape)], bg, rng)[0]
    cells, labels = _one(blank, model, walls)
    assert len(cells) == 0 and labels.max() == 0 and "nose_x" in cells.columns
    # Tracers (Gaussian spots, sigma 1.4 px, peak contrast 0.45) are not cells.
    y, x = np.mgrid[0:ROWS, 0:COLS]
    spots = sum(0.45 * np.exp(-((x - cx) ** 2 + (y - cy) ** 2) / (2 * 1.4**2))
                for cx, cy in [(30, 25), (90, 40), (150, 31)])
    cells, _ = _one(_frames([spots], bg, rng)[0], model, walls)
    assert len(cells) == 0


@pytest.mark.parametrize("value", [255, 0])
def test_saturated_frame_gives_no_cells(value):
    bg = _walls_background()
    frame = np.full(bg.shape, value, np.uint8)
    cells, labels = _one(frame, _background(bg), find_walls(bg, um_per_px=0.25))
    assert len(cells) == 0 and labels.max() == 0


def test_flicker_does_not_make_cells():
    rng = np.random.default_rng(9)
    bg = _walls_background()
    frame = _frames([np.zeros(bg.shape)], bg * 1.1, rng)[0]  # 10 % brighter illumination
    cells, _ = _one(frame, _background(bg), find_walls(bg, um_per_px=0.25))
    assert len(cells) == 0


def test_sixteen_bit_frames_and_bright_cells():
    rng = np.random.default_rng(10)
    bg = _walls_background() * 100  # 16-bit levels
    c, (rear, nose) = _cell_contrast(70.0, AXIS, 9.0, 17.0)
    frame = _frames([-c], bg, rng, noise=200.0, dtype=np.uint16)[0]  # brighter than the background
    model = _background(bg, noise=200.0)
    walls = find_walls(bg, um_per_px=0.25)
    for polarity in ("bright", "both"):
        cells, _ = detect_cells(frame, model, walls, um_per_px=0.25, polarity=polarity)
        assert len(cells) == 1
        if polarity == "bright":
            assert cells.nose_x.iloc[0] == pytest.approx(nose, abs=0.35)
    cells, _ = detect_cells(frame, model, walls, um_per_px=0.25, polarity="dark")
    assert len(cells) == 0


def test_two_cells_far_apart_and_their_mask_margin():
    rng = np.random.default_rng(11)
    bg = _walls_background()
    c1, e1 = _cell_contrast(50.0, AXIS, 9.0, 17.0)
    c2, e2 = _cell_contrast(140.0, AXIS, 9.0, 17.0)
    cells, labels = _one(_frames([c1 + c2], bg, rng)[0], _background(bg), find_walls(bg, um_per_px=0.25))
    assert len(cells) == 2
    cells = cells.sort_values("x")
    assert cells.nose_x.to_numpy() == pytest.approx([e1[1], e2[1]], abs=0.35)
    m0, m3 = cell_mask(labels, 0), cell_mask(labels, 3.0)
    assert (m0 == (labels > 0)).all()
    # Growing by 3 px: every added pixel lies within 3 px of a cell, and all such pixels are added.
    d = ndimage.distance_transform_edt(labels == 0)
    assert (m3 == (d <= 3.0)).all() and m3.sum() > m0.sum()


def test_bad_input():
    from ptv.errors import InputError

    bg = _walls_background()
    model = _background(bg)
    with pytest.raises(InputError, match="differs"):
        detect_cells(np.zeros((10, 10)), model)
    with pytest.raises(InputError, match="polarity"):
        detect_cells(bg, model, polarity="grey")
    with pytest.raises(InputError, match="no frames"):
        estimate_background(np.zeros((0, 5, 5)))


def test_background_under_a_slow_cell_and_the_warning():
    from ptv.detect._background import BackgroundWarning

    rng = np.random.default_rng(12)
    bg = _walls_background()
    c0 = _cell_contrast(80.0, AXIS, 8, 18, body=0.3)[0]
    under = c0 > 0.05
    # A cell that rests for 24 of the 40 frames, then leaves.  The plain median holds
    # it (and says so); leaving out the samples 3 sigma darker than the estimate
    # recovers the background (the body is 45 counts = 22 sigma dark).
    frames = _frames([c0] * 24 + [np.zeros(bg.shape)] * 16, bg, rng)
    with pytest.warns(BackgroundWarning, match="the median holds it"):
        plain = estimate_background(frames, dark_objects=False)
    assert np.median(np.abs(plain.image - bg)[under]) > 20
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        model = estimate_background(frames)
    # 16 samples of N(0, 2): the median is good to 1.25 * 2 / 4 = 0.6 counts (rms),
    # plus the half-count steps of a median of integers.
    assert np.sqrt(np.mean((model.image - bg)[under] ** 2)) < 1.0
    # Resting in 36 of 40 frames, the cell is the background for any method: a warning.
    frames = _frames([c0] * 36 + [np.zeros(bg.shape)] * 4, bg, rng)
    with pytest.warns(BackgroundWarning):
        estimate_background(frames)


def test_compiled_kernels_match_scipy():
    # The numba kernels of the per-cell measurement against the scipy calls they
    # replace, on random signals and masks: the band profile is map_coordinates (order 1,
    # "nearest") averaged over rows, bit for bit; the peaks are find_peaks' (random
    # walks: no two samples are equal, so no tie can be resolved differently).
    from scipy import signal

    from ptv.detect.cells.axial import _band_profile, _find_peaks
    from ptv.detect.cells.measure import _mirror_asymmetry

    rng = np.random.default_rng(16)
    img = rng.random((40, 60)).astype(np.float32)
    for _ in range(200):
        xs = np.arange(rng.integers(-3, 10), rng.integers(40, 65), dtype=float)
        line = rng.uniform(-2, 42) + rng.normal() * 0.05 * (xs - xs.mean())
        half = int(rng.integers(0, 4))
        offs = np.arange(-half, half + 1, dtype=float)[:, None]
        rows, cols = np.broadcast_arrays(line[None, :] + offs, xs[None, :])
        ref = ndimage.map_coordinates(img, [rows, cols], order=1, mode="nearest").astype(float).sum(axis=0)
        np.testing.assert_array_equal(_band_profile(img, line, xs, half), ref / (2 * half + 1))
    # The mirror asymmetry of random elliptical masks about a slightly tilted axis, as
    # the map_coordinates (order 1 and 0, mode "constant") formula had it: the kernel
    # sums in double precision, the formula in float32 (relative 1e-7 over ~500 px).
    Y, X = np.mgrid[0:40, 0:50]
    for _ in range(100):
        signed = (rng.random((40, 50)) - 0.2).astype(np.float32)
        own = ((X - rng.uniform(10, 40)) / rng.uniform(4, 12)) ** 2 + ((Y - rng.uniform(5, 35)) / rng.uniform(3, 9)) ** 2 <= 1
        yy, xx = np.nonzero(own)
        mr = 2 * (rng.uniform(15, 25) + rng.normal() * 0.02 * xx) - yy
        pos = np.clip(signed, 0, None)
        cm = ndimage.map_coordinates(pos * own, [mr, xx.astype(float)], order=1, mode="constant")
        mm = ndimage.map_coordinates(own.astype(float), [mr, xx.astype(float)], order=0, mode="constant")
        cv = pos[yy, xx]
        ref = min((np.abs(cv - cm)[mm > 0].sum() + cv[mm == 0].sum()) / (cv.sum() + cm.sum()), 1.0)
        assert _mirror_asymmetry(signed, own, yy, xx, mr) == pytest.approx(float(ref), abs=1e-6)
    for _ in range(500):
        x = rng.normal(size=int(rng.integers(3, 80))).cumsum()
        h, p = 0.6 * x.max() if x.max() > 0 else x.max() - 1, abs(rng.normal()) * 0.5
        np.testing.assert_array_equal(_find_peaks(x, h, p, 3), signal.find_peaks(x, height=h, prominence=p, distance=3)[0])
