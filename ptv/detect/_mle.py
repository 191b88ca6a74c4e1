"""Maximum-likelihood refinement of stacked spot windows, and the split of windows hiding two spots.

Model (the same as ``ptv.synth.spot_expectation``): the expected value of the pixel at
window offset ``(v, u)`` (row, column) is ``mu = b + A * Ex(u) * Ey(v) + nb`` with
``Ex(u) = Phi((u + 1/2 - x) / s) - Phi((u - 1/2 - x) / s)``: a Gaussian of total signed
amplitude ``A`` (negative for dark spots) integrated over the pixel, a flat local
background ``b`` and ``nb`` the (fixed) light of neighbouring spots. The noise variance
is ``var = gain * max(mu - offset, eps) + read_var``: ``gain=1, offset=0, read_var=0``
is Poisson photon counting, ``gain=0`` constant Gaussian noise.

The kernels (``_mle_kernel``, ``_split_kernel`` and the model's ``_erf_parts``) are
compiled at install time (Cython, _mle_cy.pyx; issue 14: numba compiled them on the
first run, 4.2 + 2.0 s of CPU by ptv._compile's table), without zero-division checks: none of their divisors can be
zero (variances are floored at ``eps``, Cholesky pivots are checked positive, counts
are floored at 1).  The windows come from :func:`ptv.detect._refine.windows_and_start`.
"""

import math

import numpy as np

from ._mle_cy import _erf_parts, _mle_kernel, _split_kernel  # noqa: F401  (_erf_parts: re-exported)

__all__ = ["fit_mle", "split_scan"]

_EPS = 1e-6  # the variances' floor (also _mle_cy.pyx's and _centroid_cy.pyx's)


def split_scan(win, wt, params, pairs, cy, cx, *, sign, noise, check, min_distance, gate=3.0,
               dispersion=1.0):
    """Where a fitted window hides a second spot: the score test for one more spot.

    For every window (``check``) whose chi-square exceeds its degrees of freedom by more
    than ``gate`` standard deviations, the residual of the fit (with the neighbours'
    light) is scanned at every integer pixel at least ``min_distance`` px from the
    fitted centre with the score statistic for adding a spot there,
    ``T(p) = sum_k E_p(k) r_k / v_k / sqrt(sum_k E_p(k)^2 / v_k)`` (``r`` residual, ``v``
    model variance, ``E_p`` the unit spot at ``p``), which is standard normal when there
    is no second spot.

    ``dispersion`` (a number, or one per window: windows of several frames) divides the
    chi-square and the variance in ``T``: the factor by which the residuals of a
    typical window exceed the noise model (a real point-spread function is not exactly
    Gaussian), so that only windows worse than typical split.

    Returns
    -------
    T : (n,) ndarray
        Largest signed statistic per window (0 if not checked or gated out).
    px, py : (n,) int ndarray
        Its position relative to the window centre, px.
    chi : (n,) ndarray
        Chi-square per degree of freedom of each checked window (NaN otherwise).
    """
    n = win.shape[0]
    T = np.zeros(n)
    px = np.zeros(n, dtype=np.int64)
    py = np.zeros(n, dtype=np.int64)
    chi = np.full(n, np.nan)
    if n == 0:
        return T, px, py, chi
    ptr, nbr = _csr(pairs, n)
    gain, offset, read_var = (float(v) for v in noise)
    disp = np.empty(n)
    disp[:] = dispersion
    _split_kernel(np.ascontiguousarray(win, np.float64), np.ascontiguousarray(wt, np.float64),
                  np.ascontiguousarray(params[:, 0]), np.ascontiguousarray(params[:, 1]),
                  np.ascontiguousarray(params[:, 2]), np.ascontiguousarray(params[:, 3]),
                  np.ascontiguousarray(params[:, 4]), ptr, nbr, np.ascontiguousarray(cy, np.int64),
                  np.ascontiguousarray(cx, np.int64), float(sign), gain, offset, read_var,
                  np.asarray(check, np.bool_), float(min_distance), float(gate),
                  disp, T, px, py, chi)
    return T, px, py, chi


def _csr(pairs, n):
    """Neighbour lists of ``(i, j)`` pairs as ``ptr (n + 1,)`` and ``nbr`` (CSR)."""
    if pairs is None or len(pairs) == 0:
        return np.zeros(n + 1, dtype=np.int64), np.zeros(0, dtype=np.int64)
    pairs = np.asarray(pairs, dtype=np.int64)
    first = pairs[:, 0]
    if np.any(first[1:] < first[:-1]):  # (close_pairs' rows come sorted: no sort needed)
        order = np.argsort(first, kind="stable")
        first, nbr = first[order], pairs[order, 1]
    else:
        nbr = pairs[:, 1]
    ptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(first, minlength=n), out=ptr[1:])
    return ptr, np.ascontiguousarray(nbr)


def fit_mle(win, wt, x0, y0, A0, b0, sigma, *, sign, noise=(1.0, 0.0, 0.0), fit_sigma=False,
            n_iter=20, tol=1e-3, rel_tol=0.05, stall_after=5, pairs=None, cy=None, cx=None,
            saturation=None, return_chi=False):
    """Maximum-likelihood fit of pixel-integrated Gaussians to stacked windows.

    Fisher scoring (Newton's method with the expected Hessian, i.e. the Fisher
    information) on the quasi-likelihood of the noise model; for Poisson counts this
    is exactly the Poisson maximum likelihood. Steps are clipped (centre moves at most
    0.5 px per step, sigma at most a factor 1.5, the amplitude keeps its sign) instead
    of a line search; from the candidate's start it converges in 2-9 steps (it stops
    when the Newton decrement is below ``rel_tol`` or the centre moves by less than
    ``tol``; a fit that has not converged after 5 steps and no longer halves its step
    every two steps is stopped: no real spot needs more, and rims of cells otherwise
    ran to ``n_iter``).

    The loop over candidates and pixels is compiled (Cython, at install time): each
    candidate needs a 5 x 5 system per step, and the numpy version of this loop (one
    array operation per term) spent most of its time in call overhead (about 0.5 ms per
    step for 30 spots, against a few microseconds here).

    Parameters
    ----------
    win, wt : (n, w, w) ndarray
        Pixel values and weights (0 = pixel not used: border or saturated).
    x0, y0 : (n,) ndarray
        Start, px relative to the window centre.
    A0, b0 : (n,) ndarray
        Start of the signed total amplitude and of the background.
    sigma : float or (n,) ndarray
        Gaussian sigma (start value when ``fit_sigma``), px.
    sign : float
        +1 bright, -1 dark: the sign the amplitude must keep.
    noise : (gain, offset, read_var)
        Variance model ``gain * (mu - offset) + read_var``.
    fit_sigma : bool
        Fit sigma per spot as a fifth parameter.
    n_iter : int
        Maximum number of steps.
    tol : float
        Converged when the centre moves by less than this (px) and the amplitude by
        less than 1e-3 of itself, ...
    rel_tol : float
        ... or when the Newton decrement ``sqrt(step . score)`` is below this, which
        bounds the step of every parameter by ``rel_tol`` times its Cramer-Rao
        standard error. A fit whose last step is 10 times either tolerance is not ok.
    stall_after : int or (n,) int ndarray
        From this many steps on, a fit whose step is not at most half the one two
        steps before stops (and is judged by its last step, as at ``n_iter``); one
        per window if an array.
    pairs : (m, 2) int ndarray, optional
        Neighbouring candidates ``(i, j)``: the current model of ``j`` is added to the
        expectation of window ``i`` (block-coordinate joint fit of touching spots).
    cy, cx : (n,) int ndarray
        Window centres in the image (needed with ``pairs``).
    saturation : float, optional
        Clipping level: besides the clipped pixels (``wt = 0``), for bright spots
        (``sign > 0``) pixels whose model expectation comes within 4 noise standard
        deviations of it are left out (and set to 0 in ``wt``, which is modified),
        since their unclipped values are a censored, low-biased sample.

    Returns
    -------
    params : (n, 5) ndarray
        ``x, y`` (relative to the window centre, px), ``A``, ``b``, ``sigma``.
    cov : (n, p, p) ndarray
        Inverse Fisher information at the estimate (``p`` = 4 or 5).
    ok : (n,) bool ndarray
        Converged to a finite estimate with the right sign inside the window.
    chi : (n,) ndarray
        Only with ``return_chi``: each window's chi-square per degree of freedom (the
        pixels used less 4) under the noise model, with its neighbours' light, at the
        start of the candidate's last step (the evaluation its covariance comes from;
        NaN if never evaluated): what :func:`split_scan` computes at the estimate, up
        to the last step's change (about its squared Newton decrement: under 1e-3 per
        degree of freedom once converged, tests/test_locate_dense.py).
    """
    n = win.shape[0]
    p = 5 if fit_sigma else 4
    x = np.array(x0, dtype=np.float64)
    y = np.array(y0, dtype=np.float64)
    A = np.array(A0, dtype=np.float64)
    b = np.array(b0, dtype=np.float64)
    s = np.array(np.broadcast_to(np.asarray(sigma, dtype=np.float64), (n,)))
    cov = np.full((n, p, p), np.nan)
    ok = np.zeros(n, dtype=np.bool_)
    if n == 0:
        return (np.zeros((0, 5)), cov, ok) + ((np.zeros(0),) if return_chi else ())
    ptr, nbr = _csr(pairs, n)
    if pairs is None or len(pairs) == 0:
        cy = cx = np.zeros(n, dtype=np.int64)
    else:
        cy, cx = np.ascontiguousarray(cy, np.int64), np.ascontiguousarray(cx, np.int64)  # one specialisation
    gain, offset, read_var = (float(v) for v in noise)
    sat_cut = np.inf
    if saturation is not None and sign > 0:
        # four standard deviations below the clipping level (Poisson: sqrt of it).  Only
        # for bright spots: a dark spot's own pixels lie below its background, and a
        # background within 4 sd of clipping (a lamp set near full scale) would leave
        # the window only the spot's pixels, no level to fit it against (saturated
        # footage: 90 of 266 candidates rejected, in-focus recall 0.68,
        # bench_robustness's "saturated").  The clipped pixels stay out (wt = 0), and
        # the background's unclipped values, a censored sample low by about
        # sd * phi(z) / Phi(z) (0.6 counts for the bench's z = 1.6), bias the level
        # alone, the same in every pixel
        sat_cut = float(saturation) - 4.0 * math.sqrt(max(gain * (saturation - offset) + read_var, 0.0))
    # one stall rule per window: the kernel's single threshold, each window's step count
    # started that much below it (the count serves only that rule)
    stall = np.broadcast_to(np.asarray(stall_after, dtype=np.int64), (n,))
    top = int(stall.max())
    steps = top - stall
    chi = np.full(n, np.nan)
    fit_mle.last_iterations = _mle_kernel(
        np.ascontiguousarray(win, np.float64), np.ascontiguousarray(wt, np.float64),
        x, y, A, b, s, float(sign), gain, offset, read_var, sat_cut, bool(fit_sigma), int(n_iter),
        float(tol), float(rel_tol), top, ptr, nbr, cy, cx, cov, ok, steps, chi)
    fit_mle.last_steps = steps - (top - stall)
    fit_mle.last_chi = chi
    params = np.stack([x, y, A, b, s], axis=1)
    return (params, cov, ok, chi) if return_chi else (params, cov, ok)
