"""Masks of the cells for the tracer detector: bodies (touching tracers' bumps
removed), a boolean mask with a margin, and the near-label image (per pixel, the
nearest cell within a margin)."""

import functools
import math

import cv2
import numpy as np
from scipy import ndimage

from ptv.errors import InputError


BODY_PX = 4.0
"""Radius (px) of the disc that opens a cell's mask before the tracers' margin is grown
(:func:`detect_cells_block`): wider than the bump a touching tracer grows on the
outline, narrower than the cell's thin parts and corners.  On the sample videos
(benchmarks/bench_near_cells.py, margin 1 px) the tracers 1-2 um from a cell are found
0.51 of the time with the masks as segmented and 0.85 from 4 px on, and the cells'
rims give no detection up to 6 px and over a hundred from 7 px (rounded corners)."""


@functools.lru_cache(maxsize=8)
def _disc(r):
    """The disc of radius r (px) that opens a cell's mask (OpenCV's ellipse element)."""
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def _crop(y0, y1, x0, x1, g, shape):
    """The box rows y0..y1, columns x0..x1 (inclusive) grown by g within the image:
    ``(r0, r1, c0, c1)``, half-open."""
    return max(y0 - g, 0), min(y1 + 1 + g, shape[0]), max(x0 - g, 0), min(x1 + 1 + g, shape[1])


def _opened(sub, r, disc):
    """A cell's mask (0/1 uint8, on its box grown by at least r + 1 px within the image)
    opened by ``disc`` (radius r), its edge replicated beyond the image border: a cell
    cut by the border continues outside it, so that its pixels on the border are kept
    (elsewhere the box's edge is background and so is the padding).  Bool, the body."""
    pad = cv2.copyMakeBorder(sub, r + 1, r + 1, r + 1, r + 1, cv2.BORDER_REPLICATE)
    opened = cv2.morphologyEx(pad, cv2.MORPH_OPEN, disc)[r + 1:-r - 1, r + 1:-r - 1]
    return (sub & opened).view(bool)


def _image_parts(lab):
    """``(label, y0, y1, x0, x1)``: the tight box of each label > 0 of a label image
    (``ndimage.find_objects`` on the box around the labelled pixels only)."""
    x0, y0, w, h = cv2.boundingRect((lab != 0).view(np.uint8))
    if w == 0 or h == 0:
        return []
    out = []
    for obj, sl in enumerate(ndimage.find_objects(lab[y0:y0 + h, x0:x0 + w]), start=1):
        if sl is not None:
            out.append((obj, sl[0].start + y0, sl[0].stop - 1 + y0, sl[1].start + x0, sl[1].stop - 1 + x0))
    return out


@functools.lru_cache(maxsize=8)
def _margin_disc(margin_px):
    """The offsets within ``margin_px`` (Euclidean, as distance_transform_edt's
    ``sqrt(dy^2 + dx^2)`` in double precision) as a 0/1 structuring element."""
    R = int(math.floor(margin_px))
    dy, dx = np.mgrid[-R:R + 1, -R:R + 1]
    disc = (np.sqrt((dy * dy + dx * dx).astype(float)) <= margin_px).astype(np.uint8)
    disc.flags.writeable = False
    return disc


def _near_write(bodies, margin_px, out):
    """Write the near-label image of cells' bodies into ``out`` (zeros).

    ``bodies``: ``(label, (y0, y1, x0, x1), (r0, c0), body)`` with the tight box of the
    cell's mask (which holds its body) and its body (bool) on a crop at (r0, c0) that
    reaches at least ``floor(margin_px) + 1`` px beyond the box (or the image border).
    A pixel within ``margin_px`` of one cell's body only gets its label: the body
    dilated by the disc of that radius (the distance to the nearest body pixel is at
    most the margin exactly when some body pixel lies within it).  Where the cells'
    boxes grown by the margin meet, a pixel may be within reach of two, and the label
    of the nearest is the one of ``distance_transform_edt`` (its indices) on the box
    around all the bodies, as :func:`near_labels` always did.
    """
    if not margin_px >= 0:  # no pixel lies within a negative (or NaN) distance
        return
    R = int(math.floor(margin_px))
    boxes = [b[1] for b in bodies]
    apart = all(a[1] + R < b[0] - R or b[1] + R < a[0] - R or a[3] + R < b[2] - R or b[3] + R < a[2] - R
                for i, a in enumerate(boxes) for b in boxes[i + 1:])
    if not apart:
        lab = np.zeros(out.shape, out.dtype)
        for obj, _, (r0, c0), body in bodies:
            lab[r0:r0 + body.shape[0], c0:c0 + body.shape[1]][body] = obj
        _near_edt(lab, margin_px, out)
        return
    disc = _margin_disc(margin_px)
    for obj, _, (r0, c0), body in bodies:
        grown = cv2.dilate(body.view(np.uint8), disc) if R > 0 else body.view(np.uint8)
        out[r0:r0 + body.shape[0], c0:c0 + body.shape[1]][grown.view(bool)] = obj


def _near_edt(lab, margin_px, out):
    """``np.where(d <= margin_px, lab[iy, ix], 0)`` (``d, (iy, ix)`` the Euclidean
    distance transform of ``lab == 0`` and its indices), into ``out`` (zeros), the
    transform run on the box around the labelled pixels grown by the margin only
    (outside it every pixel is farther than ``margin_px``)."""
    on = lab != 0
    x0, y0, w, h = cv2.boundingRect(on.view(np.uint8))
    if w == 0 or h == 0:
        return
    g = int(math.ceil(max(float(margin_px), 0.0))) + 1
    r0, r1 = max(y0 - g, 0), min(y0 + h + g, lab.shape[0])
    c0, c1 = max(x0 - g, 0), min(x0 + w + g, lab.shape[1])
    sub = lab[r0:r1, c0:c1]
    d, (iy, ix) = ndimage.distance_transform_edt(~on[r0:r1, c0:c1], return_indices=True)
    out[r0:r1, c0:c1] = np.where(d <= margin_px, sub[iy, ix], 0)


def _near_from_parts(parts, margin_px, body_px, out):
    """:func:`near_labels` of the cells ``parts`` (``(label, rows, columns)`` of their
    pixels, from :func:`_detect`) into ``out`` (zeros), without a pass over the frame."""
    if not margin_px >= 0:
        return
    r = round(float(body_px))
    g = max(r + 1, int(math.floor(margin_px)) + 1)
    disc = _disc(r) if r > 0 else None
    bodies = []
    for obj, yy, xx in parts:
        y0, y1, x0, x1 = int(yy.min()), int(yy.max()), int(xx.min()), int(xx.max())
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, g, out.shape)
        sub = np.zeros((r1 - r0, c1 - c0), np.uint8)
        sub[yy - r0, xx - c0] = 1
        bodies.append((obj, (y0, y1, x0, x1), (r0, c0), _opened(sub, r, disc) if r > 0 else sub.view(bool)))
    _near_write(bodies, margin_px, out)


def cell_bodies(labels, body_px):
    """The cells' label image without what sticks out of their bodies: touching tracers.

    A dark tracer that touches a cell (or lies within a couple of pixels of its rim)
    merges with it in the thresholded residual and grows a bump on its outline; masked
    with a margin, the bump hides the tracers that carry the flow next to the surface.
    Each cell's mask is opened (eroded, then dilated) with a disc of radius
    ``body_px``: anything narrower than the disc (a bump over a spot of 0.5-1 px
    sigma) goes, the body and its smooth outline stay; corners sharper than the disc
    are rounded.  Each label is opened on its own, so two touching cells keep their
    common edge, and a cell cut by the image border is taken to continue beyond it
    (its edge replicated), so that it keeps its pixels on the border.

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    body_px : float
        Radius of the disc (px); 0 or less: ``labels`` unchanged (a copy).

    Returns
    -------
    bodies : (M, N) ndarray of the dtype of ``labels``
        Every pixel is 0 or its label in ``labels`` (a subset of each cell's pixels).
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    out = lab.copy()
    r = round(float(body_px))
    if r <= 0:
        return out
    disc = _disc(r)
    for obj, y0, y1, x0, x1 in _image_parts(lab):
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, r + 1, lab.shape)
        sub = (lab[r0:r1, c0:c1] == obj).view(np.uint8)
        out[r0:r1, c0:c1][sub.view(bool) & ~_opened(sub, r, disc)] = 0
    return out


def cell_mask(labels, margin_px=0.0, *, body_px=0.0):
    """Boolean mask of the cells, grown by ``margin_px`` (for the tracer detector).

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    margin_px : float
        Pixels within this distance of a cell are masked too (Euclidean, px); 0: the
        cells' own pixels.
    body_px : float
        First remove from each cell what is narrower than a disc of this radius (px):
        the bumps of touching tracers (see :func:`cell_bodies`); 0: the whole mask.

    Returns
    -------
    mask : (M, N) bool ndarray
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    m = (cell_bodies(lab, body_px) if body_px > 0 else lab) > 0
    if margin_px <= 0 or not m.any():
        return m
    d = ndimage.distance_transform_edt(~m)
    return d <= margin_px


def near_labels(labels, margin_px, *, body_px=0.0):
    """Per pixel, the label of the nearest cell pixel if it lies within ``margin_px``.

    The same image as ``np.where(d <= margin_px, labels[iy, ix], 0)`` with
    ``d, (iy, ix) = scipy.ndimage.distance_transform_edt(labels == 0,
    return_indices=True)``.  Each cell's pixels are dilated by the disc of radius
    ``margin_px`` on its own box; only where two cells come within reach of one pixel
    does the distance transform run (on the box around the cells grown by the margin;
    there, where two cells are equally near a pixel, either label may be given, as by
    the full transform).

    Parameters
    ----------
    labels : (M, N) int ndarray
        Label image from :func:`detect_cells` (0 = background).
    margin_px : float
        Distance (px, Euclidean).
    body_px : float
        Measure the distance from the cells' bodies: first remove from each cell what
        is narrower than a disc of this radius (px), the bumps that touching tracers
        grow on it (:func:`cell_bodies`); 0: from every labelled pixel.

    Returns
    -------
    near : (M, N) ndarray of the dtype of ``labels``
        0 where no cell is within ``margin_px``.
    """
    lab = np.asarray(labels)
    if lab.ndim != 2:
        raise InputError(f"labels must be a 2-D image, not of shape {lab.shape}")
    near = np.zeros(lab.shape, lab.dtype)
    if not margin_px >= 0:  # no pixel lies within a negative (or NaN) distance
        return near
    if lab.size and lab.min() < 0:  # negative labels: cell pixels, but no cell of their own
        _near_edt(cell_bodies(lab, body_px) if body_px > 0 else lab, margin_px, near)
        return near
    r = round(float(body_px))
    g = max(r + 1, int(math.floor(margin_px)) + 1)
    disc = _disc(r) if r > 0 else None
    bodies = []
    for obj, y0, y1, x0, x1 in _image_parts(lab):
        r0, r1, c0, c1 = _crop(y0, y1, x0, x1, g, lab.shape)
        sub = (lab[r0:r1, c0:c1] == obj).view(np.uint8)
        bodies.append((obj, (y0, y1, x0, x1), (r0, c0), _opened(sub, r, disc) if r > 0 else sub.view(bool)))
    _near_write(bodies, margin_px, near)
    return near
