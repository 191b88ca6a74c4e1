"""Sigmoidal relative velocity of a tracer passing a single cell (Yaya et al. Fig. 2b)."""

from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy import special

from ptv.errors import InputError

from . import _sigmoid_cy
from ._fitting import FitResult, covariance_from_jacobian

__all__ = ["sigmoid", "fit_sigmoid", "SigmoidFit", "sigmoid_fits"]

_NAMES = ("offset", "amplitude", "centre", "width")


def sigmoid(t_s, offset, amplitude, centre, width):
    """Logistic step ``offset + amplitude / (1 + exp(-(t - centre) / width))``.

    Parameters
    ----------
    t_s : array_like
        Times (s).
    offset : float
        Value long before the transition (velocity unit, mm/s).
    amplitude : float
        Change across the transition (same unit); its sign is the direction.
    centre : float
        Time of the midpoint (s).
    width : float
        Logistic time scale (s), > 0; the 10%-90% rise takes 2 ln 9 = 4.39 widths.

    Returns
    -------
    ndarray, shaped like ``t_s``.
    """
    t = np.asarray(t_s, dtype=float)
    return offset + amplitude * special.expit((t - centre) / width)


@dataclass(repr=False)
class SigmoidFit(FitResult):
    """Result of :func:`fit_sigmoid`; falsy on failure.

    Attributes
    ----------
    success : bool
    reason : str
    offset, amplitude : float
        Velocities (unit of the input, mm/s).
    centre, width : float
        Times (s).
    offset_stderr, amplitude_stderr, centre_stderr, width_stderr : float
        Standard errors.
    cov : (4, 4) ndarray or None
        Covariance of ``(offset, amplitude, centre, width)``.
    n_points : int
    rms : float
        Root-mean-square residual (velocity unit).
    """

    success: bool
    reason: str = ""
    offset: float = np.nan
    amplitude: float = np.nan
    centre: float = np.nan
    width: float = np.nan
    offset_stderr: float = np.nan
    amplitude_stderr: float = np.nan
    centre_stderr: float = np.nan
    width_stderr: float = np.nan
    cov: object = None
    n_points: int = 0
    rms: float = np.nan
    t_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    v: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def params(self):
        """``(offset, amplitude, centre, width)`` as an array."""
        return np.array([self.offset, self.amplitude, self.centre, self.width])

    def predict(self, t_s):
        """Fitted velocity at times ``t_s`` (s)."""
        return sigmoid(t_s, *self.params)

    def residuals(self):
        """Measured minus fitted velocity at the samples used."""
        return self.v - self.predict(self.t_s)

    def __repr__(self):
        if not self.success:
            return f"SigmoidFit(success=False, reason={self.reason!r})"
        parts = ", ".join(f"{k}={getattr(self, k):.4g} +- {getattr(self, k + '_stderr'):.2g}"
                          for k in _NAMES)
        return f"SigmoidFit({parts}, n_points={self.n_points})"


# ---------------------------------------------------------------------------------------
# The fit, in scaled variables tau = (t - t0) / span, vs = v / std(v), weights ws, and the
# parameters p = (offset, amplitude, centre, log width) (scaled; the width as its
# logarithm, as in the former fit).
#
# Given (centre, width) the model is linear in (offset, amplitude) (variable projection):
# the best pair and the cost follow in closed form from five weighted sums.  A grid over
# (centre, log width) ranks the basins; Levenberg-Marquardt on the projected problem in
# (centre, log width) from the best few grid points ends in the minimum.  Both are
# written by hand and compiled (Cython, built at install time): a track has 15-400
# samples, where one scipy.optimize.least_squares call spends most of its ~1-5 ms in
# per-iteration Python overhead (the former fit made three), and the grid needs a truncated sum per grid
# point (only samples within _WINDOW widths of a centre are off the plateaus) that no
# vectorised library call expresses.  The standard errors still come from the Jacobian
# of all four parameters at the end point (covariance_from_jacobian), as before.
# ---------------------------------------------------------------------------------------

# The kernels (the grid, the polish, the Jacobian) and their constants (_WINDOW, _MAX_POLISH,
# the LM tolerances, ...): ptv/analysis/_sigmoid_cy.pyx, compiled at install time (Cython;
# numba compiled them on a fresh install's first run, 4.7 s of CPU).
_fit_scaled = _sigmoid_cy._fit_scaled
_jacobian = _sigmoid_cy._jacobian


def fit_sigmoid(t_s, v_mm_s, *, sigma=None, min_points=6, max_width_fraction=0.25):
    """Fit a logistic step to a tracer's relative velocity ``v(t)``.

    Parameters
    ----------
    t_s : (n,) array_like
        Times (s).
    v_mm_s : (n,) array_like
        Velocity (mm/s), e.g. v_r,x in the cell's frame; NaN samples are dropped.
    sigma : float or (n,) array_like, optional
        Standard errors of ``v``. Given: weighted fit with absolute errors.
        None: unweighted, errors scaled by the residual scatter.
    min_points : int, optional
        Fewer finite samples fail.
    max_width_fraction : float, optional
        A fitted width above this fraction of the time span fails (the
        plateaus are not observed, so amplitude and width are extrapolated).

    Returns
    -------
    SigmoidFit
        Falsy with a ``reason`` when: too few finite points, zero span, no
        significant transition (|amplitude| < 3 standard errors), centre
        outside the observed times, width too large, singular covariance, or
        when every fit found is a step sharper than 0.05 sample spacings
        ("the least-squares fit did not converge to a transition (...)"; its
        parameters are reported).

    Notes
    -----
    Least squares over the box of centres within 2 spans of the middle and
    widths from 0.05 sample spacings to 100 spans.  Given centre and width the
    model is linear in offset and amplitude, which are solved for (variable
    projection): a grid over (centre, log width) ranks the basins and a
    Levenberg-Marquardt polish in (centre, log width) from the best few ends
    in the minimum.  A polish ending on the sharpest width is not a fit (as in
    the former three-start MINPACK fit): the best other one is taken.
    Standard errors from the Jacobian of the four parameters at the minimum.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    v = np.asarray(v_mm_s, dtype=float).ravel()
    if t.shape != v.shape:
        raise InputError(f"t_s and v_mm_s must have the same length, got {t.size} and {v.size}.")
    s = np.ones_like(v) if sigma is None else np.broadcast_to(np.asarray(sigma, float), v.shape)
    ok = np.isfinite(t) & np.isfinite(v) & np.isfinite(s)
    t, v, s = t[ok], v[ok], s[ok]
    order = np.argsort(t, kind="stable")
    t, v, s = t[order], v[order], s[order]
    base = dict(n_points=int(t.size), t_s=t, v=v)
    if t.size < max(min_points, 5):
        return SigmoidFit(False, f"too few finite points ({t.size})", **base)
    if np.any(s <= 0):
        return SigmoidFit(False, "non-positive sigma", **base)
    span = float(t[-1] - t[0])
    if not span > 0:
        return SigmoidFit(False, "zero time span", **base)
    w = 1.0 / s
    t0 = 0.5 * (t[0] + t[-1])
    scale_v = float(np.std(v)) or 1.0
    dt = np.diff(t)
    dt_min = float(np.min(dt, where=dt > 0, initial=span))
    tau = (t - t0) / span
    ws = w * scale_v
    vs = v / scale_v
    # widths from 0.05 sample spacings (sharper is refused) to beyond the window
    log_w_min = np.log(0.05 * dt_min / span)
    log_w_max = np.log(max(1.0, 2.0 * max_width_fraction))
    # the grid's finest centre spacing: a quarter of the median sample spacing (of the
    # mean one if most times repeat)
    h_min = 0.25 * (float(np.sort(dt)[dt.size // 2]) or span / (t.size - 1)) / span
    if np.all(v == v[0]):
        # constant data: offset exact, amplitude 0, centre and width not determined
        # (the Jacobian below is singular, as it was for the former MINPACK fit)
        p_in, p_edge = np.array([vs[0], 0.0, 0.0, np.log(0.05)]), np.full(4, np.nan)
    else:
        p_in, p_edge = _fit_scaled(tau, vs, ws, log_w_min, log_w_max, h_min)
    edge = not np.all(np.isfinite(p_in))
    p = p_edge if edge else p_in
    if not np.all(np.isfinite(p)):
        return SigmoidFit(False, "the least-squares fit did not converge to a transition", **base)
    jac, fun = _jacobian(tau, vs, ws, p)
    cov = covariance_from_jacobian(jac, fun, absolute_sigma=sigma is not None)
    pv = p.copy()
    pv[3] = np.exp(pv[3])
    # covariance of (offset, amplitude, centre, log width) -> (..., width)
    if cov is not None:
        g = np.diag([1.0, 1.0, 1.0, pv[3]])
        cov = g @ cov @ g.T
    scales = np.array([scale_v, scale_v, span, span])
    par = pv * scales + np.array([0.0, 0.0, t0, 0.0])
    rms = float(np.sqrt(np.mean(np.square(fun / ws))) * scale_v)
    base.update(dict(zip(_NAMES, (float(p) for p in par))), rms=rms)
    if edge:
        # every polish ended on the sharpest width allowed (the former MINPACK fit
        # dropped such solutions, with this reason)
        return SigmoidFit(False, "the least-squares fit did not converge to a transition"
                          " (the best fit is a step sharper than 0.05 sample spacings)", **base)
    if cov is None:
        return SigmoidFit(False, "no transition (parameters not determined: singular covariance)",
                          **base)
    cov = cov * np.outer(scales, scales)
    err = np.sqrt(np.diag(cov))
    base.update({f"{k}_stderr": float(e) for k, e in zip(_NAMES, err)}, cov=cov)
    if not abs(par[1]) >= 3.0 * err[1]:
        return SigmoidFit(False, "no transition (amplitude below 3 standard errors)", **base)
    if not t[0] <= par[2] <= t[-1]:
        return SigmoidFit(False, "transition centre outside the observed times", **base)
    if par[3] > max_width_fraction * span:
        return SigmoidFit(False, "transition wider than the observed window allows", **base)
    return SigmoidFit(True, "", **base)


_COLUMNS = ["particle", "success", "reason", "offset_mm_s", "offset_stderr_mm_s", "amplitude_mm_s",
            "amplitude_stderr_mm_s", "centre_s", "centre_stderr_s", "width_s", "width_stderr_s",
            "n_points", "rms_mm_s"]


def sigmoid_fits(tracks, *, t="t_s", v="vx_rel_mm_s", id="particle", sigma=None, **options):
    """Fit :func:`fit_sigmoid` to every track of a table.

    Parameters
    ----------
    tracks : DataFrame
        Columns ``id``, ``t`` (s) and ``v`` (mm/s).
    t, v, id : str, optional
        Column names.
    sigma : str or float, optional
        Column name of the velocity errors, or one error for all samples.
    **options
        Passed to :func:`fit_sigmoid`.

    Returns
    -------
    DataFrame
        One row per track: ``particle`` (the id), ``success``, ``reason``,
        ``offset_mm_s``, ``amplitude_mm_s``, ``centre_s``, ``width_s`` and their
        ``*_stderr_*``, ``n_points``, ``rms_mm_s``. Failed fits have NaN
        parameters where nothing was determined; a batch never raises for one
        bad track.
    """
    needed = [t, v, id] + ([sigma] if isinstance(sigma, str) else [])
    if not isinstance(tracks, pd.DataFrame):
        raise InputError(f"tracks must be a pandas DataFrame, got {type(tracks).__name__}.")
    missing = [c for c in needed if c not in tracks.columns]
    if missing:
        raise InputError(f"tracks lack the column(s) {missing}; present: {list(tracks.columns)}.")
    # one pass over the table: group rows by id (order of first appearance, as
    # groupby(sort=False); missing ids dropped) with a stable sort of the codes
    codes, ids = pd.factorize(tracks[id], sort=False)
    rows = np.flatnonzero(codes >= 0)
    rows = rows[np.argsort(codes[rows], kind="stable")]
    starts = np.searchsorted(codes[rows], np.arange(len(ids) + 1))
    tt = tracks[t].to_numpy(float)
    vv = tracks[v].to_numpy(float)
    ss = tracks[sigma].to_numpy(float) if isinstance(sigma, str) else None
    fits = []
    for k in range(len(ids)):
        sel = rows[starts[k]:starts[k + 1]]
        fits.append(fit_sigmoid(tt[sel], vv[sel], sigma=sigma if ss is None else ss[sel], **options))
    out = {"particle": ids, "success": [bool(f) for f in fits], "reason": [f.reason for f in fits]}
    for col, attr in zip(_COLUMNS[3:], ("offset", "offset_stderr", "amplitude", "amplitude_stderr",
                                        "centre", "centre_stderr", "width", "width_stderr",
                                        "n_points", "rms")):
        out[col] = [getattr(f, attr) for f in fits]
    return pd.DataFrame(out, columns=_COLUMNS).astype({"success": bool, "n_points": int})
