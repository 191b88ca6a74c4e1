"""Flow maps: co-moving velocities binned on a regular grid."""

from dataclasses import dataclass

import numpy as np
import pandas as pd

from ptv.errors import InputError

__all__ = ["FlowMap", "bin_flow"]


@dataclass(repr=False)
class FlowMap:
    """Binned velocity field; 2-D arrays are indexed ``[iy, ix]`` (rows = y, as
    images and :func:`matplotlib.pyplot.streamplot`).

    Attributes
    ----------
    x_edges_um : (nx + 1,) ndarray
    y_edges_um : (ny + 1,) ndarray
    count : (ny, nx) ndarray of int
        Samples per bin.
    vx_mean, vy_mean : (ny, nx) ndarray
        Mean of each component (unit of the input); NaN in empty bins.
    vx_std, vy_std : (ny, nx) ndarray
        Sample standard deviation (ddof = 1); NaN with fewer than 2 samples.
    """

    x_edges_um: np.ndarray
    y_edges_um: np.ndarray
    count: np.ndarray
    vx_mean: np.ndarray
    vy_mean: np.ndarray
    vx_std: np.ndarray
    vy_std: np.ndarray

    @property
    def x_centres_um(self):
        return 0.5 * (self.x_edges_um[1:] + self.x_edges_um[:-1])

    @property
    def y_centres_um(self):
        return 0.5 * (self.y_edges_um[1:] + self.y_edges_um[:-1])

    @property
    def vx_sem(self):
        """Standard error of the bin means, std / sqrt(count)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.vx_std / np.sqrt(self.count)

    @property
    def vy_sem(self):
        with np.errstate(invalid="ignore", divide="ignore"):
            return self.vy_std / np.sqrt(self.count)

    def to_frame(self):
        """Long table: one row per bin with ``x_um, y_um`` (bin centres), ``count``,
        ``vx_mean, vy_mean, vx_std, vy_std``."""
        xc, yc = np.meshgrid(self.x_centres_um, self.y_centres_um)
        return pd.DataFrame({"x_um": xc.ravel(), "y_um": yc.ravel(), "count": self.count.ravel(),
                             "vx_mean": self.vx_mean.ravel(), "vy_mean": self.vy_mean.ravel(),
                             "vx_std": self.vx_std.ravel(), "vy_std": self.vy_std.ravel()})

    def __repr__(self):
        ny, nx = self.count.shape
        return f"FlowMap({nx} x {ny} bins, {int(self.count.sum())} samples)"


def bin_flow(x_um, y_um, vx, vy, *, bins, range=None):
    """Bin velocity samples on a regular grid: mean, std and count per bin.

    Parameters
    ----------
    x_um, y_um : (n,) array_like
        Sample positions (um), e.g. co-moving ``x_rel_um, y_rel_um``.
    vx, vy : (n,) array_like
        Velocity components at those positions (e.g. mm/s). Samples with any
        non-finite value are dropped.
    bins : int or (int, int) or (array, array)
        As :func:`numpy.histogram2d`: number of bins (both axes or ``(nx, ny)``)
        or the bin edges ``(x_edges, y_edges)``.
    range : ((xmin, xmax), (ymin, ymax)), optional
        Extent (um); default the data's extent. Samples outside are dropped.

    Returns
    -------
    FlowMap
    """
    arrs = [np.asarray(a, dtype=float).ravel() for a in (x_um, y_um, vx, vy)]
    if len({a.size for a in arrs}) != 1:
        raise InputError("x_um, y_um, vx and vy must have the same length.")
    x, y, u, v = arrs
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(u) & np.isfinite(v)
    if not ok.all():
        x, y, u, v = x[ok], y[ok], u[ok], v[ok]
    del ok
    if x.size == 0 and range is None:
        raise InputError("no finite samples to bin and no range given.")
    count, xe, ye = np.histogram2d(x, y, bins=bins, range=range)
    # The weighted sums are bincounts over each sample's flat bin index, computed once as
    # numpy.histogramdd computes it (searchsorted to the right, a sample on the last edge
    # in the last bin, outliers in a padding row and column): the same sums as four more
    # histogram2d calls, without their per-call (n, 2) sample copy and index arrays.
    shape = (xe.size + 1, ye.size + 1)
    cx = np.searchsorted(xe, x, side="right")
    cx[x == xe[-1]] -= 1
    cy = np.searchsorted(ye, y, side="right")
    cy[y == ye[-1]] -= 1
    flat = np.ravel_multi_index((cx, cy), shape)
    del cx, cy
    inside = (x >= xe[0]) & (x <= xe[-1]) & (y >= ye[0]) & (y <= ye[-1])

    def binned(weights):
        return np.bincount(flat, weights, minlength=shape[0] * shape[1]).reshape(shape)[1:-1, 1:-1]

    stats = {}
    padded = np.zeros(shape)
    for name, val in (("vx", u), ("vy", v)):
        s1 = binned(val)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = s1 / count
        # second pass about each bin's mean (numerically safer than sum of squares)
        padded[1:-1, 1:-1] = np.nan_to_num(mean)
        dev = np.where(inside, val - padded.ravel()[flat], 0.0)
        s2 = binned(dev**2)
        del dev
        with np.errstate(invalid="ignore", divide="ignore"):
            std = np.sqrt(s2 / (count - 1))
        std[count < 2] = np.nan
        stats[name] = (mean.T, std.T)
    return FlowMap(xe, ye, count.T.astype(int), stats["vx"][0], stats["vy"][0],
                   stats["vx"][1], stats["vy"][1])
