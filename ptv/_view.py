"""What the figures of a run need from the video: the cells as seen in their co-moving frame.

:func:`comoving_view` reads at most ``max_frames`` frames (spread over the frames in
which the reference cell, or pair, is in view), resamples each on a grid that moves
with the reference, and takes the per-pixel median: the cells stay sharp, the tracers
(each pixel crossed by one only now and then) and the noise are averaged out.  The
grid is cropped to the region that matters, ``margin_um`` beyond the cells along the
channel and the channel's width (plus 1 um) across, so that memory is
``max_frames x`` that crop, whatever the video's length.

Coordinates of a view (um): x along the channel from the reference (a cell's centroid
line; for a pair the midpoint of its two cells' lines), y across from the channel
axis (the line midway between the walls; without walls, the reference's centroid
line), positive down as image rows.
"""

import math
import warnings
from dataclasses import dataclass, field

import numpy as np

__all__ = ["ComovingView", "comoving_view"]


@dataclass(repr=False)
class ComovingView:
    """The median image of the cells in their co-moving frame, and what is drawn over it.

    Attributes
    ----------
    image : (M, N) ndarray
        Median intensity (counts) on the grid ``x_um`` x ``y_um``; NaN where no frame
        covered a pixel.
    contrast : (M, N) ndarray
        ``(B - I) / B`` against the background model resampled the same way (positive
        where darker than the empty channel).
    x_um, y_um : (N,), (M,) ndarray
        Pixel centres (um) in the view's coordinates.
    walls_um : (2,) tuple or None
        Rows of the top and bottom wall at the reference (um, view coordinates).
    cells_x_um, cells_y_um : list of float
        Centroid of each reference cell (um).
    cells : list of int
        The reference cells' ids (one, or the trailing and the leading cell of a pair).
    n_frames : int
        Frames the median is taken over.
    """

    image: np.ndarray
    contrast: np.ndarray
    x_um: np.ndarray
    y_um: np.ndarray
    walls_um: tuple | None
    cells_x_um: list
    cells_y_um: list
    cells: list
    n_frames: int
    # reference line (px, frames): x = x0 + vx f, and the axis row y = axis0 + tilt x
    _ref: dict = field(default_factory=dict)

    @property
    def outlines_um(self):
        """Closed outlines (x, y in um; a (k, 2) ndarray per cell) of the cells in the median image."""
        if "outlines" not in self._ref:
            self._ref["outlines"] = _outlines(self.contrast, self.x_um, self.y_um, self.cells_x_um,
                                              self.cells_y_um, self.walls_um)
        return self._ref["outlines"]

    @property
    def kind(self):
        return "pair" if len(self.cells) >= 2 else "cell"

    @property
    def extent_um(self):
        """(left, right, bottom, top) for :func:`matplotlib.pyplot.imshow` (origin upper)."""
        dx = self.x_um[1] - self.x_um[0] if self.x_um.size > 1 else 1.0
        dy = self.y_um[1] - self.y_um[0] if self.y_um.size > 1 else 1.0
        return (self.x_um[0] - dx / 2, self.x_um[-1] + dx / 2, self.y_um[-1] + dy / 2, self.y_um[0] - dy / 2)

    def positions(self, frame, x, y):
        """Lab positions (frames, px) -> view coordinates (um), as two arrays."""
        r = self._ref
        f = np.asarray(frame, float)
        x = np.asarray(x, float)
        xr = r["x0"] + r["vx"] * f
        yr = r["axis0"] + r["tilt"] * x
        return (x - xr) * r["um_per_px"], (np.asarray(y, float) - yr) * r["um_per_px"]

    def velocities(self, vx_mm_s, vy_mm_s):
        """Lab velocities (mm/s) -> velocities relative to the reference (mm/s)."""
        r = self._ref
        scale = r["um_per_px"] * r["fps"] * 1e-3
        return np.asarray(vx_mm_s, float) - r["vx"] * scale, np.asarray(vy_mm_s, float) - r["vy"] * scale

    def tracks(self, tracks):
        """``tracks`` (with ``frame, x, y``, optionally ``vx_mm_s, vy_mm_s``) plus ``x_view_um,
        y_view_um`` (and ``vx_view_mm_s, vy_view_mm_s``), the rows in the view's x range."""
        xv, yv = self.positions(tracks["frame"], tracks["x"], tracks["y"])
        new = {"x_view_um": xv, "y_view_um": yv}
        if {"vx_mm_s", "vy_mm_s"} <= set(tracks.columns):
            new["vx_view_mm_s"], new["vy_view_mm_s"] = self.velocities(tracks["vx_mm_s"], tracks["vy_mm_s"])
        inside = (xv >= self.x_um[0]) & (xv <= self.x_um[-1])
        cols = [c for c in ("frame", "particle", "t_s") if c in tracks]
        return tracks[cols][inside].assign(**{k: v[inside] for k, v in new.items()})

    def crop(self, x_lo_um, x_hi_um):
        """The view between ``x_lo_um`` and ``x_hi_um`` (the outlines kept whole)."""
        keep = (self.x_um >= x_lo_um) & (self.x_um <= x_hi_um)
        if keep.sum() < 2:
            return None
        ref = dict(self._ref, outlines=self.outlines_um)
        return ComovingView(image=self.image[:, keep], contrast=self.contrast[:, keep], x_um=self.x_um[keep],
                            y_um=self.y_um, walls_um=self.walls_um, cells_x_um=self.cells_x_um,
                            cells_y_um=self.cells_y_um, cells=self.cells, n_frames=self.n_frames, _ref=ref)

    def gap(self, *, margin_um=1.0):
        """A pair's view cropped to the gap between its cells, from centroid to centroid
        (``margin_um`` beyond), or None for one cell."""
        if len(self.cells_x_um) < 2:
            return None
        lo, hi = min(self.cells_x_um), max(self.cells_x_um)
        return self.crop(lo - margin_um, hi + margin_um)

    def flow(self, tracks, *, bin_um=0.5):
        """The tracers' velocities relative to the reference, binned over the view (a FlowMap).

        ``tracks``: ``frame, x, y, vx_mm_s, vy_mm_s`` (:func:`ptv.track.comoving`'s lab
        columns).  Bins of about ``bin_um``, whole bins over the view's extent.
        """
        from ptv.analysis import bin_flow

        tv = self.tracks(tracks)
        left, right, bottom, top = self.extent_um
        nx = max(1, int(round((right - left) / bin_um)))
        ny = max(1, int(round((bottom - top) / bin_um)))
        return bin_flow(tv["x_view_um"], tv["y_view_um"], tv["vx_view_mm_s"], tv["vy_view_mm_s"],
                        bins=(nx, ny), range=((left, right), (top, bottom)))

    def __repr__(self):
        return (f"ComovingView({self.kind} {self.cells}, {self.image.shape[1]} x {self.image.shape[0]} px, "
                f"{self.n_frames} frames)")


def comoving_view(video, cells, motion, *, background, walls=None, pairs=None, um_per_px, fps,
                  margin_um=15.0, max_frames=150, cell_radius_um=4.5):
    """The median image of the reference cell (or pair) in its co-moving frame.

    Parameters
    ----------
    video : Video
        Read at ``max_frames`` frames at most (``video[i]``).
    cells : DataFrame
        Per-frame cells ``frame, cell, x, y`` (px), for the frames in view.
    motion : DataFrame
        :func:`ptv.track.cell_motion` of ``cells`` (indexed by cell: ``x0, vx, y0, vy,
        first_frame, last_frame``).
    background : (M, N) ndarray
        The static background (counts), for the contrast and the outlines.
    walls : ChannelWalls, optional
    pairs : DataFrame, optional
        ``leading, trailing, first_frame, last_frame``; the pair seen longest is the
        reference when there is one, else the cell seen longest.
    um_per_px, fps : float
    margin_um : float
        Room beyond the cells along the channel (um).
    max_frames : int
    cell_radius_um : float
        Half a cell's length (um), for the crop.

    Returns
    -------
    ComovingView, or None without a cell in view.
    """
    if motion is None or len(motion) == 0:
        return None
    if pairs is not None and len(pairs):
        p = pairs.assign(n=pairs["last_frame"] - pairs["first_frame"]).sort_values("n", ascending=False).iloc[0]
        ref_cells = [int(p.trailing), int(p.leading)]
        lo, hi = int(p.first_frame), int(p.last_frame)
    else:
        span = motion["last_frame"] - motion["first_frame"]
        c = int(span.idxmax())
        ref_cells = [c]
        lo, hi = int(motion.at[c, "first_frame"]), int(motion.at[c, "last_frame"])
    m = motion.loc[ref_cells]
    x0, vx = float(m["x0"].mean()), float(m["vx"].mean())
    vy = float(m["vy"].mean())
    mid = 0.5 * (lo + hi)
    rows, cols = video.frame_shape[:2]
    if walls:
        tilt = float(walls.tilt)
        axis0 = 0.5 * float(walls.top[0] + walls.bottom[0])
    else:
        tilt, axis0 = 0.0, float((m["y0"] + m["vy"] * mid).mean())
    ref = {"x0": x0, "vx": vx, "vy": vy, "axis0": axis0, "tilt": tilt, "um_per_px": float(um_per_px),
           "fps": float(fps)}
    cells_x = [float((motion.at[c, "x0"] + motion.at[c, "vx"] * mid - (x0 + vx * mid)) * um_per_px)
               for c in ref_cells]
    cells_y = [float((motion.at[c, "y0"] + motion.at[c, "vy"] * mid - axis0
                      - tilt * (motion.at[c, "x0"] + motion.at[c, "vx"] * mid)) * um_per_px) for c in ref_cells]
    # the grid: a pixel's step, margin_um beyond the outer cells, the channel (+1 um) across
    half = cell_radius_um + margin_um
    x_um = np.arange(math.floor((min(cells_x) - half) / um_per_px),
                     math.ceil((max(cells_x) + half) / um_per_px) + 1) * um_per_px
    if walls:
        top = (float(walls.top[0]) - axis0) * um_per_px
        bottom = (float(walls.bottom[0]) - axis0) * um_per_px
        y_lo, y_hi = top - 1.0, bottom + 1.0
        walls_um = (top, bottom)
    else:
        y_lo, y_hi = -axis0 * um_per_px, (rows - 1 - axis0) * um_per_px
        walls_um = None
    y_um = np.arange(math.floor(y_lo / um_per_px), math.ceil(y_hi / um_per_px) + 1) * um_per_px
    # frames in which the reference is in view, evenly spread, at most max_frames
    first, last = max(lo, 0), min(hi, len(video) - 1)
    if last < first:
        return None
    frames = np.unique(np.linspace(first, last, min(max_frames, last - first + 1)).round().astype(int))
    gx, gy = np.meshgrid(x_um / um_per_px, y_um / um_per_px)  # offsets from the reference, px
    stack = np.full((len(frames),) + gx.shape, np.nan, np.float32)
    bg_stack = np.full((len(frames) // 10 + 1,) + gx.shape, np.nan, np.float32)
    bg = np.asarray(background, np.float32)
    for k, f in enumerate(frames):
        xs = x0 + vx * f + gx
        ys = axis0 + tilt * xs + gy
        frame = np.asarray(video[int(f)], np.float32)
        if frame.ndim == 3:
            frame = frame.mean(axis=2)
        stack[k] = _bilinear(frame, ys, xs)
        if k % 10 == 0:  # the static background: every 10th position is plenty for its mean
            bg_stack[k // 10] = _bilinear(bg, ys, xs)
    image = _nanmedian0(stack)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns (beyond the frame's edge)
        bgv = np.nanmean(bg_stack, axis=0)  # the static background where each pixel was: a mean will do
    del stack, bg_stack
    with np.errstate(invalid="ignore", divide="ignore"):
        contrast = np.where(bgv > 0, (bgv - image) / bgv, np.nan)
    return ComovingView(image=image, contrast=contrast, x_um=x_um, y_um=y_um, walls_um=walls_um,
                        cells_x_um=cells_x, cells_y_um=cells_y, cells=ref_cells, n_frames=len(frames), _ref=ref)


def _nanmedian0(stack):
    """``np.nanmedian(stack, axis=0)`` by one sort (NaNs sort last), without masked arrays (10x faster)."""
    s = np.sort(stack, axis=0)
    n = np.isfinite(stack).sum(axis=0)
    lo = np.clip((n - 1) // 2, 0, None)[None]
    hi = np.clip(n // 2, 0, len(stack) - 1)[None]
    med = 0.5 * (np.take_along_axis(s, lo, 0)[0].astype(float) + np.take_along_axis(s, hi, 0)[0])
    med[n == 0] = np.nan
    return med


def _bilinear(image, ys, xs):
    """``image`` at the points (ys, xs) by bilinear interpolation; NaN outside (as
    ``scipy.ndimage.map_coordinates(order=1)``, by numpy gathers: 10x faster here)."""
    rows, cols = image.shape
    out = np.full(ys.shape, np.nan, np.float32)
    ok = (xs >= 0) & (xs <= cols - 1) & (ys >= 0) & (ys <= rows - 1)
    x, y = xs[ok], ys[ok]
    i = np.minimum(np.floor(y).astype(np.intp), rows - 2) if rows > 1 else np.zeros(x.size, np.intp)
    j = np.minimum(np.floor(x).astype(np.intp), cols - 2) if cols > 1 else np.zeros(x.size, np.intp)
    fy, fx = y - i, x - j
    i1, j1 = np.minimum(i + 1, rows - 1), np.minimum(j + 1, cols - 1)
    out[ok] = ((1 - fy) * ((1 - fx) * image[i, j] + fx * image[i, j1])
               + fy * ((1 - fx) * image[i1, j] + fx * image[i1, j1]))
    return out


def _outlines(contrast, x_um, y_um, cells_x, cells_y, walls_um):
    """The outline of each reference cell: the outermost closed contour of the smoothed |contrast|
    at 40 % of its 99.5th percentile between the walls that encloses the cell's centroid."""
    from matplotlib.path import Path
    from scipy.ndimage import gaussian_filter
    from skimage.measure import find_contours

    c = np.abs(np.nan_to_num(contrast))
    inside = np.ones_like(c, bool)
    if walls_um is not None:
        inside = ((y_um > walls_um[0] + 0.5) & (y_um < walls_um[1] - 0.5))[:, None] & inside
    c = gaussian_filter(np.where(inside, c, 0.0), 1.0)
    if not inside.any() or not np.any(c > 0):
        return []
    level = 0.4 * float(np.percentile(c[inside], 99.5))
    if level <= 0:
        return []
    dx, dy = x_um[1] - x_um[0], y_um[1] - y_um[0]
    contours = []
    for ct in find_contours(c, level):
        if len(ct) < 8 or not np.allclose(ct[0], ct[-1]):
            continue
        xy = np.column_stack([x_um[0] + ct[:, 1] * dx, y_um[0] + ct[:, 0] * dy])
        contours.append(xy)
    out = []
    for cx, cy in zip(cells_x, cells_y):
        around = [xy for xy in contours if Path(xy).contains_point((cx, cy))]
        if around:
            out.append(max(around, key=lambda xy: np.ptp(xy[:, 0]) * np.ptp(xy[:, 1])))
    return out
