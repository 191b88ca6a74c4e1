"""Orbit period from a partial orbit: a shared-frequency Fourier fit of x(t), y(t).

Written by hand because no library fits a *joint* multi-harmonic model with a
floating mean to two irregularly sampled channels: scipy.signal.lombscargle is a
single-channel periodogram without the refinement and the standard error needed
here. The fit is a variable projection: for a trial angular frequency w the
model is linear in its coefficients and solved by least squares, so only the
one nonlinear parameter w is searched (a grid, then a bounded scalar refinement).
"""

import functools
from dataclasses import dataclass, field

import numpy as np
from scipy import optimize, special

from ptv.errors import InputError

from ._fitting import FitResult, covariance_from_jacobian

__all__ = ["OrbitFit", "fit_orbit"]


@dataclass(repr=False)
class OrbitFit(FitResult):
    """Result of :func:`fit_orbit`; falsy on failure (``period_s`` may still hold
    the best trial period, for diagnostics).

    Attributes
    ----------
    success : bool
    reason : str
    period_s, period_stderr_s : float
        Period and its standard error (s): the statistical and the shape errors
        below, in quadrature.
    period_stat_stderr_s : float
        The statistical part (s): noise, from the Jacobian, widened for correlated
        residuals.
    period_shape_stderr_s : float
        The model part (s), ``_shape_error(fraction_observed) * period_s``: how far a
        closed loop seen in part may be from the model's shape (0 with
        ``shape_errors=False``); see :func:`_shape_error`.
    fraction_observed : float
        Observed time span divided by the period.
    harmonics : int
        Number of Fourier harmonics in the model.
    n_points : int
    rms_um : float
        Root-mean-square residual per coordinate (um).
    r2 : float
        Fraction of the positional variance (x and y together) explained.
    coef_x, coef_y : ndarray
        Fourier coefficients ``[mean, cos w, sin w, cos 2w, sin 2w, ...]`` (um),
        about the time origin ``t0_s`` (of the Fourier fit, also with ``model="ellipse"``).
    t0_s : float
    model : str
        "fourier" or "ellipse".
    stderr_inflation : float
        Factor by which correlated residuals widened ``period_stderr_s`` (1 for
        white residuals; see :func:`fit_orbit`).
    ellipse : dict
        With ``model="ellipse"``: ``x_um, y_um`` (projected centre), ``b_um`` (semi-axis
        along x), ``a_um`` (radial semi-axis), ``cos_tilt`` (projection factor of the
        radial axis; its sign is the sense of rotation), ``u0`` (arc fraction at t0).
    """

    success: bool
    reason: str = ""
    period_s: float = np.nan
    period_stderr_s: float = np.nan
    period_stat_stderr_s: float = np.nan
    period_shape_stderr_s: float = 0.0
    fraction_observed: float = np.nan
    harmonics: int = 1
    n_points: int = 0
    span_s: float = np.nan
    rms_um: float = np.nan
    r2: float = np.nan
    coef_x: np.ndarray = field(default_factory=lambda: np.empty(0))
    coef_y: np.ndarray = field(default_factory=lambda: np.empty(0))
    t0_s: float = 0.0
    model: str = "fourier"
    ellipse: dict = field(default_factory=dict)
    stderr_inflation: float = 1.0

    def predict(self, t_s):
        """Model positions ``(x_um, y_um)`` at times ``t_s`` (s), each shaped like ``t_s``."""
        t = np.asarray(t_s, dtype=float)
        tc = t.ravel() - self.t0_s
        if self.model == "ellipse":
            e = self.ellipse
            px, py = _ellipse_model([e["x_um"], e["y_um"], e["b_um"], e["a_um"], e["cos_tilt"],
                                     e["u0"], 2 * np.pi / self.period_s], tc)
            return px.reshape(t.shape), py.reshape(t.shape)
        basis = _basis(tc, 2 * np.pi / self.period_s, self.harmonics)
        return (basis @ self.coef_x).reshape(t.shape), (basis @ self.coef_y).reshape(t.shape)

    def __repr__(self):
        if not self.success:
            return f"OrbitFit(success=False, reason={self.reason!r}, period_s={self.period_s:.4g})"
        return (f"OrbitFit(period_s={self.period_s:.5g} +- {self.period_stderr_s:.2g}, "
                f"fraction_observed={self.fraction_observed:.3g}, harmonics={self.harmonics}, "
                f"n_points={self.n_points}, rms_um={self.rms_um:.3g})")


def _basis(tc, w, harmonics):
    """Design matrix (n, 1 + 2K): 1, cos(k w t), sin(k w t) for k = 1..K."""
    wt = w * tc
    cols = [np.ones_like(wt)]
    for k in range(1, harmonics + 1):
        cols += [np.cos(k * wt), np.sin(k * wt)]
    return np.stack(cols, axis=-1)


def _rss_grid(tc, xy, ws, harmonics):
    """Residual sum of squares of the joint linear fit at each trial frequency, (G,)."""
    # batched normal equations; t is centred and K small, so they are well conditioned
    out = np.empty(ws.size)
    chunk = max(1, 2_000_000 // max(tc.size * (1 + 2 * harmonics), 1))
    total = float(np.sum(xy**2))
    for s in range(0, ws.size, chunk):
        b = _basis(tc[None, :], ws[s:s + chunk, None], harmonics)  # (g, n, p)
        # batched matmul (BLAS), not einsum's plain loops: 3-6x faster, the same sums to
        # ~1e-15 (the grid only brackets the minimum that _refine then polishes)
        bt = b.transpose(0, 2, 1)
        ata = bt @ b
        atb = bt @ xy
        try:
            coef = np.linalg.solve(ata, atb)
        except np.linalg.LinAlgError:
            coef = np.stack([np.linalg.lstsq(m, v, rcond=None)[0] for m, v in zip(ata, atb)])
        out[s:s + chunk] = total - np.einsum("gpc,gpc->g", coef, atb)
    return out


def _rss_at(tc, xy, w, harmonics):
    b = _basis(tc, w, harmonics)
    coef, *_ = np.linalg.lstsq(b, xy, rcond=None)
    r = xy - b @ coef
    return float(np.sum(r**2)), coef


# 513 nodes: the interpolated inverse arc length is good to ~1e-4 of b, far below the noise
_S = np.linspace(0.0, 2 * np.pi, 513)
# what the model takes of the nodes, computed once (the same values as computed per call)
_SIN_S, _COS_S = np.sin(_S), np.cos(_S)
_D_S = np.diff(_S)
_COS2_HI, _COS2_LO = np.cos(_S[1:]) ** 2, np.cos(_S[:-1]) ** 2
_SIN2_HI, _SIN2_LO = np.sin(_S[1:]) ** 2, np.sin(_S[:-1]) ** 2
_H2_12 = _D_S[0] ** 2 / 12.0


def _arc(a, b):
    """Arc length ``L(s) = a E(s | 1 - b^2/a^2)`` of the ellipse at the nodes ``_S``.

    The cumulative trapezoid rule of ``g(s) = sqrt(b^2 sin^2 s + a^2 cos^2 s)`` with its
    Euler-Maclaurin end correction ``-h^2/12 (g'(s) - g'(0))`` (``g'(0) = 0``): fourth
    order, within 1e-10 of scipy's ``ellipeinc`` relative to the larger semi-axis for
    b/a in [0.2, 5], 1e-8 at 0.05 (far below the 1e-4 of the interpolated inverse),
    and 4-5x cheaper (55 against 257 us a call; ``ellipeinc`` was most of the orbit
    fits' time, every Levenberg-Marquardt step moving a and b).
    """
    return _arc_at(float(a), float(b))


# both kept for the last few (a, b): MINPACK asks for the Jacobian at the point whose
# residuals it has just had
@functools.lru_cache(maxsize=8)
def _arc_at(a, b):
    g = np.hypot(b * _SIN_S, a * _COS_S)
    arc = np.empty(_S.size)
    arc[0] = 0.0
    np.cumsum(0.5 * _D_S * (g[1:] + g[:-1]), out=arc[1:])
    arc -= _H2_12 * (b * b - a * a) * _SIN_S * _COS_S / g
    return arc


def _arc_derivatives(a, b):
    """dL/da and dL/db at the nodes (trapezoid rule), for the last few (a, b)."""
    return _arc_derivatives_at(float(a), float(b))


@functools.lru_cache(maxsize=8)
def _arc_derivatives_at(a, b):
    gs = np.hypot(b * _SIN_S, a * _COS_S)
    d = _D_S
    la = np.r_[0.0, np.cumsum(0.5 * d * (a * _COS2_HI / gs[1:] + a * _COS2_LO / gs[:-1]))]
    lb = np.r_[0.0, np.cumsum(0.5 * d * (b * _SIN2_HI / gs[1:] + b * _SIN2_LO / gs[:-1]))]
    return la, lb


def _ellipse_model(p, tc, jacobian=False):
    """Constant speed along an ellipse in a plane through the channel (x) axis.

    ``p = (xc, yc, b, a, c, u0, w)``: the orbit is ``x = xc + b cos s``, radial
    ``r = rc + a sin s``, seen in projection as ``y = yc + a c sin s`` with
    ``c = cos(azimuth)``; the 3-D speed is constant, so the arc fraction
    ``u = w t / 2 pi + u0`` advances uniformly. The arc length of the ellipse is
    ``L(s) = a E(s | 1 - b^2/a^2)`` (:func:`_arc`), inverted by
    interpolation. With ``jacobian`` also returns the (2n, 7) derivative of
    ``[x; y]``, from ``ds = (d(u C) - dL(s)) / L'(s)`` with ``L'(s) = g(s) =
    sqrt(b^2 sin^2 s + a^2 cos^2 s)`` and the parameter derivatives of ``L``
    tabulated by the trapezoid rule.
    """
    xc, yc, b, a, c, u0, w = p
    arc = _arc(a, b)
    circ = arc[-1]
    u = np.mod(w * tc / (2 * np.pi) + u0, 1.0)
    s = np.interp(u * circ, arc, _S)
    sin, cos = np.sin(s), np.cos(s)
    mx, my = xc + b * cos, yc + a * c * sin
    if not jacobian:
        return mx, my
    la, lb = _arc_derivatives(a, b)
    g = np.hypot(b * sin, a * cos)
    ds_du0 = circ / g
    ds_dw = ds_du0 * tc / (2 * np.pi)
    ds_da = (u * la[-1] - np.interp(s, _S, la)) / g
    ds_db = (u * lb[-1] - np.interp(s, _S, lb)) / g
    n = tc.size
    jac = np.zeros((2 * n, 7))
    jac[:n, 0] = 1.0
    jac[n:, 1] = 1.0
    dx_ds, dy_ds = -b * sin, a * c * cos
    jac[:n, 2] = cos + dx_ds * ds_db
    jac[n:, 2] = dy_ds * ds_db
    jac[:n, 3] = dx_ds * ds_da
    jac[n:, 3] = c * sin + dy_ds * ds_da
    jac[n:, 4] = a * sin
    jac[:n, 5] = dx_ds * ds_du0
    jac[n:, 5] = dy_ds * ds_du0
    jac[:n, 6] = dx_ds * ds_dw
    jac[n:, 6] = dy_ds * ds_dw
    return mx, my, jac


def _fit_ellipse(tc, x, y, w1, cx, cy):
    """Least-squares fit of :func:`_ellipse_model`, started from a one-harmonic fit
    (frequency w1, coefficients cx, cy = [mean, cos, sin]). Returns the solution
    with the lowest cost over a few starts, or None."""
    bx = float(np.hypot(cx[1], cx[2]))
    psi = float(np.arctan2(cx[2], cx[1]))  # x = X0 + bx cos(w t - psi)
    ay = float(-cy[1] * np.sin(psi) + cy[2] * np.cos(psi))  # y's part along sin(w t - psi)
    s0 = np.mod(-psi, 2 * np.pi)
    xy = np.r_[x, y]

    # unconstrained parameters for MINPACK's Levenberg-Marquardt (much faster here
    # than a bounded trust region): q = (xc, yc, ln b, ln a, phi, u0, w), c = cos(phi)
    def to_p(q):
        lb, la = np.clip(q[2:4], -30.0, 30.0)  # finite exp() on wild trial steps
        return np.array([q[0], q[1], np.exp(lb), np.exp(la), np.cos(q[4]), q[5], q[6]])

    def resid(q):
        mx, my = _ellipse_model(to_p(q), tc)
        return np.concatenate((mx, my)) - xy

    def jac(q):
        p = to_p(q)
        j = _ellipse_model(p, tc, jacobian=True)[2]
        return j * np.array([1.0, 1.0, p[2], p[3], -np.sin(q[4]), 1.0, 1.0])

    best = None
    # an elongated constant-speed orbit is far from a sinusoid, so the one-harmonic
    # period can be off by tens of percent: start from it and from +-25%
    for a0 in {max(abs(ay), 0.2 * bx), max(bx, 1e-3)}:
        c0 = float(np.clip(ay / a0, -0.99, 0.99))
        m = 1.0 - (bx / a0) ** 2
        u0 = float(special.ellipeinc(s0, m) / special.ellipeinc(2 * np.pi, m))
        for wf in (1.0, 0.8, 1.25):
            q0 = [cx[0], cy[0], np.log(max(bx, 1e-3)), np.log(a0), np.arccos(c0), u0, w1 * wf]
            try:
                sol = optimize.least_squares(resid, q0, jac=jac, method="lm",
                                             x_scale=[bx, bx, 1.0, 1.0, 1.0, 0.1, w1])
            except (ValueError, np.linalg.LinAlgError):  # pragma: no cover - defensive
                continue
            if np.all(np.isfinite(sol.x)) and (best is None or sol.cost < best.cost):
                best = sol
    if best is None:
        return None
    p = to_p(best.x)
    p[2:4] = np.abs(p[2:4])
    # report the Jacobian in the natural parameters (the covariance of w is the same,
    # and c = +-1 stays regular there)
    return p, best.fun, _ellipse_model(p, tc, jacobian=True)[2], bool(best.success)


def _refine(tc, xy, harmonics, lo, hi, grid=0):
    """Frequency minimizing the joint RSS in [lo, hi] (optional grid first)."""
    if grid:
        ws = np.linspace(lo, hi, grid)
        rss = _rss_grid(tc, xy, ws, harmonics)
        i = int(np.argmin(rss))
        lo, hi = ws[max(i - 1, 0)], ws[min(i + 1, grid - 1)]
    res = optimize.minimize_scalar(lambda w: _rss_at(tc, xy, w, harmonics)[0], bounds=(lo, hi),
                                   method="bounded", options={"xatol": 1e-9 * hi})
    return float(res.x)


# Relative period error of fit_orbit (model "auto", 0.05 um noise) on ptv.bim orbits
# between two free croissants (central-plane tracers, 8 start phases each): rms over
# the windows at each fraction observed, at the worst of the gaps d = 6, 10, 15 um
# (d = 6: 10%, 8.3%, 5.1%, 2.1% at 0.5, 0.6, 0.8, 1.0; d = 10: 6.1%, 4.8%, 1.9%, 0.8%;
# d = 15: 5.3%, 2.0%, 0.9%, 0.4%). 0.3 is extrapolated. Measured with
# benchmarks/bench_orbits.py; see docs/analysis.md.
_SHAPE_FRACTION = np.array([0.3, 0.5, 0.6, 0.8, 1.0, 2.0])
_SHAPE_ERROR = np.array([0.15, 0.10, 0.085, 0.05, 0.02, 0.0])


def _shape_error(fraction_observed):
    """Relative period error that the shape of a partly seen loop leaves, by fraction observed.

    From less than a full orbit the period is an extrapolation: neither model of
    :func:`fit_orbit` is the true loop, and on noise-free physical orbits the error
    exceeds any statistical standard error. This is that error as measured (rms) on
    ``ptv.bim`` orbits between two croissants, at the worst of the gaps d = 6, 10
    and 15 um (d = 6): 10% from half an orbit, 8.5% from 0.6, 5% from 0.8, 2% from a
    full orbit, falling to 0 at two orbits (linear in between; 15% at 0.3). At
    d = 10 and 15 um the errors are about half that. It is an rms over loops of all
    sizes: the outer loops of a gap do worse, the small loops near the vortex core
    (uniform-phase ellipses) much better.

    Parameters
    ----------
    fraction_observed : float or array_like

    Returns
    -------
    float or ndarray
    """
    return np.interp(fraction_observed, _SHAPE_FRACTION, _SHAPE_ERROR)


def fit_orbit(t_s, x_um, y_um, *, model="auto", harmonics="auto", min_fraction=0.3,
              max_cycles=50.0, min_points=10, max_rel_stderr=0.2, min_r2=0.8, shape_errors=True):
    """Period of a (partial) closed orbit from its projected positions.

    Fits ``x(t) = X0 + sum_k (Xc_k cos(k w t) + Xs_k sin(k w t))`` and the same form
    for ``y(t)`` with one shared angular frequency ``w = 2 pi / T``, by least
    squares over both coordinates together (``model="fourier"``); optionally
    refines it with a constant-speed ellipse (``model="ellipse"``).

    Parameters
    ----------
    t_s : (n,) array_like
        Times (s), any order, irregular sampling and gaps allowed.
    x_um, y_um : (n,) array_like
        Projected positions (um); NaN samples are dropped.
    model : {"auto", "fourier", "ellipse"}, optional
        "fourier": the Fourier series above; exact for any orbit
        traversed at a uniform phase rate (the linearized flow near a vortex core,
        every projection of a circle or uniform-phase ellipse).
        "ellipse": the paper's supplement model, constant 3-D speed along an
        ellipse (semi-axes b along x, a radial) in a plane through the channel
        axis seen at an azimuth, 7 parameters like the one-harmonic series.
        Use it for elongated orbits run at constant speed (d_RBC >> 2a), where
        the Fourier fit of a partial orbit is biased; it is poorly determined for
        orbits seen edge-on (the radial axis then only enters through the speed
        law; the standard error says so).
        "auto" (default): both; the ellipse is taken when its Bayesian
        information criterion is lower by more than 10 (decisive evidence),
        otherwise (or when it fails) the Fourier fit.
    harmonics : int or "auto", optional
        Number of harmonics K (1: an ellipse traversed at a uniform phase rate,
        which covers every projection of a circle or an ellipse with uniform
        angular parameter). More harmonics follow non-uniform motion along the
        orbit (e.g. constant speed along an elongated ellipse) but need a full
        orbit to stay determined. "auto" (default) uses K = 1 when less than one
        orbit is seen and otherwise picks K in (1, 2, 3, 4, 6) by the Bayesian
        information criterion. The period is always searched globally with K = 1 and only
        refined with K > 1 (within a factor 1.3), so the higher-order models
        cannot lock onto a subharmonic.
    min_fraction : float, optional
        Smallest fraction of an orbit the data may cover: periods up to
        ``span / min_fraction`` are searched. A best period at that bound means
        no oscillation is resolved (a passing or monotonic track) and fails.
    max_cycles : float, optional
        Shortest period searched is ``span / max_cycles`` (and at least four
        median sampling intervals).
    min_points : int, optional
        Fewer finite samples fail with "too few points".
    max_rel_stderr : float, optional
        A period whose relative standard error exceeds this fails ("period not
        determined").
    min_r2 : float, optional
        The fitted orbit must explain at least this fraction of the positional
        variance (0.8: an orbit amplitude of at least about 2.8 times the noise);
        otherwise the best "period" is a noise peak and the fit fails.
    shape_errors : bool, optional
        Add the model error of a partly seen loop, :func:`_shape_error`, to the
        standard error (default). False: the statistical error only, right when the
        orbits are known to follow the model (e.g. uniform-phase ellipses).

    Returns
    -------
    OrbitFit

    Notes
    -----
    The standard error is the linearized one from the Jacobian of the full
    model (w and all other parameters) at the optimum, scaled by the residual
    variance, ``s2 = RSS / (2n - p)``, p = 1 + 2 (1 + 2K) for the Fourier model
    and 7 for the ellipse, and widened by ``sqrt((1 + r) / (1 - r))`` with ``r`` the
    lag-1 autocorrelation of the residuals (an AR(1) effective sample size), so a
    model that misses the orbit's shape, which leaves smooth residuals, reports a
    wider error. It is calibrated for white noise and a model that fits (see the
    tests and docs/analysis.md). For a partly seen loop that neither model
    describes it is optimistic by up to 40 times on noise-free physical orbits, so
    by default the measured shape error is added in quadrature (``shape_errors``).

    Accuracy measured on ``ptv.bim`` orbits between two croissants (0.05 um noise,
    8 start phases per loop; rms / worst; benchmarks/bench_orbits.py):

    ======== ============ ============ ============
    fraction d = 6 um     d = 10 um    d = 15 um
    ======== ============ ============ ============
    0.5      10% / 26%    6.1% / 17%   5.3% / 17%
    0.6      8.3% / 21%   4.8% / 15%   2.0% / 4.1%
    0.8      5.1% / 13%   1.9% / 6.5%  0.9% / 2.5%
    1.0      2.1% / 6.6%  0.8% / 2.4%  0.4% / 2.2%
    ======== ============ ============ ============

    So the issue's 5% per orbit holds from about 0.8 of an orbit at d >= 10 um and
    from a full orbit at d = 6 um; from half an orbit only on average over several
    tracers (or for the small loops near the core). With the shape error the rms
    pull (error / stderr) is 1.2-1.35 at d = 6 um and 0.2-0.7 at d = 10 and 15 um
    (statistical stderr alone: 3-13). On the ``ptv.synth`` pair orbits (ellipses in
    (x, r^2/2) at a uniform phase rate, noise-free, median of 8 start phases) the
    error is 2-4% from 0.5 of an orbit, 1.7-4.3% from 0.6 and 1.3-2.3% from 0.8 at
    d = 6-15 um. On uniform-phase or constant-speed ellipses (the tests) the error is
    the statistical one, about 1% from half an orbit.
    """
    t = np.asarray(t_s, dtype=float).ravel()
    x = np.asarray(x_um, dtype=float).ravel()
    y = np.asarray(y_um, dtype=float).ravel()
    ok = np.isfinite(t) & np.isfinite(x) & np.isfinite(y)
    t, x, y = t[ok], x[ok], y[ok]
    n = t.size
    if model not in ("auto", "fourier", "ellipse"):
        raise InputError(f"model must be 'auto', 'fourier' or 'ellipse', got {model!r}.")
    if harmonics != "auto" and (int(harmonics) != harmonics or harmonics < 1):
        raise InputError(f"harmonics must be a positive integer or 'auto', got {harmonics!r}.")
    K = 1 if harmonics == "auto" else int(harmonics)
    if n < max(min_points, 4 + 2 * K):
        return OrbitFit(False, f"too few points ({n})", harmonics=K, n_points=n)
    order = np.argsort(t, kind="stable")
    t, x, y = t[order], x[order], y[order]
    span = float(t[-1] - t[0])
    dt = np.diff(t)
    dt_med = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    if not span > 0 or dt_med <= 0:
        return OrbitFit(False, "zero time span", harmonics=K, n_points=n)
    t0 = 0.5 * (t[0] + t[-1])
    tc = t - t0
    xy = np.stack([x, y], axis=1)
    xy_mean = xy.mean(axis=0)
    xy0 = xy - xy_mean
    total_var = float(np.sum(xy0**2))
    base = dict(harmonics=K, n_points=n, span_s=span, t0_s=t0)
    if total_var <= 0:
        return OrbitFit(False, "no motion", **base)

    t_max = span / float(min_fraction)
    t_min = max(span / float(max_cycles), 4.0 * dt_med)
    if t_min >= t_max:
        return OrbitFit(False, "too short for the period range", **base)
    w_lo, w_hi = 2 * np.pi / t_max, 2 * np.pi / t_min
    # 1) global search with one harmonic: a single-harmonic model cannot mimic a
    #    signal at a multiple of its frequency, so it has no subharmonic aliases.
    #    The grid is finer than the width of a periodogram peak, 2 pi / span.
    step = (2 * np.pi / span) / 20.0
    ws = np.arange(w_lo, w_hi + step, step)
    rss = _rss_grid(tc, xy0, ws, 1)
    i = int(np.argmin(rss))
    w1 = _refine(tc, xy0, 1, ws[max(i - 1, 0)], ws[min(i + 1, ws.size - 1)])
    at_long_end = w1 <= w_lo + step
    at_short_end = w1 >= w_hi - step
    # 2) more harmonics only refine locally (within a factor 1.3), which keeps
    #    the K > 1 models off the subharmonics w/2, w/3 that they could fit as well.
    if harmonics == "auto":
        # extra harmonics are determined only once a full orbit is seen (measured on
        # ptv.synth pair orbits, whose speed varies 3-5x along the loop: from 1.3
        # orbits they cut the error from 1.4% to 0.5% rms; at exactly one orbit
        # the gain is marginal and the spread large)
        candidates = [1, 2, 3, 4, 6] if span * w1 / (2 * np.pi) >= 1.0 else [1]
    else:
        candidates = [int(harmonics)]
    best = None
    # With K > 1 harmonics and a period longer than the observed span, nothing ties
    # the end of the track to its start: the harmonics absorb any shape and every such
    # period fits (seen on ptv.bim orbits cut to exactly one period: K = 6 locked onto
    # 1.3 x the true period with a 2% "stderr"). So K > 1 is only refined over periods
    # shorter than the span (the closure is seen) and dropped when the best of them
    # sits at that bound.
    w_closed = 2 * np.pi / (1.02 * span)  # 2% slack: a window of exactly one period
    for k in candidates:
        if k == 1:
            w_k = w1
        else:
            lo_k = max(w1 / 1.3, w_closed)
            if lo_k >= w1 * 1.3:
                continue
            w_k = _refine(tc, xy0, k, lo_k, w1 * 1.3, grid=60)
            if w_k <= lo_k * (1 + 1e-4):
                continue
        rss_k, coef_k = _rss_at(tc, xy0, w_k, k)
        n_par = 1 + 2 * (1 + 2 * k)
        # Bayesian information criterion over the 2n coordinates
        bic = 2 * n * np.log(max(rss_k, 1e-300) / (2 * n)) + n_par * np.log(2 * n)
        if best is None or bic < best[0]:
            best = (bic, k, w_k, rss_k, coef_k)
    _, K, w, rss_best, coef = best
    n_lin = 1 + 2 * K
    coef = coef.copy()
    coef[0] += xy_mean
    period = 2 * np.pi / w
    r2 = 1.0 - rss_best / total_var
    dof = 2 * n - (1 + 2 * n_lin)
    rms = float(np.sqrt(rss_best / max(dof, 1)))
    base.update(harmonics=K, period_s=period, fraction_observed=span / period, rms_um=rms, r2=r2,
                coef_x=coef[:, 0], coef_y=coef[:, 1])
    # the longest trial period wins for a monotonic (non-oscillating) track
    if at_long_end:
        return OrbitFit(False, "no oscillation resolved (best period at the longest searched)", **base)
    if at_short_end:
        return OrbitFit(False, "best period at the shortest searched", **base)
    if not r2 >= min_r2:
        return OrbitFit(False, f"no orbit above the noise (explains {r2:.2f} of the variance)",
                        **base)
    if model == "ellipse":
        return _finish_ellipse(tc, xy, w1, base, total_var, max_rel_stderr, min_fraction, shape_errors)
    fourier = _finish_fourier(tc, xy0, w, K, coef, xy_mean, rss_best, base, max_rel_stderr, shape_errors)
    if model == "fourier":
        return fourier
    ellipse = _finish_ellipse(tc, xy, w1, base, total_var, max_rel_stderr, min_fraction, shape_errors)
    if not ellipse:
        return fourier
    rss_e = ellipse.rms_um**2 * max(2 * n - 7, 1)
    bic_f = 2 * n * np.log(max(rss_best, 1e-300) / (2 * n)) + (1 + 2 * n_lin) * np.log(2 * n)
    bic_e = 2 * n * np.log(max(rss_e, 1e-300) / (2 * n)) + 7 * np.log(2 * n)
    # the ellipse must win decisively (Delta BIC > 10): on orbits run at a uniform
    # phase rate both fit alike, and the Fourier period is then the better determined
    return ellipse if bic_e < bic_f - 10.0 else fourier


def _misfit_factor(resid):
    """Inflation of a standard error for correlated residuals, sqrt((1 + r) / (1 - r)).

    ``resid`` is (2, n), x and y residuals in time order; ``r`` is their lag-1
    autocorrelation (clipped to [0, 0.98]). White noise gives r ~ 0 and a factor
    ~1; a model that misses the shape of the orbit leaves smooth, correlated
    residuals, and the AR(1) effective-sample-size correction then widens the
    error bar instead of reporting a precision the fit does not have.
    """
    r = resid - resid.mean(axis=1, keepdims=True)
    den = float(np.sum(r * r))
    if den <= 0 or r.shape[1] < 3:
        return 1.0
    rho = float(np.sum(r[:, 1:] * r[:, :-1]) / den)
    rho = min(max(rho, 0.0), 0.98)
    return float(np.sqrt((1 + rho) / (1 - rho)))


def _with_shape_error(base, stat, shape_errors):
    """Set the statistical, shape and total standard errors of the period in ``base``."""
    period = base["period_s"]
    shape = float(_shape_error(base["span_s"] / period)) * period if shape_errors else 0.0
    base.update(period_stat_stderr_s=stat, period_shape_stderr_s=shape,
                period_stderr_s=float(np.hypot(stat, shape)))
    return base["period_stderr_s"]


def _finish_fourier(tc, xy0, w, K, coef, xy_mean, rss_best, base, max_rel_stderr, shape_errors):
    """Standard error of the Fourier fit's period, and the final checks."""
    n = tc.size
    n_lin = 1 + 2 * K
    period = 2 * np.pi / w

    # Jacobian of the joint residual vector [x; y] in (w, cx..., cy...)
    b = _basis(tc, w, K)
    db = np.zeros_like(b)
    for k in range(1, K + 1):
        db[:, 2 * k - 1] = -k * tc * np.sin(k * w * tc)
        db[:, 2 * k] = k * tc * np.cos(k * w * tc)
    c0 = coef - np.r_[[xy_mean], np.zeros((n_lin - 1, 2))]
    jac = np.zeros((2 * n, 1 + 2 * n_lin))
    jac[:n, 0] = db @ c0[:, 0]
    jac[n:, 0] = db @ c0[:, 1]
    jac[:n, 1:1 + n_lin] = b
    jac[n:, 1 + n_lin:] = b
    resid = np.r_[xy0[:, 0] - b @ c0[:, 0], xy0[:, 1] - b @ c0[:, 1]]
    cov = covariance_from_jacobian(jac, resid, absolute_sigma=False)
    base = dict(base)
    if cov is None:
        return OrbitFit(False, "period not determined (singular covariance)", **base)
    sw = float(np.sqrt(cov[0, 0]))
    base["stderr_inflation"] = _misfit_factor(resid.reshape(2, n))
    st = _with_shape_error(base, period * sw / w * base["stderr_inflation"], shape_errors)
    if not st <= max_rel_stderr * period:
        return OrbitFit(False, f"period not determined (relative stderr {st / period:.2g})", **base)
    return OrbitFit(True, "", **base)


def _finish_ellipse(tc, xy, w1, base, total_var, max_rel_stderr, min_fraction, shape_errors):
    """Constant-speed ellipse refinement of a successful Fourier search."""
    n = tc.size
    _, c1 = _rss_at(tc, xy, w1, 1)
    sol = _fit_ellipse(tc, xy[:, 0], xy[:, 1], w1, c1[:, 0], c1[:, 1])
    base = dict(base, model="ellipse", harmonics=0)
    if sol is None or not sol[3]:
        return OrbitFit(False, "constant-speed ellipse fit did not converge", **base)
    p, fun, jac, _ = sol
    xc, yc, b, a, c, u0, w = (float(v) for v in p)
    rss = float(np.sum(fun**2))
    period = 2 * np.pi / w
    base.update(period_s=period, fraction_observed=base["span_s"] / period,
                rms_um=float(np.sqrt(rss / max(2 * n - 7, 1))), r2=1.0 - rss / total_var,
                ellipse=dict(x_um=xc, y_um=yc, b_um=b, a_um=a, cos_tilt=c, u0=u0))
    if not (min_fraction <= base["fraction_observed"] and w1 / 3 < w < 3 * w1):
        return OrbitFit(False, "constant-speed ellipse: period outside the searched range", **base)
    cov = covariance_from_jacobian(jac, fun, absolute_sigma=False)
    if cov is None:
        return OrbitFit(False, "period not determined (singular covariance)", **base)
    base["stderr_inflation"] = _misfit_factor(fun.reshape(2, n))
    st = _with_shape_error(base, period * float(np.sqrt(cov[6, 6])) / w * base["stderr_inflation"],
                           shape_errors)
    if not st <= max_rel_stderr * period:
        return OrbitFit(False, f"period not determined (relative stderr {st / period:.2g})", **base)
    return OrbitFit(True, "", **base)
