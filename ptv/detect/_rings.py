"""Ring-shaped features (defocused beads in bright field, Airy patterns) among a frame's
candidates."""

import functools
import math

import numpy as np

from ._candidates import _peaks
from ._refine import radial_symmetry_centre


_RING_MIN_DIAMETER = 9.0  # px: smaller features are not resolved as rings
_RING_CONTRAST = 5.0  # sd of a radial bin's mean, for each sign of a ring's profile


def _ring_features(img, p, diameter, noise_model, mask, level):
    """Rings (defocused beads in bright field, Airy patterns) among the candidates.

    A bead in bright field images as a ring: a dark ring around a brighter centre or a
    bright one around a darker centre. The matched filter of a Gaussian spot finds its
    centre (one sign) or several points of its ring (the other sign), and a Gaussian
    fit of either does not describe it (on tests/data/brightfield-rings the fits of
    the ring points all failed: "dark" found none, "bright" the centres of 3 of 5).
    Here every candidate of either sign, most significant first, is tested: the
    radial-symmetry centre (:func:`ptv.detect._refine.radial_symmetry_centre`) of a
    window of half-width ``diameter / 2 + 3`` around it, recentred twice; the radial
    profile about that centre, less the window border's median, is a **ring** when it
    holds both signs beyond 5 sd of a bin's mean noise (the noise model's sd at the
    border level over the bin's pixel count) within ``diameter / 2 + 1``. A Gaussian
    spot's profile has one sign. A ring is one feature at its symmetry centre; the
    candidates within 0.75 ``diameter`` of it are its parts and are not fitted, nor
    those within 2 diameters with under a tenth of its significance (its fringes).

    Returns ``(rows, absorbed)``: the ring features' column dict (or None) and a bool
    array over ``p``'s candidates.
    """
    absorbed = np.zeros(len(p.cy), bool)
    if float(diameter) < _RING_MIN_DIAMETER:
        return None, absorbed
    oy, ox = _peaks(p.f, -p.sign, level, p.sep, mask)
    cy = np.concatenate([p.cy, oy])
    cx = np.concatenate([p.cx, ox])
    sig = np.abs(p.f[cy, cx])
    h, w = img.shape
    R = int(math.ceil(float(diameter) / 2.0)) + 3
    rmax = float(diameter) / 2.0 + 1.0
    gain, offset, read_var, _ = noise_model
    yy, xx = np.mgrid[-R:R + 1, -R:R + 1]
    rings = []
    for i in np.argsort(-sig, kind="stable"):
        if rings and min(math.hypot(cx[i] - r[0], cy[i] - r[1]) for r in rings) < 0.75 * float(diameter):
            continue
        x0, y0 = int(cx[i]), int(cy[i])
        ok = True
        for _ in range(3):
            if y0 - R < 0 or x0 - R < 0 or y0 + R >= h or x0 + R >= w:
                ok = False
                break
            win = img[y0 - R:y0 + R + 1, x0 - R:x0 + R + 1].astype(np.float64)
            (ux, uy), (ex, ey) = radial_symmetry_centre(win)
            if not (math.isfinite(ux) and math.isfinite(uy)):
                ok = False
                break
            nx, ny = x0 - R + ux, y0 - R + uy
            if abs(nx - x0) < 0.5 and abs(ny - y0) < 0.5:
                break
            x0, y0 = int(round(nx)), int(round(ny))
        if not ok or math.hypot(nx - cx[i], ny - cy[i]) > 0.75 * float(diameter):
            continue
        border = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
        bg = float(np.median(border))
        var_px = gain * max(bg - offset, 1e-6) + read_var if gain > 0 else read_var
        rr = np.hypot(xx - (ux - R), yy - (uy - R))
        b = np.floor(rr).astype(int)
        inside = rr <= rmax
        nb = np.bincount(b[inside])
        prof = np.bincount(b[inside], weights=(win - bg)[inside]) / np.maximum(nb, 1)
        sd = math.sqrt(max(var_px, 1e-12)) / np.sqrt(np.maximum(nb, 1))
        z = prof / sd
        if not (z.max() > _RING_CONTRAST and z.min() < -_RING_CONTRAST):
            continue
        mass = float(np.sum((win - bg)[inside]))
        k = int(np.argmax(np.abs(prof)))
        rings.append((nx, ny, ex, ey, abs(mass), k + 0.5, float(np.abs(prof).max()), bg, float(np.abs(z).max()),
                      float(sig[i])))
    if not rings:
        return None, absorbed
    r = np.array(rings)
    if len(p.cy):
        d = np.hypot(p.cx[:, None] - r[None, :, 0], p.cy[:, None] - r[None, :, 1])
        absorbed = (d < 0.75 * float(diameter)).any(axis=1)
        # a ring's outer fringes (the next Airy rings, ~1.5 diameters out on the real
        # beads) give weak candidates: within 2 diameters and under a tenth of the
        # significance of the candidate that found the ring, they are its fringes
        absorbed |= ((d < 2.0 * float(diameter)) & (p.signif[:, None] < 0.1 * r[None, :, 9])).any(axis=1)
    keep = np.ones(len(r), bool)
    if mask is not None:
        keep = mask[np.clip(np.round(r[:, 1]).astype(int), 0, h - 1), np.clip(np.round(r[:, 0]).astype(int), 0, w - 1)]
    r = r[keep]
    if not len(r):
        return None, absorbed
    cols = {"x": r[:, 0], "y": r[:, 1], "mass": r[:, 4], "size": r[:, 5], "ecc": np.zeros(len(r)),
            "signal": r[:, 6], "ep": np.sqrt(0.5 * (r[:, 2] ** 2 + r[:, 3] ** 2)), "ep_x": r[:, 2],
            "ep_y": r[:, 3], "background": r[:, 7], "sigma": np.full(len(r), np.nan), "significance": r[:, 8]}
    return cols, absorbed


# A defocused tracer's ring too small to be told apart from a spot by ``_ring_features``
# (a diameter under _RING_MIN_DIAMETER: the detector's own filter is a spot's): its
# fragments, the matched filter's peaks along the ring, 3-6 px from the tracer's centre.
_FRAGMENT_RADII = (2.0, 6.5)  # px: a ring's radius (1-3 um below focus at 0.23 um/px)
_FRAGMENT_CENTRE = 3.0  # significance of the opposite sign at the ring's centre
# ... and at least this share of the candidate's own: a ring's points are weak beside its
# centre (on tests/data-like rings 0.5-1.5 times), while the filter's lobes of the other
# sign between dense spots (its local mean lifted by them) are weak beside the spots
# (test_locate_dense's Poisson frames: 1.4 % of their spots dropped without this)
_FRAGMENT_CENTRE_SHARE = 0.4
_FRAGMENT_SECTORS = 8
_FRAGMENT_RAW_CENTRE = 0.65  # the centre's excess in the frame, in its window's pixel sd
_FRAGMENT_RING_LEVEL = 2.0  # significance of the candidate's sign in a sector of the ring


def _ring_fragments(p, diameter, img=None):
    """Candidates of ``p`` that are points of a ring about a centre of the other sign
    (bool array over ``p``'s candidates): a defocused tracer's ring, not a tracer.

    Below the focal plane a bright-field tracer images as a dark ring (radius about
    ``ring_slope |dz|``, 2-7 px at 1-3 um of defocus) around a bright centre
    (``ptv.synth``'s ``tracer_style="rings"``, the colloids of tests/data/brightfield-rings);
    the spot detector's matched filter finds a few points along the ring, each a
    "tracer" 4-6 px from the true one (bench_robustness's tracers-rings, 270 frames:
    1,487 of its 1,495 false positions, in 62 all-false tracks).  On the significance
    map ``p.f`` (the static scene out, in units of its noise):

    * the ring's centre: the strongest extremum of the other sign 2-6.5 px from the
      candidate, beyond 3 sd and beyond 0.4 times the candidate's own significance;
    * the ring's radius: where the radial profile about that centre peaks with the
      candidate's sign (2-6.5 px), the profile 2 px beyond it under half that peak (a
      ring, not a crowd of spots round the filter's lobe between them:
      tests/test_locate_dense.py's Poisson frames);
    * the ring goes round: on the annulus of that radius (+-1 px) in 8 sectors, of the
      five away from the candidate's (its own and its two neighbours left out) at least
      three hold the candidate's sign above 2 sd and four above 0.5 sd, none below -0.5
      times their median (an object of the other sign) nor above 3 times it (two strong
      sectors are other objects: in-focus tracers next to a bright centre, 6 of 106 true
      candidates flagged without this rule);
    * the candidate lies on the ring (within 1.5 px of its radius) and is no more than
      3 times the far sectors' median (a tracer of its own on a ring is darker).

    A spot has no such centre (the filter's lobe of the other sign around it is weak
    beside it), and a spot next to bright structure (a wall's halo, a cell's) fails
    the far sectors.
    """
    n = len(p.cy)
    out = np.zeros(n, bool)
    if n == 0 or float(diameter) >= _RING_MIN_DIAMETER:
        return out
    f = np.asarray(p.f, np.float32)
    h, w = f.shape
    R, yy, xx, search, disc = _fragment_geometry()
    cy_all, cx_all = p.cy.astype(np.int64), p.cx.astype(np.int64)
    # first, for all candidates at once, whether any pixel within 6.5 px is a centre of
    # the other sign strong enough: the minimum of ``sign * f`` over the disc about each
    # candidate, the frame's edge repeated beyond it (what an erosion of the frame with
    # the disc and a replicated border gives at the candidates, without eroding the
    # whole frame); the tests below cost more, and most candidates have no such centre
    dy, dx = disc
    k = int(_FRAGMENT_RADII[1])
    we = w + 2 * k  # (flat indices into the frame padded by its edge)
    low = np.pad(f, k, mode="edge").ravel()[((cy_all + k) * we + cx_all + k)[:, None] + (dy * we + dx)[None, :]]
    low = low.min(axis=1) if p.sign > 0 else -low.max(axis=1)
    need = np.maximum(_FRAGMENT_CENTRE, _FRAGMENT_CENTRE_SHARE * np.asarray(p.signif, float))
    screened = np.flatnonzero(low < -need)
    if not len(screened):
        return out
    # the windows about the candidates and about the centres (2R px from a candidate at
    # most) within the frame: the frame padded with zeros (no signal) by 2R; all the
    # screened candidates at once (a loop over them cost 2-4x the detection's time).
    # Every test below is row by row (one row per candidate): the rows that failed a
    # test are left out of the next ones (the same values for the others)
    fp = np.pad(f, 2 * R).ravel()
    wp = w + 4 * R  # (flat indices into the padded frame)
    y0 = cy_all[screened] + 2 * R
    x0 = cx_all[screened] + 2 * R
    sy, sx = search  # row-major, as a flat argmin over the window
    vals = p.sign * fp[(y0 * wp + x0)[:, None] + ((sy - R) * wp + sx - R)[None, :]]
    kmin = np.argmin(vals, axis=1)
    keep = vals[np.arange(len(screened)), kmin] < -need[screened]
    if not keep.any():
        return out
    screened, y0, x0, kmin = screened[keep], y0[keep], x0[keep], kmin[keep]
    m = len(screened)
    rows = np.arange(m)
    # the centre to a fraction of a pixel: the 3 x 3 centroid of the other sign
    yc, xc = y0 + (sy[kmin] - R), x0 + (sx[kmin] - R)
    d3 = np.arange(-1, 2)
    nb = -p.sign * fp[(yc * wp + xc)[:, None, None] + (d3 * wp)[None, :, None] + d3[None, None, :]].astype(np.float64)
    wgt = np.maximum(nb, 0.0)
    wsum = np.maximum(wgt.sum(axis=(1, 2)), 1e-300)
    cyf = yc + (wgt * d3[None, :, None]).sum(axis=(1, 2)) / wsum
    cxf = xc + (wgt * d3[None, None, :]).sum(axis=(1, 2)) / wsum
    wy, wx = yy.ravel(), xx.ravel()
    win = (p.sign * fp[(yc * wp + xc)[:, None] + (wy * wp + wx)[None, :]]).astype(np.float64)
    dx, dy = wx[None, :] - (cxf - xc)[:, None], wy[None, :] - (cyf - yc)[:, None]
    rr = np.hypot(dx, dy)
    # the radial profile (1 px bins up to R) about the centre
    b = np.minimum(np.floor(rr).astype(np.int64), R)
    inside = rr < R
    key = (rows[:, None] * (R + 1) + b)[inside]
    cnt_r = np.bincount(key, minlength=m * (R + 1)).reshape(m, R + 1)[:, :R]
    sum_r = np.bincount(key, weights=win[inside], minlength=m * (R + 1)).reshape(m, R + 1)[:, :R]
    prof = sum_r / np.maximum(cnt_r, 1)
    lo, hi = int(_FRAGMENT_RADII[0]), int(_FRAGMENT_RADII[1])
    kr = lo + np.argmax(prof[:, lo:hi + 1], axis=1)
    radius = kr + 0.5
    # a ring falls off beyond its radius (spots 10 px apart all round a lobe of the
    # filter between them rise on to the next ones: test_locate_dense)
    beyond = np.where(np.arange(R)[None, :] >= (kr + 2)[:, None], prof, -np.inf).max(axis=1)
    ok = (kr + 2 < R) & (beyond < 0.5 * prof[rows, kr])
    rc = np.hypot(x0 - cxf, y0 - cyf)
    ok &= np.abs(rc - radius) <= 1.5
    if not ok.any():
        return out
    j = np.flatnonzero(ok)
    screened, y0, x0, yc, xc, cyf, cxf = screened[j], y0[j], x0[j], yc[j], xc[j], cyf[j], cxf[j]
    win, rr, dx, dy, radius = win[j], rr[j], dx[j], dy[j], radius[j]
    m = len(j)
    rows = np.arange(m)
    # the annulus of that radius in sectors
    ann = np.abs(rr - radius[:, None]) <= 1.0
    sector = np.floor((np.arctan2(dy, dx) + math.pi) / (2 * math.pi) * _FRAGMENT_SECTORS).astype(np.int64) % (
        _FRAGMENT_SECTORS)
    key = (rows[:, None] * _FRAGMENT_SECTORS + sector)[ann]
    cnt = np.bincount(key, minlength=m * _FRAGMENT_SECTORS).reshape(m, _FRAGMENT_SECTORS)
    means = np.bincount(key, weights=win[ann], minlength=m * _FRAGMENT_SECTORS).reshape(
        m, _FRAGMENT_SECTORS) / np.maximum(cnt, 1)
    ok = (cnt > 0).all(axis=1)
    own = np.floor((np.arctan2(y0 - cyf, x0 - cxf) + math.pi) / (2 * math.pi) * _FRAGMENT_SECTORS).astype(
        np.int64) % _FRAGMENT_SECTORS
    far = np.take_along_axis(means, (own[:, None] + np.arange(2, _FRAGMENT_SECTORS - 1)[None, :])
                             % _FRAGMENT_SECTORS, axis=1)
    ring = np.median(far, axis=1)
    ok &= ((far > _FRAGMENT_RING_LEVEL).sum(axis=1) >= 3) & ((far > 0.25 * _FRAGMENT_RING_LEVEL).sum(axis=1) >= 4)
    ok &= (far.max(axis=1) <= 3.0 * ring) & (far.min(axis=1) >= -0.5 * ring) & (means[rows, own] <= 3.0 * ring)
    if img is not None and ok.any():
        # the centre is of the other sign in the frame itself, not only in the filtered
        # one: its 3 x 3 mean beyond the median of the window about it by over 0.65 of
        # the window's robust pixel sd (MAD).  A crowd of tracers (a vortex's 12 trapped
        # ones) lowers the filter's local mean between them, a "centre" of -10 sd there
        # while the frame is at its level (bench_foreign's d6-T25: 16 in-focus tracers
        # in 54 frames taken for ring points without this rule, recall 0.916 -> 0.896;
        # their centres' excess -0.03..0.58, the rings video's ring centres' 0.77 or more
        # in nine of ten: a thin margin, measured on these two videos only)
        j = np.flatnonzero(ok)
        ip = np.pad(np.asarray(img, np.float32), 2 * R, mode="edge")
        raw = ip[yc[j, None] + wy[None, :], xc[j, None] + wx[None, :]].astype(np.float64)
        med = np.median(raw, axis=1)
        mad = 1.4826 * np.median(np.abs(raw - med[:, None]), axis=1)
        c3 = ip[yc[j, None, None] + d3[None, :, None], xc[j, None, None] + d3[None, None, :]].mean(axis=(1, 2))
        ok[j] = -p.sign * (c3 - med) > _FRAGMENT_RAW_CENTRE * np.maximum(mad, 1e-12)
    out[screened[ok]] = True
    return out


@functools.lru_cache(maxsize=1)
def _fragment_geometry():
    """The fixed offsets of :func:`_ring_fragments`: ``R``, the window's ``yy, xx``, the
    search annulus's and the screening disc's pixel offsets (row-major)."""
    R = int(math.ceil(_FRAGMENT_RADII[1])) + 2
    yy, xx = np.mgrid[-R:R + 1, -R:R + 1]
    rr0 = np.hypot(yy, xx)
    search = np.nonzero((rr0 >= _FRAGMENT_RADII[0]) & (rr0 <= _FRAGMENT_RADII[1]))
    k = int(_FRAGMENT_RADII[1])
    dy, dx = np.mgrid[-k:k + 1, -k:k + 1]
    inside = np.hypot(dy, dx) <= _FRAGMENT_RADII[1]
    return R, yy, xx, search, (dy[inside], dx[inside])


def _drop_ring_fragments(p, diameter, img=None):
    """``p`` without its candidates that are :func:`_ring_fragments` (in place)."""
    frag = _ring_fragments(p, diameter, img)
    if frag.any():
        keep = ~frag
        p.cy, p.cx, p.signif = p.cy[keep], p.cx[keep], p.signif[keep]
