"""Segmentation of red blood cells in one frame, and their nose and rear on the axis.

Pure numerics: a frame and a :class:`~ptv.detect._background.Background` in, a
table (one row per cell) and a label image out.

Method, per frame:

1. Flat-field: the frame is divided by its median ratio to the background inside
   the channel (this removes illumination flicker), and turned into the contrast
   ``c = (B - I) / B`` (positive where the frame is darker than the background) and
   the noise-normalized residual ``z = (B - I) / sigma``.
2. Threshold: the residual, smoothed by a Gaussian of ``smooth_px``, is compared
   with ``threshold`` times its own noise (the smoothed white noise of unit variance
   has the standard deviation ``1 / (2 sqrt(pi) smooth_px)``).  ``polarity`` picks
   dark cells, bright cells, or both (``|z|``: a dark rim with a bright halo).
3. Morphology: an opening (3 x 3) removes single-pixel noise, holes are filled,
   components smaller than ``min_area_px`` (tracers, noise) are dropped, and only
   the channel (between the walls, 2 px beyond them) is searched.  A faint cell that
   the threshold finds only in pieces is taken whole from the residual smoothed over
   2.5 px (``faint``).
4. Per cell: the centroid of the mask, its area, the rows it spans (``extent_y``),
   its mirror asymmetry about the channel axis, the offset of the centroid from the
   axis and the skew of its second moments; and along the channel axis (the row
   midway between the walls, which DESIGN's nose, rear and d_RBC are defined on;
   without walls, the line through the centroid parallel to the image rows) the
   contrast profile, averaged over ``2 band_px + 1`` rows, which gives the edges
   (NaN, and ``n_rims`` 0, for a cell that does not cross the axis):

   * ``nose_x``: the outer edge of the cell downstream, ``tail_x`` upstream: the
     centre of the dark rim line at the outline (Gaussian vertex of the outermost
     profile maximum, corrected for the pull of the body contrast that starts there,
     see ``_rim_shift``, which also corrects for a line that crosses the outline
     obliquely, as the axis crosses an off-axis slipper), or, where the edge has no
     rim line, the crossing of half the contrast of the adjoining plateau;
   * ``rear_x``: the rear surface on the axis, here the rear outline
     (``tail_x``).  A cup-shaped cell (croissant) seen from above has its rear
     surface on the axis at the bottom of the dimple, inside the outline, where the
     body contrast stops rising steeply: too faint to see in one frame, it is found
     by :func:`dimple_position` on the mean of the profiles of a track (kept in the
     ``profile`` column: the contrast along the axis over 7 rows, one sample per
     column from ``profile_x0``), and :mod:`ptv.track` replaces ``rear_x``.

Edges cut by the image border are NaN and the cell is ``partial``.

Touching cells (a pair with a small gap) form one component.  Its axis line then
crosses more than two strong rim lines; the component is cut across the axis between
them (at the weakest contrast between the rims of neighbouring cells, or on the rim
they share when their outlines touch), each part is measured as a cell, and the rows
say ``split``.  A component that could not be split keeps ``n_rims`` > 2, which the
track stage flags as merged.
"""

import math

import cv2
import numpy as np
import pandas as pd

from ptv.errors import InputError

from .masks import BODY_PX, _disc, _near_from_parts
from .measure import _measure, _split_columns
from .segment import (_NO_WORDS, _SQUARE3, _Buffers, _all_true, _background_arrays, _big_components, _channel,
                      _flatfield, _gain, _is_dim, _noise_floor, _threshold)

__all__ = ["detect_cells", "detect_cells_block", "iter_detect_cells", "CELL_COLUMNS"]

CELL_COLUMNS = ("frame", "x", "y", "nose_x", "rear_x", "tail_x", "area", "extent_y", "asymmetry",
                "offset_y", "skew_deg", "contrast", "partial", "n_rims", "split", "label", "profile_x0",
                "profile", "profile_noise")

_POLARITIES = ("dark", "bright", "both")

_MIN_CONTRAST = 0.015
"""A cell's pixels differ from the background by at least this fraction of the light
(smoothed over ``smooth_px``): red cells absorb or refract 5-50 % of it (the faintest
look, weak absorption in red light, ~7 %).  The threshold in noise units does not go
below it where the background's temporal noise is smaller (H.264 repeats static blocks
exactly: sigma 0.2 % of the level there, while the blocks it re-codes around a moving
cell change by 1-5 % and became hundreds of cells).  With the floor on what a static
edge changes by when it shifts (``segment._EDGE_SHIFT_PX``), 1.5 % keeps H.264 (CRF 23)
at two cells; on an uncompressed camera (noise >= 1 % of the level) the floor does not
bind and nothing changes."""

_MIN_CELL_LENGTH_UM = 2.5
"""No red cell is shorter than this along the channel axis (um; a croissant in a 10 x
12 um channel is 3.5-4.5 um from its nose to the rear of its rim, a slipper 8-10 um):
a train is not cut into parts shorter than that."""


def _empty_table():
    cols = {c: pd.Series(dtype=float) for c in CELL_COLUMNS}
    for c in ("frame", "area", "extent_y", "n_rims", "label"):
        cols[c] = pd.Series(dtype=np.int64)
    cols["partial"] = pd.Series(dtype=bool)
    cols["split"] = pd.Series(dtype=bool)
    cols["profile"] = pd.Series(dtype=object)
    return pd.DataFrame(cols)


def detect_cells(frame, background, walls=None, *, frame_index=0, polarity="both", threshold=5.0,
                 smooth_px=1.0, min_area_px=None, um_per_px=None, band_px=1, flow_direction="+x",
                 saturation=None, faint=True):
    """Segment the cells of one frame and measure them.

    Parameters
    ----------
    frame : (M, N) array_like
        One greyscale frame (any dtype).
    background : Background
        From :func:`estimate_background` for the same video.
    walls : ChannelWalls, optional
        From :func:`find_walls`; without it (or when it is falsy) the whole image is
        the channel and its axis is the middle row.
    frame_index : int
        Written to the ``frame`` column.
    polarity : {"both", "dark", "bright"}
        Cells darker, brighter, or either (``|residual|``) than the background.
    threshold : float
        Detection threshold in units of the smoothed residual's noise.
    smooth_px : float
        Gaussian smoothing of the residual before thresholding (px).
    min_area_px : float, optional
        Smallest cell (px).  Default: 6 um^2 with ``um_per_px``, else 100 px (a
        250 nm tracer's spot covers 20-70 px above the threshold; a cell 600-900 px).
    um_per_px : float, optional
        Pixel size, for the default ``min_area_px``.
    band_px : int
        The axial profile averages ``2 band_px + 1`` rows about the channel axis.
    flow_direction : {"+x", "-x"}
        Downstream direction: the nose is the downstream edge.
    saturation : float, optional
        Value of a clipped pixel (default: the dtype's maximum for integer frames).
        A frame with more than half of its channel pixels clipped yields no cells.
    faint : bool
        Also look for faint cells on the residual smoothed over 2.5 px: a cell that the
        threshold finds only in pieces, or not at all, is taken whole from there (see
        ``_faint_cells``); cells found well keep their outline.

    Returns
    -------
    cells : DataFrame
        One row per cell (``CELL_COLUMNS``); positions in px (x = column, y = row):

        ``x, y``: mask centroid; ``nose_x, tail_x``: downstream and upstream outer
        edges on the channel axis (with ``walls``; without them on the row through
        the centroid; NaN where the axis misses the cell); ``rear_x``: rear surface
        on the axis (the outline here, see the module notes); ``area`` (px, the thresholded mask,
        which includes the rim's outer flank), ``extent_y`` (rows spanned, px);
        ``asymmetry``: ``sum|c(y) - c(y')| / sum(c(y) + c(y'))`` over the cell with
        ``y'`` the mirror row about the channel axis, less what noise alone gives
        (0 for a mirror-symmetric cell, 1 for one entirely on one side); ``offset_y``: centroid minus axis row (px);
        ``skew_deg``: rotation of the mask's principal axes from x and y (degrees,
        0 for a mirror-symmetric cell); ``contrast``: mean ``(B - I) / B`` in the
        mask; ``partial``: the cell touches the left or right image border (its
        cut edge is NaN); ``n_rims``: strong rim lines on the axis line (2 for one
        cell, 3-4 when two cells overlap or touch); ``split``: cut out of a
        component of touching cells; ``label``: its value in ``labels``;
        ``profile_x0, profile, profile_noise``: the axial contrast profile (7
        rows), its first column and the noise of one sample.
    labels : (M, N) int32 ndarray
        0 for the background, ``label`` inside each cell.

    Notes
    -----
    Frames with more than half of the channel clipped give an empty table.
    """
    rows, _, labels, _ = _detect(frame, background, walls, frame_index=frame_index, polarity=polarity,
                           threshold=threshold, smooth_px=smooth_px, min_area_px=min_area_px,
                           um_per_px=um_per_px, band_px=band_px, flow_direction=flow_direction,
                           saturation=saturation, faint=faint)
    return _table(rows), labels


def detect_cells_block(frames, background, walls=None, *, start=0, margin_px=None, body_px=BODY_PX, **options):
    """:func:`detect_cells` on a block of frames: one table, a stack of label images.

    The same cells and labels as :func:`detect_cells` frame by frame (``frame`` =
    ``start + k``), without a DataFrame per frame; with ``margin_px`` also the
    near-label images of :func:`near_labels`.

    Parameters
    ----------
    frames : (T, M, N) array_like
        Consecutive frames.
    background, walls
        As for :func:`detect_cells`.
    start : int
        Index of the first frame (the ``frame`` column).
    margin_px : float, optional
        Also return ``near_labels(labels[k], margin_px, body_px=body_px)`` for every
        frame.
    body_px : float
        For the near-label images only: the radius (px) of the disc that opens each
        cell's mask first, so that the margin follows the cell's body and not the
        bumps grown by tracers touching it (:func:`cell_bodies`).  The labels and the
        cells' measurements are not changed.
    **options
        Passed to :func:`detect_cells` (not ``frame_index``).

    Returns
    -------
    cells : DataFrame
        ``CELL_COLUMNS``, the rows of all the frames in order.
    labels : (T, M, N) int32 ndarray
    near : (T, M, N) int32 ndarray or None
        None without ``margin_px``.  Under polarity "both" the label is negative
        (``-label``) where the pixel is within reach of the cell's bright halo only,
        not of its dark body (see ``_dark_parts``): a tracer there lies in the plasma,
        beyond the cell.
    """
    if "frame_index" in options:
        raise InputError("detect_cells_block numbers the frames from start: frame_index is not an option")
    block = np.asarray(frames)
    if block.ndim != 3:
        raise InputError(f"a block of frames must be 3-D (T, M, N), not of shape {block.shape}")
    # the label images are written in place, cell pixels only (a frame's worth of zeros
    # copied per frame was a tenth of the stage)
    labels = np.zeros(block.shape, np.int32)
    near = np.zeros(block.shape, np.int32) if margin_px is not None else None
    rows = []
    work = _Buffers()  # the per-frame scratch images, allocated once per block
    for k in range(block.shape[0]):
        r, parts, _, dark = _detect(block[k], background, walls, frame_index=int(start) + k, out=labels[k],
                                    work=work, **options)
        rows.extend(r)
        if near is not None and r:
            _near_from_parts(parts, margin_px, body_px, near[k])
            if dark is not None and any(d[1].size != p[1].size for d, p in zip(dark, parts)):
                # the pixels near a cell's bright halo only (not its dark body): negative
                body = np.zeros_like(near[k])
                _near_from_parts([d for d in dark if d[1].size], margin_px, body_px, body)
                np.copyto(near[k], np.where(body != 0, body, -near[k]))
    return _table(rows), labels, near


def _detect(frame, background, walls=None, *, frame_index=0, polarity="both", threshold=5.0,
            smooth_px=1.0, min_area_px=None, um_per_px=None, band_px=1, flow_direction="+x",
            saturation=None, faint=True, out=None, work=None):
    """Body of :func:`detect_cells`: the rows (dicts), the cells' pixels, the label image and
    the cells' dark pixels.

    ``parts``: ``(label, rows, columns)`` of each cell's pixels; the fourth item, under
    polarity "both", the same of each cell's dark part (:func:`_dark_parts`), else None.  The label image is
    written into ``out`` (zeros, the frame's shape) when given, else into a new one.
    ``work``: the :class:`_Buffers` of the scratch images (reused across the frames of
    a block; nothing in the results refers to them).
    """
    work = _Buffers() if work is None else work
    if polarity not in _POLARITIES:
        raise InputError(f"polarity must be one of {_POLARITIES}, not {polarity!r}")
    if flow_direction not in ("+x", "-x"):
        raise InputError(f"flow_direction must be '+x' or '-x', not {flow_direction!r}")
    raw = np.asarray(frame)
    if raw.ndim != 2:
        raise InputError(f"a frame must be a 2-D image, not of shape {raw.shape}")
    if raw.shape != background.shape:
        raise InputError(f"frame shape {raw.shape} differs from the background's {background.shape}")
    rows, cols = raw.shape
    down = 1 if flow_direction == "+x" else -1
    integer = np.issubdtype(raw.dtype, np.integer)
    if saturation is None and integer:
        saturation = np.iinfo(raw.dtype).max
    bg, sig_c, sig_z, (bg_finite, sig_c_finite) = _background_arrays(background)
    zs_noise = 1.0 / (2.0 * math.sqrt(math.pi) * smooth_px) if smooth_px > 0 else 1.0
    # the thresholds are not let fall below a contrast floor (compressed video, see
    # _noise_floor): the fine one at _MIN_CONTRAST, the coarse look's at half of it
    coarse_px = _coarse_px(background, sig_c, threshold) if faint and smooth_px > 0 else _COARSE_PX
    sig_z, sig_c_coarse = _noise_floor(background, sig_c, sig_z, (_MIN_CONTRAST, threshold * zs_noise),
                                       (0.5 * _MIN_CONTRAST, threshold / (2.0 * math.sqrt(math.pi) * coarse_px)))

    if walls is not None and walls:
        inside, band = _channel(walls, raw.shape)
        tilt = walls.tilt
        axis_y = walls.axis_y
    else:
        inside, band = None, (0, rows)
        tilt = 0.0

        def axis_y(x):
            return np.full(np.shape(x), (rows - 1) / 2.0)
    labels = np.zeros(raw.shape, np.int32) if out is None else out
    if band[1] <= band[0]:
        return [], [], labels, None
    # Only the rows of the channel (2 px beyond the walls) can hold a cell: the
    # per-pixel work is done on them, plus enough rows for the smoothing to see the
    # same neighbourhood as on the whole frame (below, ``pad``).
    b0, b1 = band
    gain = _gain(raw[b0:b1], bg[b0:b1], inside[b0:b1] if inside is not None else None, saturation, integer,
                 bg_finite, dim=integer and _is_dim(background))
    if not gain > 0:  # also NaN: more than half of the channel clipped, or no usable pixel
        return [], [], labels, None
    pad = int(math.ceil(4.0 * smooth_px)) + 2 if smooth_px > 0 else 1
    p0, p1 = max(b0 - pad, 0), min(b1 + pad, rows)
    # The flat-fielded contrast (B - I) / B and the residual (B - I) / sigma of the
    # rows p0:p1 (its sign by the polarity) in one compiled pass, with numpy's dtypes
    # and roundings (float32 frame / float32 gain; the arrays' own promotions).
    contrast = work.get("contrast", raw.shape, np.float32)
    z = work.get("z", (p1 - p0, cols), np.result_type(np.float32, sig_z.dtype))
    _flatfield(raw, bg, sig_z, np.float32(gain), p0, p1, _POLARITIES.index(polarity), contrast, z)
    # OpenCV's separable filters, morphology, flood fill and labelling are several
    # times faster than scipy.ndimage's here.
    if smooth_px > 0:
        zs = cv2.GaussianBlur(z if z.dtype == np.float32 else z.astype(np.float32), (0, 0), smooth_px,
                              dst=work.get("zs", z.shape, np.float32), borderType=cv2.BORDER_REFLECT)
    else:
        zs = z
    thr = threshold * zs_noise
    # the comparison in numpy's type for ``zs > thr`` (a Python float takes zs's dtype)
    thr = np.result_type(zs, thr).type(thr)
    mask = work.get("mask", zs.shape, np.uint8)
    _threshold(zs, thr, inside[p0:p1] if inside is not None else _all_true(zs.shape), mask)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, _SQUARE3, dst=work.get("opened", mask.shape, np.uint8))
    if min_area_px is None:
        min_area_px = 6.0 / um_per_px**2 if um_per_px else 100.0
    # the shortest red cell along the channel axis, for the cuts of a train
    min_part_px = _MIN_CELL_LENGTH_UM / (um_per_px if um_per_px else 0.23)
    # the components big enough to be cells once their holes are filled, in raster
    # order of their first pixel (as ndimage.label numbers them), each one's pixels in
    # raster order
    words = mask.view(np.uint64) if mask.shape[1] % 8 == 0 and mask.flags.c_contiguous else _NO_WORDS
    yy_all, xx_all, offs = _big_components(mask, words, float(min_area_px), True)
    comps = [(yy_all[offs[q]:offs[q + 1]], xx_all[offs[q]:offs[q + 1]]) for q in range(offs.size - 1)]
    if smooth_px > 0 and faint:
        comps = _faint_cells(contrast[p0:p1], sig_c_coarse[p0:p1], _POLARITIES.index(polarity), comps, thr / zs_noise,
                             inside[p0:p1] if inside is not None else None, float(min_area_px), work, coarse_px)
    if not comps:
        return [], [], labels, None
    # Profiles of the cells' contrast use the polarity's sign (bright cells: -c).
    signed = contrast if polarity != "bright" else np.negative(contrast, out=contrast)
    geom = dict(signed=signed, sig_c=sig_c, axis_y=axis_y, tilt=tilt, band_px=band_px, down=down, cols=cols,
                on_axis=inside is not None, noise_finite=sig_c_finite, faint_profile=coarse_px > _COARSE_PX)
    res = []
    parts_out = []
    next_label = 1
    for yy, xx in comps:
        yy = yy + p0
        parts = [(yy, xx)]
        whole = _measure(yy, xx, **geom)
        cuts, shared = _split_columns(whole, min_part_px) if whole["n_rims"] >= 3 else ([], False)
        clips = [(-np.inf, np.inf)]
        if cuts:
            edges = [-np.inf, *cuts, np.inf]
            # A shared rim belongs to both cells: their profiles keep 3 px beyond the cut.
            slack = 3.0 if shared else 0.0
            parts, clips = [], []
            for lo, hi in zip(edges[:-1], edges[1:]):
                sel = (xx >= lo) & (xx < hi)
                if sel.sum() >= 0.25 * min_area_px:
                    parts.append((yy[sel], xx[sel]))
                    clips.append((lo - slack, hi + slack))
        for (pyy, pxx), clip in zip(parts, clips):
            r = whole if len(parts) == 1 else _measure(pyy, pxx, clip=clip, **geom)
            labels[pyy, pxx] = next_label
            r.update(frame=int(frame_index), label=next_label, split=len(parts) > 1)
            parts_out.append((next_label, pyy, pxx))
            next_label += 1
            res.append(r)
    dark = _dark_parts(parts_out, signed, smooth_px) if polarity == "both" and parts_out else None
    return res, parts_out, labels, dark


_DARK_MIN_SHARE = 0.25
"""A cell whose dark part (:func:`_dark_parts`) is under this share of its pixels is
taken whole for the tracers' near-label image (a bright cell: its body is what the
threshold found)."""


_DARK_GROW_PX = 2
"""The dark part of a cell (:func:`_dark_parts`) grown by this many px (0.46 um at 0.23
um/px), within the cell's pixels: the footprint of a tracer's spot (sigma 0.6-0.9 px;
2 px is 2.2-3.3 sigma), so that a detection is dropped when its spot overlaps the
cell's image."""

_IMAGE_FRACTION = 0.25
"""The cell's image for the tracers' near-label image (:func:`_dark_parts`): its pixels
whose smoothed contrast reaches this share of the cell's peak (the ``_IMAGE_PEAK_PCT``
percentile of its dark pixels' contrast), with the holes they enclose; 0: every dark
pixel (the code before 24 December 2026).  The segmentation's threshold (5 sigma of
the noise) follows the rim's tail into the plasma, 1-2 um beyond the true outline on
bench_foreign's looks (``benchmarks/bench_cell_mask.py``: 1.0-1.2 um at the sides on
the base look, 1.5-2.2 um on H.264 at crf 20), and its label dropped the tracers there
(issue 15); half the peak lies 0.2-0.3 um beyond the outline of a filled or rimmed
cell (the rim's darkest line is the outline's).  The pixels of the label beyond the
image keep a negative label (left out of the tracers' local mean, as the halo's).  Its
cost: what joins a cell's label beyond its image is no longer masked with it
(bench_robustness's tracers-rings, 270 frames: link precision 0.958 -> 0.926, the
defocused tracers' rings joined to the cells; every other look of the matrix measured
the same or better).  At 0.5 a cell seen through a shallow depth of field (its
in-focus section dark, the rest faint) has its faint part outside its image, and its
texture there is detected as tracers: bench_robustness (540 frames, the lead's run of
24 December 2026 on the merged code) cells-section link precision 0.910, section+
vignetting 0.961, rings+mjpeg 0.947 at 0.5 against 0.998, 0.999, 0.954 at 0.25 and
0.998, 0.999, 0.968 at 0 (the code before); in-focus recall baseline 0.987 / 0.973 /
0.972, cells-rim 0.995 / 0.980 / 0.980; bench_foreign h264-crf20 recall 0.936 at 0.5,
0.902 at 0.25, rim-cells 0.985 / 0.977, base 0.985 / 0.983, fluorescence 0.966 both
(the blobs of the tracers' sign, ``_CellStage.masked_whole``, give its gain).  0.25
keeps every goal that 0 meets and part of 0.5's recall near the cells."""
_IMAGE_PEAK_PCT = 95.0
_IMAGE_FRACTION_BRIGHT = 0.5
"""The same share for a blob with almost no dark part (a bright cell, or bright tracers
crowded into one blob: fluorescence's trapped ones, whose image at half their peak is
their spots' cores, which the body's opening removes)."""


_IMAGE_FRACTION_CORE = 0.5
"""The core of a dark cell's image: its pixels at this share of its peak or more (the
outline lies at about half the rim's darkness).  Its pixels between ``_IMAGE_FRACTION``
and this share join the image where they are thick (:func:`_thick_faint`)."""
_FAINT_OPEN_PX = 0
"""Radius (px) of the disc that opens a cell's faint part (its pixels between
``_IMAGE_FRACTION`` and ``_IMAGE_FRACTION_CORE`` of its peak) before it joins the core
(:func:`_thick_faint`); 0 (the default): the whole faint part joins (the image at
``_IMAGE_FRACTION``).  2 px was measured on both matrices (benchmarks/bench_cell_mask.py,
24 December 2026): it keeps the tracers beside a wide rim's tail (h264-crf18 recall
0.943 -> 0.96, d6-T25 0.932 -> 0.96) but lets the tracers on a section-look cell's faint
body back in (cells-section link precision 0.998 -> 0.877): off until a rule tells the
two apart."""


def _thick_faint(core, low, ry, rx, shape):
    """The cell's image: its core and the thick regions of its faint part.

    ``core``, ``low``: the cell's pixels (at ``ry, rx`` on a box of ``shape``) at
    ``_IMAGE_FRACTION_CORE`` and at ``_IMAGE_FRACTION`` of its peak or more (bool, per
    pixel).  A rim's tail is a band 1-3 px wide hugging the outline, between a
    quarter and a half of the peak: opened by a disc of ``_FAINT_OPEN_PX`` it is gone,
    and the tracers 0.5-1.5 um from the outline are kept.  A cell seen through a shallow
    depth of field (its in-focus section dark, the rest of the body faint) has its
    faint part extended, as wide as the cell: it stays, and the tracers on its texture
    are dropped.
    """
    m = np.zeros((shape[0] + 2, shape[1] + 2), np.uint8)  # a frame of 0s
    m[ry[low & ~core] + 1, rx[low & ~core] + 1] = 1
    thick = cv2.morphologyEx(m, cv2.MORPH_OPEN, _disc(_FAINT_OPEN_PX))
    return core | (thick[ry + 1, rx + 1] != 0)


def _dark_parts(parts, signed, smooth_px):
    """Each cell's pixels without its bright halo, for the tracers' near-label image.

    (The halo's pixels keep a negative label there: the tracer detector leaves them out
    of its local mean, as the cell's body, but its detections on them are not dropped.)

    Under polarity "both" a cell's component holds every pixel that differs from the
    background, and a bright-field cell out of focus has a bright halo 6-8 px wide
    around its dark outline (refraction at its edge): a tracer on the halo lies in
    the plasma, beyond the cell, yet the halo's label dropped it as on the cell
    (bench_robustness's cells-halo: recall 0.01 at 1-1.5 um from the outline).  The
    cell's body is its dark part: the pixels of the component darker than the
    background (the signed contrast, smoothed over ``smooth_px`` as for the
    threshold, above 0; of those, the cell's image: at least ``_IMAGE_FRACTION`` of
    its peak contrast), with the holes that part encloses (a bright centre inside a
    dark outline belongs to the cell), grown by ``_DARK_GROW_PX`` (a tracer's
    footprint) within the cell's pixels.  A blob with almost no dark part (a bright
    cell, or bright tracers crowded into one blob) has its bright part at least
    ``_IMAGE_FRACTION_BRIGHT`` of its peak as its image: a bright cell keeps its body, a
    cluster of spots their cores, which the body's opening (``BODY_PX``) removes.
    ``parts``: ``(label, rows, columns)``.
    """
    out = []
    g = int(math.ceil(3.0 * smooth_px)) + 1 if smooth_px > 0 else 0
    for obj, yy, xx in parts:
        r0, r1 = max(int(yy.min()) - g, 0), min(int(yy.max()) + 1 + g, signed.shape[0])
        c0, c1 = max(int(xx.min()) - g, 0), min(int(xx.max()) + 1 + g, signed.shape[1])
        sub = np.nan_to_num(signed[r0:r1, c0:c1], nan=0.0, posinf=0.0, neginf=0.0)
        if smooth_px > 0:
            sub = cv2.GaussianBlur(sub, (0, 0), smooth_px, borderType=cv2.BORDER_REFLECT)
        c = sub[yy - r0, xx - c0]
        dark = c > 0
        n = int(np.count_nonzero(dark))
        frac, bright = _IMAGE_FRACTION, False
        if n < _DARK_MIN_SHARE * dark.size:
            if not _IMAGE_FRACTION > 0:
                out.append((obj, yy, xx))
                continue
            # a bright blob: its image is its bright part (a bright cell's body stays
            # whole; a cluster of bright tracers, fluorescence's trapped ones, shrinks to
            # their spots, which the body's opening then removes)
            c = np.negative(c)
            dark = c > 0
            frac, bright = _IMAGE_FRACTION_BRIGHT, True
            if not dark.any():  # neither dark nor bright (a flat blob): whole, as before
                out.append((obj, yy, xx))
                continue
        if _IMAGE_FRACTION > 0:
            # the cell's image: where its contrast reaches a share of its own peak (the
            # outline at about half the rim's darkness), not the noise threshold's reach
            peak = float(np.percentile(c[dark], _IMAGE_PEAK_PCT))
            thick = not bright and _FAINT_OPEN_PX > 0 and _IMAGE_FRACTION < _IMAGE_FRACTION_CORE
            core = dark & (c >= _IMAGE_FRACTION_CORE * peak) if thick else None
            dark &= c >= frac * peak
            if thick:  # (a dark cell: its core and the thick regions of its faint part)
                dark = _thick_faint(core, dark, yy - r0, xx - c0, (r1 - r0, c1 - c0))
        if dark.all():
            out.append((obj, yy, xx))
            continue
        m = np.zeros((r1 - r0 + 2, c1 - c0 + 2), np.uint8)  # a frame of 0s: the outside is connected
        m[yy[dark] - r0 + 1, xx[dark] - c0 + 1] = 1
        flood = np.zeros((m.shape[0] + 2, m.shape[1] + 2), np.uint8)
        cv2.floodFill(m, flood, (0, 0), 2)
        body = (m != 2).view(np.uint8)  # dark, or enclosed by the dark part
        # the edge's dark side, blurred into the halo, turns bright up to ~0.5 um inside the
        # outline (ptv.synth's cells-halo: 116 of the 118 false track positions lay there)
        body = cv2.dilate(body, _disc(_DARK_GROW_PX))
        keep = body[yy - r0 + 1, xx - c0 + 1] != 0
        out.append((obj, yy[keep], xx[keep]))
    return out


_COARSE_PX = 2.5
"""Smoothing (px) of the second, coarser look for faint cells (:func:`_faint_cells`)."""
_FAINT_CONTRAST = 0.04
"""The faintest cell the coarse look is made to see (fraction of the light, its body
smoothed over the coarse scale): a cell in fluorescence, darkening a dim background by
its absorption, removes 3-10 % of it (ptv.synth's: ~7 %, under a per-pixel noise of
14 % of the level)."""
_COARSE_MAX_PX = 6.0
"""The coarse look's largest smoothing (px): a quarter of a red cell's 8 um, at 0.23
um/px (its body, smoothed, still stands above its own halo of noise)."""
_COARSE_CACHE = {}


def _coarse_px(background, sig_c, threshold):
    """The coarse look's smoothing (px): ``_COARSE_PX``, or more where the per-pixel noise is
    so large that a cell of ``_FAINT_CONTRAST`` would stay under ``threshold`` sigmas of the
    noise averaged over it (``sigma_c / (2 sqrt(pi) s)`` for a Gaussian of ``s`` px), up to
    ``_COARSE_MAX_PX``.  The median contrast noise of the image decides (cached)."""
    key = (id(sig_c), float(threshold))
    hit = _COARSE_CACHE.get(key)
    if hit is not None and hit[0] is sig_c:
        return hit[1]
    noise = float(np.nanmedian(sig_c))
    need = threshold * noise / (2.0 * math.sqrt(math.pi) * _FAINT_CONTRAST) if math.isfinite(noise) else 0.0
    px = min(max(_COARSE_PX, need), _COARSE_MAX_PX)
    if len(_COARSE_CACHE) >= 4:
        _COARSE_CACHE.pop(next(iter(_COARSE_CACHE)), None)
    _COARSE_CACHE[key] = (sig_c, px)
    return px
_FAINT_MIN_AREA = 4.0  # a coarse component's least area, in units of min_area_px
_CORE = np.ones((2 * 5 + 1, 1), np.uint8)  # the coarse look stays 3 px inside the walls


def _faint_cells(contrast, sig_c, mode, comps, thr_sigma, inside, min_area_px, work, coarse_px=_COARSE_PX):
    """The components, with those of faint cells taken from a coarser smoothing.

    A cell of low contrast (~0.1 on a noisy camera) rises above the threshold of the
    finely smoothed residual only in pieces; smoothed over ``_COARSE_PX`` (the noise of
    the smoothed residual falls as 1 / smoothing, a cell is 15-40 px across) it is one
    component.  Each component of that coarse mask (thresholded at the same number of
    its own noise sigmas, holes filled, 3 px inside the walls, whose dark lines the
    coarse smoothing spreads) replaces what the fine mask holds of it when that is no
    component of at least ``min_area_px`` or a single one covering less than half of
    it; where the fine mask holds two or more such components, they stay (two cells
    near each other, which the coarse smoothing may bridge; or pieces of one cell,
    which the track stage joins), and so does a fine component that covers half of its
    coarse one or more (a cell seen well: its outline from the fine mask, as before).
    A coarse component must be 4 times the smallest cell (a defocused tracer's blob
    grows in the coarse mask).  Components in raster order of their first pixel.
    """
    # the signed residual (B - I) / sigma, smoothed, then given the polarity's sign (the
    # absolute value of noise, smoothed, would stand above zero everywhere)
    z = np.divide(contrast, sig_c, out=work.get("zsigned", contrast.shape, np.float32), dtype=np.float32)
    np.nan_to_num(z, copy=False, nan=0.0, posinf=0.0, neginf=0.0)
    if coarse_px > _COARSE_PX:
        # a noisy camera's look (the smoothing widened for the noise): each pixel's
        # residual clipped to 3 of its own sigmas first, so that a tracer's spot (tens of
        # sigmas in a few px: bright in fluorescence) does not spread into a cell-sized
        # blob, while a faint cell (a fraction of a sigma per px) is as it was
        np.clip(z, -3.0, 3.0, out=z)
    zc = cv2.GaussianBlur(z, (0, 0), coarse_px, dst=work.get("zc", z.shape, np.float32),
                          borderType=cv2.BORDER_REFLECT)
    if mode == 1:
        np.negative(zc, out=zc)
    elif mode == 2:
        np.abs(zc, out=zc)
    thr = np.float32(thr_sigma / (2.0 * math.sqrt(math.pi) * coarse_px))
    core = cv2.erode(inside.view(np.uint8), _CORE, borderType=cv2.BORDER_REPLICATE).view(bool) if inside is not None \
        else _all_true(zc.shape)
    core.flags.writeable = False  # read-only as the fine look's masks: one compiled _threshold
    m2 = work.get("mask2", zc.shape, np.uint8)
    _threshold(zc, thr, core, m2)
    words = m2.view(np.uint64) if m2.shape[1] % 8 == 0 and m2.flags.c_contiguous else _NO_WORDS
    yy2, xx2, offs2 = _big_components(m2, words, min_area_px, True)
    if offs2.size == 1:
        return comps
    owner = work.get("owner", z.shape, np.int32)
    owner[...] = 0
    for k, (yy, xx) in enumerate(comps):
        owner[yy, xx] = k + 1
    drop = set()
    add = []
    for q in range(offs2.size - 1):
        cy, cx = yy2[offs2[q]:offs2[q + 1]], xx2[offs2[q]:offs2[q + 1]]
        own = owner[cy, cx]
        inner = np.unique(own[own > 0])
        if inner.size >= 2:
            continue
        if inner.size == 1 and np.count_nonzero(own) >= 0.5 * cy.size:
            continue
        # a faint cell is cell-sized: at least 4 x the smallest cell (24 um^2 at the
        # default 6 um^2, half a red cell's projected outline); the blob of a bead
        # 5 um out of focus, spread by the coarse smoothing, stays under ~17 um^2
        if cy.size < _FAINT_MIN_AREA * min_area_px:
            continue
        drop.update(int(k) - 1 for k in inner)
        add.append((cy, cx))
    if not add:
        return comps
    out = [c for k, c in enumerate(comps) if k not in drop] + add
    out.sort(key=lambda c: (int(c[0][0]), int(c[1][0])))
    return out


_INT_COLUMNS = frozenset(("frame", "area", "extent_y", "n_rims", "label"))
_BOOL_COLUMNS = frozenset(("partial", "split"))


def _table(rows):
    """The cells' DataFrame from their dicts (typed column arrays: cheaper than records)."""
    if not rows:
        return _empty_table()
    cols = {}
    for c in CELL_COLUMNS:
        v = [r[c] for r in rows]
        if c == "profile":
            a = np.empty(len(v), object)
            for i, x in enumerate(v):  # (a[:] = v would broadcast equal-length arrays)
                a[i] = x
        else:
            a = np.array(v, np.int64 if c in _INT_COLUMNS else bool if c in _BOOL_COLUMNS else np.float64)
        cols[c] = a
    return pd.DataFrame(cols, copy=False)


def iter_detect_cells(video, background, walls=None, *, chunk_size=64, start=0, stop=None, **options):
    """Detect the cells of a video frame by frame, streaming.

    Parameters
    ----------
    video : Video
        A lazy :class:`ptv.io.Video` (read with ``iter_chunks``).
    background, walls
        As for :func:`detect_cells`.
    chunk_size : int
        Frames read at a time.
    start, stop : int
        Frame range.
    **options
        Passed to :func:`detect_cells`.

    Yields
    ------
    index : int
        Frame index.
    frame : (M, N) ndarray
        The frame as read (so that the caller can locate tracers in it).
    cells : DataFrame
        As from :func:`detect_cells`.
    labels : (M, N) int32 ndarray
        The cells' label image (:func:`cell_mask` turns it into a mask with a margin).
    """
    for first, block in video.iter_chunks(chunk_size, start=start, stop=stop):
        for k, frame in enumerate(block):
            cells, labels = detect_cells(frame, background, walls, frame_index=first + k, **options)
            yield first + k, frame, cells, labels
