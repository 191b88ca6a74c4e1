"""Channel walls: from the background's edges, from the motion in the frames, or given.

Pure numerics on images (and, for the motion cue, on a frame sample read from a
lazy :class:`ptv.io.Video` or a stack).

**Where a wall is.**  The wall's row is the row of the physical wall, y = +-width/2
about the channel axis (the convention of ``ptv.synth``): the centre of a refraction
line drawn there (dark or bright), the half-way point of a step between the plasma's
and the PDMS's levels, or both at once.

**From the background** (:func:`find_walls`).  The image is cut into column blocks;
each block's row profile (the median over its columns of the log image: flicker, a
gradient along x and the gain drop out, vignetting becomes a smooth additive term)
gives two responses, its first derivative (a step) and its second derivative (a line),
both high-passed (minus a running median over a third of the channel width, which
removes vignetting's smooth bowl) and scaled by their robust spread.  The two walls
of a channel look alike: a line has the same sign at both, a step the opposite sign
(the PDMS is on the outside of both), so a pair of rows is scored jointly as the
weaker of its two walls' responses under one of eight appearances (step up or down,
dark or bright line, or a step with a line), at a separation close to the width prior
``channel_width_um / um_per_px``.  The blocks' best pairs (and runners-up) must
agree on the width; each wall's row is then refined by a least-squares fit of a
blurred step, a Gaussian line, or both centred on one row (the simplest that fits),
over a linear baseline, to the block's profile, and two parallel straight lines are
fitted through the blocks' rows (outliers dropped).

**From the motion** (:mod:`ptv.detect._walls_motion`).  Tracers and cells move only
inside the channel; the band where things move in a sample of the frames confirms,
or chooses among, the background's candidate pairs when two look alike, and is the
fallback (``source == "motion"``, an uncertainty of a few px) when the background
shows no walls.

**Given** (:func:`user_walls`): rows at x = 0 and an optional tilt, checked against the
frame and the width prior.
"""

import dataclasses
import math
import warnings

import numpy as np
from scipy import ndimage
from scipy.special import ndtr

from ptv.detect._background import Background, ChannelScaleWarning, _spatial_noise
from ptv.errors import InputError

__all__ = ["ChannelWalls", "find_walls", "user_walls"]

_MAD_TO_SIGMA = 1.4826
# pairs of walls are sought between 0.7 and 1.4 times the expected width: a pixel size
# 25 % off (benchmarks and tests of the ChannelScaleWarning use 20-25 %) is still found
# and reported, and anything further is no channel of that width
_WIDTH_RANGE = (0.7, 1.4)
_EDGE_ROWS = 3  # rows at the image's top and bottom where the filters see the border
_MIN_Z = 8.0  # both walls of a pair at least this many robust sigmas above the clutter
# the cases the motion cue is asked to decide: a second pair scoring at least this share
# of the best one
_AMBIGUOUS = 0.7


@dataclasses.dataclass(frozen=True)
class ChannelWalls:
    """Walls of the channel in the image, and the axis between them.

    Attributes
    ----------
    success : bool
        False when no pair of walls was found (then ``reason`` says why and the
        geometry falls back to the whole image, with the axis on the middle row).
    top, bottom : (2,) ndarray
        Each wall as a line ``y = a + b * x`` (rows as a function of columns; px),
        ``top`` the smaller row.
    width_px : float
        Distance between the walls, perpendicular to them (px).
    um_per_px_from_width : float or None
        ``channel_width_um / width_px``.
    reason : str
    source : {"detected", "motion", "user"} or None
        Where the walls come from: the background's edges (``"detected"``), the band
        where things move (``"motion"``), or the user; None when not found.
    uncertainty_px : float or None
        Standard uncertainty of each wall's row (px): from the blocks' scatter about the
        fitted lines for detected walls (at least 0.1 px), at least 1 px from motion,
        0 for the user's.
    appearance : str
        What the walls looked like ("dark line", "step, darker outside", ...; empty
        when not detected from the background).
    """

    success: bool
    top: np.ndarray
    bottom: np.ndarray
    width_px: float
    um_per_px_from_width: float | None = None
    reason: str = ""
    source: str | None = None
    uncertainty_px: float | None = None
    appearance: str = ""

    def __bool__(self):
        return bool(self.success)

    @property
    def tilt(self):
        """Slope dy/dx of the axis."""
        return 0.5 * float(self.top[1] + self.bottom[1])

    @property
    def tilt_deg(self):
        return math.degrees(math.atan(self.tilt))

    def axis_y(self, x):
        """Row of the channel axis at column(s) ``x`` (px)."""
        x = np.asarray(x, float)
        return 0.5 * (self.top[0] + self.bottom[0]) + self.tilt * x

    def inside(self, shape, *, margin_px=0.0):
        """(M, N) bool mask of the pixels between the walls, shrunk by ``margin_px``."""
        rows, cols = shape
        y = np.arange(rows)[:, None]
        x = np.arange(cols)[None, :]
        scale = math.sqrt(1.0 + self.tilt**2)
        top = self.top[0] + self.top[1] * x + margin_px * scale
        bot = self.bottom[0] + self.bottom[1] * x - margin_px * scale
        return (y >= top) & (y <= bot)

    def mirrored(self, n_cols):
        """The same walls in the left-right mirrored image of ``n_cols`` columns."""
        flip = (lambda ab: np.array([ab[0] + ab[1] * (n_cols - 1), -ab[1]]))
        return dataclasses.replace(self, top=flip(self.top), bottom=flip(self.bottom))

    def to_dict(self):
        return {"success": bool(self.success), "axis_y_px": float(self.axis_y(0.0)), "tilt_deg": self.tilt_deg,
                "width_px": float(self.width_px), "um_per_px_from_width": self.um_per_px_from_width,
                "reason": self.reason}

    def summary(self):
        """``walls_px`` of summary.json: ``top, bottom`` (rows at x = 0), ``tilt`` (px/px),
        ``source``, ``uncertainty_px``, ``appearance``, ``reason`` (None values when not found)."""
        if not self.success:
            return {"top": None, "bottom": None, "tilt": None, "source": None, "uncertainty_px": None,
                    "appearance": None, "reason": self.reason}
        return {"top": float(self.top[0]), "bottom": float(self.bottom[0]), "tilt": self.tilt,
                "source": self.source, "uncertainty_px": self.uncertainty_px, "appearance": self.appearance,
                "reason": self.reason}


def _fallback(shape, reason):
    rows, _ = shape
    return ChannelWalls(False, np.array([0.0, 0.0]), np.array([rows - 1.0, 0.0]), float(rows - 1), None, reason)


def _walls(top, bottom, *, channel_width_um, source, uncertainty_px, appearance="", reason=""):
    tilt = 0.5 * (top[1] + bottom[1])
    width = float((bottom[0] - top[0]) / math.sqrt(1.0 + tilt**2))
    scale = channel_width_um / width if width > 0 else None
    return ChannelWalls(True, np.asarray(top, float), np.asarray(bottom, float), width, scale, reason, source,
                        uncertainty_px, appearance)


# -- the user's walls ---------------------------------------------------------------------------
def user_walls(walls_px, frame_shape, *, um_per_px=None, channel_width_um=12.0, max_width_error=0.25):
    """Walls given by the user, checked: ChannelWalls with ``source == "user"``.

    Parameters
    ----------
    walls_px : sequence of 2 or 3 numbers
        ``[top, bottom]``: the walls' rows at column 0 (px, pixel centres at integers),
        ``top < bottom``; optional third value: the tilt dy/dx (px per px) shared by
        both walls.
    frame_shape : (int, int)
    um_per_px, channel_width_um : float
        With ``um_per_px``, the walls' perpendicular distance must lie within
        ``max_width_error`` of ``channel_width_um / um_per_px``.
    max_width_error : float
        0.25: the pipeline accepts detected walls within 15 % of the expected width
        (beyond, the pixel size or the channel width is wrong), and a hand-measured pair
        may be off by a few px more; a width 25 % off (13 px on a 52 px channel) is a
        typo, the wrong channel or the wrong pixel size, which every length would carry.

    Raises
    ------
    InputError
        Not two or three finite numbers, top not above bottom, a wall outside the
        frame (anywhere along it), or a width far from the prior (one line each).
    """
    try:
        values = [float(v) for v in walls_px]
    except (TypeError, ValueError):
        raise InputError(f"walls_px must be [top, bottom] or [top, bottom, tilt] rows in px, not {walls_px!r}") \
            from None
    if len(values) not in (2, 3) or not all(math.isfinite(v) for v in values):
        raise InputError(f"walls_px must be [top, bottom] or [top, bottom, tilt] finite numbers, not {walls_px!r}")
    top, bottom = values[:2]
    tilt = values[2] if len(values) == 3 else 0.0
    if not top < bottom:
        raise InputError(f"walls_px: the top wall (row {top:g}) must lie above the bottom wall (row {bottom:g})")
    rows, cols = (int(v) for v in frame_shape)
    x_end = cols - 1
    for name, y0 in (("top", top), ("bottom", bottom)):
        ys = (y0, y0 + tilt * x_end)
        if min(ys) < -0.5 or max(ys) > rows - 0.5:
            raise InputError(f"walls_px: the {name} wall (rows {ys[0]:g} to {ys[1]:g} along the frame) lies "
                             f"outside the {rows}-row frame")
    walls = _walls(np.array([top, tilt]), np.array([bottom, tilt]), channel_width_um=channel_width_um,
                   source="user", uncertainty_px=0.0, appearance="given")
    if um_per_px:
        expected = channel_width_um / um_per_px
        if abs(walls.width_px / expected - 1.0) > max_width_error:
            raise InputError(f"walls_px: the walls are {walls.width_px:.1f} px apart, but a {channel_width_um:g} um "
                             f"channel at {um_per_px:g} um/px is {expected:.1f} px wide (more than "
                             f"{max_width_error:.0%} off: check the rows, um_per_px and channel_width_um)")
    return walls


# -- walls from the background ------------------------------------------------------------------
_APPEARANCES = [(s, ln) for s in (1, -1, 0) for ln in (1, -1, 0) if (s, ln) != (0, 0)]


def _appearance_name(step, line):
    parts = []
    if line:
        parts.append("dark line" if line > 0 else "bright line")
    if step:
        parts.append("step, darker outside" if step > 0 else "step, brighter outside")
    return " + ".join(parts)


def _log_image(image):
    med = float(np.median(image))
    floor = max(abs(med) * 1e-3, 1e-6)
    return np.log(np.maximum(image, floor) if med > 0 else np.maximum(image - image.min() + floor, floor))


def _block_edges(cols, n_blocks):
    nb = int(max(1, min(n_blocks, cols // 16)))
    return np.linspace(0, cols, nb + 1).astype(int)


def _responses(profiles, expected, block_cols, pixel_noise):
    """Noise-scaled step (first derivative) and line (second derivative) responses.

    ``profiles`` (nb, M) log-intensity row profiles.  Returns ``zg, zh`` (nb, M): each
    high-passed (a running median over a third of the width removed: vignetting's
    bowl, a slow gradient) and divided by its robust spread over the rows (the
    clutter), at least the spread the pixel noise alone would give.
    """
    g = ndimage.gaussian_filter1d(profiles, 1.0, axis=1, order=1, mode="reflect")
    h = ndimage.gaussian_filter1d(profiles, 1.5, axis=1, order=2, mode="reflect")
    rows = profiles.shape[1]
    win = int(max(9, round((expected or rows / 2) / 3)))
    win += 1 - win % 2
    out = []
    # the noise of a profile (log units: relative), times the filters' gains
    p_noise = pixel_noise / math.sqrt(max(block_cols, 1))
    unit = np.zeros(41)
    unit[20] = 1.0
    for r, sig, order in ((g, 1.0, 1), (h, 1.5, 2)):
        gain = float(np.sqrt(np.sum(ndimage.gaussian_filter1d(unit, sig, order=order) ** 2)))
        hp = r - ndimage.median_filter(r, size=(1, win), mode="reflect")
        core = hp[:, _EDGE_ROWS:rows - _EDGE_ROWS] if rows > 2 * _EDGE_ROWS + 4 else hp
        mad = _MAD_TO_SIGMA * np.median(np.abs(core - np.median(core, axis=1, keepdims=True)), axis=1)
        scale = np.maximum(mad, max(p_noise * gain, 1e-7))
        out.append(hp / scale[:, None])
    return out


def _pair_search(rt, rb, seps, weights, lo, hi):
    """Best pair (i, j = i + sep) of one profile: the max of ``min(rt[i], rb[j]) * w(sep)``.

    Returns ``((score, i, j), (score, i, j))``: the best pair and the runner-up, the best
    pair with a wall more than 3 px from the best's (score -inf when none); None when
    no separation fits in the rows.
    """
    ok = seps < hi - lo
    seps, weights = seps[ok], weights[ok]
    if len(seps) == 0:
        return None
    i = np.arange(lo, hi)
    j = i[None, :] + seps[:, None]
    valid = j < hi
    jj = np.where(valid, j, lo)
    score = np.where(valid, np.minimum(rt[i][None, :], rb[jj]) * weights[:, None], -np.inf)
    k, m = np.unravel_index(int(np.argmax(score)), score.shape)
    bi, bj = int(i[m]), int(j[k, m])
    far = (np.abs(i[None, :] - bi) > 3) | (np.abs(j - bj) > 3)
    if not far.any():
        return (float(score[k, m]), bi, bj), (-np.inf, bi, bj)
    alt = np.where(far, score, -np.inf)
    k2, m2 = np.unravel_index(int(np.argmax(alt)), alt.shape)
    return (float(score[k, m]), bi, bj), (float(alt[k2, m2]), int(i[m2]), int(j[k2, m2]))


def _separations(expected, rows):
    usable = rows - 2 * _EDGE_ROWS
    if expected:
        lo = max(4, int(math.floor(_WIDTH_RANGE[0] * expected)))
        hi = min(usable, int(math.ceil(_WIDTH_RANGE[1] * expected)))
        seps = np.arange(lo, hi + 1)
        # a mild preference for the expected width: 1 there, 0.6 at the range's ends
        w = 1.0 - 0.4 * (np.log(seps / expected) / math.log(_WIDTH_RANGE[1])) ** 2
    else:
        seps = np.arange(max(8, rows // 4), usable + 1)
        w = np.ones(len(seps))
    return seps, np.clip(w, 0.2, 1.0)


_S_STEP = np.geomspace(0.25, 4.0, 9)  # blur of the step (px, erf sigma)
_S_LINE = np.geomspace(0.5, 5.0, 9)  # width of the line (px, Gaussian sigma)
_REACH = 4.0  # px: how far a wall's row may move from the coarse search's
_MODELS = {"step": (True, False), "line": (False, True), "step + line": (True, True)}
# a line's fit takes a step beside it (_refined_walls) when the step is at least this
# share of the line's amplitude (log units: ptv.synth's line walls, a line of 0.75 over a
# step of 0.22, 0.29; a symmetric line's is noise).  None: off (the default).  An
# experiment of 24 December 2026, off because the tracer stage is tuned to the line's
# biased row: with 0.1, ptv.synth's line walls come out within 0.11-0.12 px (0.24
# before; the channel 12.00-12.07 um for 12.00, 12.11 before) but bench_robustness's
# link precision falls on cells-halo 0.993 -> 0.944 and tracers-rings 0.93 -> 0.58
# (270 frames; false tracks along the walls, not analysed yet: the walls' band and mask,
# ptv._cell_stage, were set on the old rows)
_LINE_STEP = None


def _model_ssr(y, p, y0s, model, s1=_S_STEP, s2=_S_LINE):
    """Residual sum of squares (G, S1, S2) and amplitudes (G, S1, S2, 2) = (B, A) of
    ``model`` at each row ``y0s`` and each step blur ``s1`` and line width ``s2`` (one
    value where a term is absent; its amplitude 0).

    The linear baseline ``c0 + c1 t`` spans the same space for every ``y0`` (that of 1
    and y), so it is projected out of the profile and of the step and line columns
    once; what is left is a regression on one or two columns, in closed form.
    """
    with_step, with_line = _MODELS[model]
    n = len(y)
    base = np.column_stack([np.ones(n), y - y.mean()])
    proj = np.eye(n) - base @ np.linalg.pinv(base)
    r = proj @ p
    rr = float(r @ r)
    t = y[None, None, :] - y0s[:, None, None]  # (G, 1, n)
    shape = (len(y0s), len(s1) if with_step else 1, len(s2) if with_line else 1)
    tiny = 1e-12 * max(rr, 1e-30)
    amp = np.zeros(shape + (2,))
    if with_step:
        f = ndtr(t / s1[None, :, None]) @ proj  # (G, S1, n)
        fr, ff = f @ r, np.maximum(np.einsum("gsn,gsn->gs", f, f), tiny)
    if with_line:
        h = np.exp(-0.5 * (t / s2[None, :, None]) ** 2) @ proj  # (G, S2, n)
        hr, hh = h @ r, np.maximum(np.einsum("gsn,gsn->gs", h, h), tiny)
    if with_step and with_line:
        fh = np.einsum("gin,gjn->gij", f, h)
        frb, ffb, hrb, hhb = fr[:, :, None], ff[:, :, None], hr[:, None, :], hh[:, None, :]
        det = np.maximum(ffb * hhb - fh**2, tiny * (ffb * hhb))
        b = (hhb * frb - fh * hrb) / det
        a = (ffb * hrb - fh * frb) / det
        ssr = rr - (b * frb + a * hrb)
        amp[..., 0], amp[..., 1] = b, a
    elif with_step:
        ssr = (rr - fr**2 / ff)[:, :, None]
        amp[..., 0] = (fr / ff)[:, :, None]
    else:
        ssr = (rr - hr**2 / hh)[:, None, :]
        amp[..., 1] = (hr / hh)[:, None, :]
    return np.maximum(ssr, 0.0), amp


def _between(grid, k):
    """5 values, geometrically spaced, from ``grid[k - 1]`` to ``grid[k + 1]`` (clipped)."""
    lo, hi = grid[max(k - 1, 0)], grid[min(k + 1, len(grid) - 1)]
    return lo * (hi / lo) ** (np.arange(5) / 4.0)


def _refine(profile, yc, *, radius, model):
    """One wall: ``(y0, ssr, n, coef)`` of the least-squares fit of
    ``c0 + c1 t + B Phi(t / s1) + A exp(-t^2 / 2 s2^2)`` (``t = y - y0``; the step or the
    line term alone, or both, as ``model`` says) to the profile within ``radius`` of
    ``yc``; None when the best ``y0`` is at the ``_REACH`` limit.

    Both terms are symmetric about the wall, so a line of another shape, a step of
    another blur, or the pixel integration leave the centre where it is.  The fit is
    linear in (c0, c1, B, A): for every (y0, s1, s2) of a grid (y0 by 0.25 px, 0.5 px
    with both terms, then by 0.02 px about the best) the linear part is solved in
    closed form (:func:`_model_ssr`; a general least-squares optimiser took 100 ms a
    wall).
    """
    n = len(profile)
    a, b = max(0, int(math.floor(yc - radius))), min(n, int(math.ceil(yc + radius)) + 1)
    y = np.arange(a, b, dtype=float)
    p = np.asarray(profile[a:b], float)
    if len(y) < 8:
        return None
    p = p - p.mean()
    h = 0.5 if model == "step + line" else 0.25  # the both-terms grid is 9 x 9 widths: coarser rows
    grid = yc + np.arange(-_REACH, _REACH + 1e-9, h)
    e, _ = _model_ssr(y, p, grid, model)
    g, k1, k2 = np.unravel_index(int(np.argmin(e)), e.shape)
    if g in (0, len(grid) - 1):
        return None
    # finer: y0 by 0.02 px, the widths about the best ones (their grid's neighbours)
    fine = grid[g] + np.arange(-h - 0.01, h + 0.0101, 0.02)
    s1 = _between(_S_STEP, k1)
    s2 = _between(_S_LINE, k2)
    e, amp = _model_ssr(y, p, fine, model, s1, s2)
    idx = np.unravel_index(int(np.argmin(e)), e.shape)
    return float(fine[idx[0]]), float(e[idx]), len(y), (float(amp[idx][0]), float(amp[idx][1]))


def _line_fit(xs, tops, bots, *, max_off=1.5):
    """Two parallel lines ``y = a_top + b x`` and ``y = a_bot + b x`` through the blocks' rows
    (least squares), refitted without the blocks more than ``max_off`` px off either."""
    keep = np.ones(len(xs), bool)
    for _ in range(3):
        n = int(keep.sum())
        x, t, u = xs[keep], tops[keep], bots[keep]
        if n == 1 or np.ptp(x) == 0:
            a_t, a_b, b = float(np.mean(t)), float(np.mean(u)), 0.0
        else:
            # the common slope from the centred rows of both walls, then each intercept
            xc = x - x.mean()
            b = float((xc @ (t - t.mean()) + xc @ (u - u.mean())) / (2.0 * (xc @ xc)))
            a_t, a_b = float(t.mean() - b * x.mean()), float(u.mean() - b * x.mean())
        off = np.maximum(np.abs(tops - (a_t + b * xs)), np.abs(bots - (a_b + b * xs)))
        new = off <= max_off
        if new.sum() < max(1, min(2, len(xs))) or np.array_equal(new, keep):
            break
        keep = new
    res = np.concatenate([tops[keep] - (a_t + b * xs[keep]), bots[keep] - (a_b + b * xs[keep])])
    return np.array([a_t, b]), np.array([a_b, b]), keep, res


@dataclasses.dataclass
class _Candidate:
    score: float  # the blocks' total
    appearance: tuple
    xs: np.ndarray
    tops: np.ndarray  # coarse rows per block
    bots: np.ndarray
    runner: float  # the blocks' total for the best pair elsewhere
    n_blocks: int

    def rows_at(self, x):
        if not hasattr(self, "_lines"):
            self._lines = _line_fit(self.xs, self.tops, self.bots, max_off=3.0)[:2]
        top, bot = self._lines
        return top[0] + top[1] * x, bot[0] + bot[1] * x


def _consensus(pairs, xs, need):
    """``(total score, xs, tops, bots)`` of the blocks' pairs ``(score, i, j)`` (None: none)
    that agree on the width (within 3 px of the width most agree on; a block may pair
    a wall with something else) and lie on two parallel lines (within 3 px), or None
    when fewer than ``need`` blocks do."""
    ok = [k for k, p in enumerate(pairs) if p is not None and p[0] >= _MIN_Z]
    if len(ok) < need:
        return None
    scores = np.array([pairs[k][0] for k in ok])
    tops = np.array([pairs[k][1] for k in ok], float)
    bots = np.array([pairs[k][2] for k in ok], float)
    widths = bots - tops
    support = (np.abs(widths[:, None] - widths[None, :]) <= 3.0).sum(axis=1)
    keep = np.flatnonzero(np.abs(widths - widths[int(np.argmax(support))]) <= 3.0)
    if len(keep) < need:
        return None
    _, _, inl, _ = _line_fit(xs[ok][keep], tops[keep], bots[keep], max_off=3.0)
    sel = keep[inl]
    if len(sel) < need:
        return None
    return float(scores[sel].sum()), xs[ok][sel], tops[sel], bots[sel]


def _edge_candidates(image, expected, n_blocks):
    """Candidate pairs of walls from the background, best first (per appearance, the
    blocks' best pairs and their runners-up; one per distinct position)."""
    rows, cols = image.shape
    edges = _block_edges(cols, n_blocks)
    log = _log_image(image)
    profiles = np.stack([np.median(log[:, a:b], axis=1) for a, b in zip(edges[:-1], edges[1:])])
    xs = 0.5 * (edges[:-1] + edges[1:] - 1)
    noise = _spatial_noise(log)
    zg, zh = _responses(profiles, expected, int(np.min(np.diff(edges))), noise)
    seps, weights = _separations(expected, rows)
    lo, hi = _EDGE_ROWS, rows - _EDGE_ROWS
    nb = len(xs)
    need = 1 if nb < 3 else max(2, int(math.ceil(0.5 * nb)))
    cands = []
    for step, line in _APPEARANCES:
        norm = math.sqrt(abs(step) + abs(line))
        rt = (step * zg + line * zh) / norm
        rb = (-step * zg + line * zh) / norm
        found = [_pair_search(rt[k], rb[k], seps, weights, lo, hi) for k in range(nb)]
        # the blocks' best pairs, and their runners-up (a second pair as strong: the
        # motion band may choose)
        best = _consensus([f and f[0] for f in found], xs, need)
        if best is None:
            continue
        cands.append(_Candidate(best[0], (step, line), *best[1:], 0.0, len(best[1])))
        other = []
        for f, x in zip(found, xs):
            # a block's alternative to the consensus pair: its best, unless that is the
            # consensus pair (then its runner-up)
            if f is None:
                other.append(None)
                continue
            hit = np.any((best[1] == x) & (np.abs(best[2] - f[0][1]) <= 3) & (np.abs(best[3] - f[0][2]) <= 3))
            other.append(f[1] if hit else f[0])
        alt = _consensus(other, xs, need)
        if alt is not None:
            cands[-1].runner = alt[0]
            cands.append(_Candidate(alt[0], (step, line), *alt[1:], 0.0, len(alt[1])))
    # totals over the agreeing blocks: comparable across appearances
    cands.sort(key=lambda c: -c.score)
    # one candidate per distinct position (an appearance that is a variant of a better
    # one at the same rows adds nothing)
    out = []
    for c in cands:
        mid = 0.5 * (cols - 1)
        if all(max(abs(a - b) for a, b in zip(c.rows_at(mid), o.rows_at(mid))) > 3.0 for o in out):
            out.append(c)
    return out, profiles, noise / math.sqrt(max(int(np.min(np.diff(edges))), 1))


def _refined_walls(cand, profiles, image_shape, *, channel_width_um, noise):
    """The candidate's walls, each block's rows refined by the model fit, as ChannelWalls.

    The model is a step, a line, or both.  A step and a line centred on one row are
    nearly degenerate with a shifted step (the derivative of an erf is a Gaussian), so
    a shape that is not exactly an erf (a tanh, a ramp, the pixel integration) would
    buy a better fit of the both-terms model with a shifted row: the simpler model
    that fits better is kept when it leaves an rms residual within 5 % of the
    feature's amplitude (that much shape mismatch is expected of real walls), and the
    both-terms model is used only where a step or a line alone leaves more, and it
    halves the residual.
    """
    rows, cols = image_shape
    edges = _block_edges(cols, profiles.shape[0])
    xs_all = 0.5 * (edges[:-1] + edges[1:] - 1)
    width = float(np.median(cand.bots - cand.tops))
    radius = float(np.clip(0.2 * width, 6.0, 12.0))
    def fit(model):
        ssr, npts, tops, bots, steps, lines, failed = 0.0, 0, [], [], [], [], 0
        for x, t, b in zip(cand.xs, cand.tops, cand.bots):
            k = int(np.argmin(np.abs(xs_all - x)))
            ft = _refine(profiles[k], t, radius=radius, model=model)
            fb = _refine(profiles[k], b, radius=radius, model=model)
            for f in (ft, fb):
                if f is None:
                    failed += 1
                else:
                    ssr, npts = ssr + f[1], npts + f[2]
            tops.append(t if ft is None else ft[0])
            bots.append(b if fb is None else fb[0])
            if ft is not None and fb is not None:
                # the step up into the channel at the top, down out of it at the bottom
                steps.append(0.5 * (ft[3][0] - fb[3][0]))
                lines.append(-0.5 * (ft[3][1] + fb[3][1]))  # > 0: a dark line
        rms = math.sqrt(ssr / npts) if npts else math.inf
        amp = max(abs(float(np.median(steps))), abs(float(np.median(lines)))) if steps else 0.0
        return failed, rms, tops, bots, steps, lines, amp

    fits = {m: fit(m) for m in ("step", "line")}
    single = min(fits, key=lambda m: (fits[m][0], fits[m][1]))
    f1 = fits[single]
    model = single
    if f1[0] or f1[1] > max(0.05 * f1[6], 3.0 * noise):
        fits["step + line"] = both = fit("step + line")
        if both[0] < f1[0] or (both[0] == f1[0] and f1[1] > max(0.05 * both[6], 3.0 * noise)
                               and both[1] < 0.5 * f1[1]):
            model = "step + line"
    if _LINE_STEP is not None and model == "line" and not f1[0] and f1[1] > 3.0 * noise:
        # a line with a level change beside it (the PDMS darker or brighter beyond the
        # wall's line): a line alone fits it within the 5 % above, but its centre is
        # pulled towards the darker side (ptv.synth's "line" walls, PDMS at 0.85: 0.26 px
        # outwards on each wall, the channel 12.11 um for 12.00).  A symmetric line of
        # another shape gives the both-terms fit no step (the erf is odd); a step of
        # another shape is fitted by the step model, not here.  Taken when the fit finds
        # a step of at least _LINE_STEP of the line's amplitude and thirds the residual.
        both = fits.get("step + line") or fit("step + line")
        fits["step + line"] = both
        if (not both[0] and both[5] and abs(float(np.median(both[4]))) >= _LINE_STEP * abs(float(np.median(both[5])))
                and both[1] < f1[1] / 3.0):
            model = "step + line"
    _, _, tops, bots, steps, lines, _ = fits[model]
    top, bottom, keep, res = _line_fit(cand.xs, np.array(tops), np.array(bots))
    n = int(keep.sum())
    scatter = float(np.sqrt(np.mean(res**2))) if len(res) > 2 else 0.3
    unc = max(0.1, scatter / math.sqrt(max(n, 1)) * math.sqrt(2.0) if n > 1 else 0.5)
    step = int(np.sign(np.median(steps))) if steps and "step" in model else 0
    line = int(np.sign(np.median(lines))) if lines and "line" in model else 0
    return _walls(top, bottom, channel_width_um=channel_width_um, source="detected", uncertainty_px=round(unc, 3),
                  appearance=_appearance_name(step, line) or model)


def find_walls(background, *, um_per_px=None, channel_width_um=12.0, n_blocks=8, warn=True, frames=None,
               motion=None):
    """Find the two channel walls in a background image (and, if needed, in the motion).

    Parameters
    ----------
    background : Background or (M, N) array_like
        Background image (x = columns along the channel, y = rows across).
    um_per_px : float, optional
        Pixel size (um/px). With it, walls are sought 0.7-1.4 times
        ``channel_width_um / um_per_px`` apart (preferring that width), and a
        :class:`ChannelScaleWarning` is issued when the width found differs from it by
        more than 10 %.
    channel_width_um : float
        Nominal channel width (um).
    n_blocks : int
        The image is cut into this many column blocks (of at least 16 columns); each
        gives one row per wall, and the walls are two parallel least-squares lines
        through them (blocks more than 1.5 px off dropped).
    warn : bool
        Issue the ChannelScaleWarning.
    frames : Video or (T, M, N) array_like, optional
        The video: when the background shows no walls, or two pairs of about the same
        strength, the band where things move in a sample of its frames
        (:func:`motion_map`, read only then) decides, or gives the walls itself
        (``source == "motion"``).  Needs a :class:`Background`.
    motion : ptv.detect.MotionMap or (M, N) array_like, optional
        The motion map already computed (used instead of ``frames``, always).

    Returns
    -------
    ChannelWalls
        Falsy (``success`` False, with ``reason``) when no pair of walls is seen; when
        the walls are out of view (the channel is wider than the image) or things move
        over the whole image (beads on a slide, no channel), the reason says so.
    """
    from ptv.detect._walls_motion import motion_map, walls_from_motion  # (it imports this module)

    image = background.image if isinstance(background, Background) else np.asarray(background, float)
    if image.ndim != 2:
        raise InputError(f"a background must be a 2-D image, not of shape {image.shape}")
    image = np.asarray(image, float)
    rows, cols = image.shape
    expected = channel_width_um / um_per_px if um_per_px else None
    if expected is not None and _WIDTH_RANGE[0] * expected > rows - 2 * _EDGE_ROWS:
        return _fallback(image.shape, f"walls not in view: the {channel_width_um:g} um channel ({expected:.0f} px) "
                         f"is wider than the {rows}-row image")
    cands, profiles, p_noise = _edge_candidates(image, expected, n_blocks)
    ambiguous = not cands or (len(cands) > 1 and cands[1].score >= _AMBIGUOUS * cands[0].score) or (
        cands[0].runner >= _AMBIGUOUS * cands[0].score)
    if motion is None and frames is not None and ambiguous and isinstance(background, Background):
        motion = motion_map(frames, background)
    chosen, reason = (cands[0] if cands else None), ""
    moved = None
    if motion is not None:
        moved = walls_from_motion(motion, um_per_px=um_per_px, channel_width_um=channel_width_um)
    if moved:
        mid = 0.5 * (cols - 1)
        mt, mb = float(moved.top[0] + moved.top[1] * mid), float(moved.bottom[0] + moved.bottom[1] * mid)
        near = max(3.0, moved.uncertainty_px)
        agree = [c for c in cands if max(abs(c.rows_at(mid)[0] - mt), abs(c.rows_at(mid)[1] - mb)) <= near]
        if not agree:
            reason = "the background's edges disagree with where things move; walls from the motion"
            return _check_scale(moved, um_per_px, channel_width_um, warn, reason if cands else
                                "no walls seen in the background; walls from the motion")
        # the pair nearest the band where things move
        chosen = min(agree, key=lambda c: max(abs(c.rows_at(mid)[0] - mt), abs(c.rows_at(mid)[1] - mb)))
        reason = "chosen by the motion band" if ambiguous else "confirmed by the motion band"
    elif chosen is not None and ambiguous:
        reason = "two pairs of edges alike in the background (no motion band to choose): the stronger kept"
    if chosen is None:
        why = "no pair of wall lines or edges found in the background"
        if moved is not None and not moved:
            why += f"; {moved.reason}"
        return _fallback(image.shape, why)
    walls = _refined_walls(chosen, profiles, image.shape, channel_width_um=channel_width_um, noise=p_noise)
    return _check_scale(walls, um_per_px, channel_width_um, warn, reason)


def _check_scale(walls, um_per_px, channel_width_um, warn, reason):
    walls = dataclasses.replace(walls, reason=reason)
    scale = walls.um_per_px_from_width
    if warn and um_per_px and scale is not None and abs(scale / um_per_px - 1.0) > 0.10:
        warnings.warn(f"the channel looks {walls.width_px * um_per_px:.1f} um wide at {um_per_px:g} um/px, not "
                      f"{channel_width_um:g} um: the pixel size would be {scale:.4f} um/px",
                      ChannelScaleWarning, stacklevel=3)
    return walls
