"""The sigmoid fit's grid and Levenberg-Marquardt polish, compiled at install time (Cython;
issue 14: no numba compilation on the first run).

Ported from the numba kernels of ptv/analysis/_sigmoid.py (``_fit_scaled`` with
``_grid``, ``_polish``, ``_projected``, ``_expit``, and ``_jacobian``): the same
floating-point operations in the same order (tests/test_native_link_sigmoid.py checks the
outputs bit for bit against the numba kernels'), Python's ``min``/``max`` semantics kept
(``max(a, b)`` is ``b if b > a else a``, as numba's), ``x ** 3`` as numba unrolled it
(``x * (x * x)``).  The loops run without the GIL (``ptv batch`` analyses videos in
threads).  What the fit does: see the comment above these kernels' former place in
ptv/analysis/_sigmoid.py.
"""

import math

import numpy as np

from libc.math cimport ceil, exp, fabs, floor, isnan, log, INFINITY, NAN
from libc.stdlib cimport free, malloc

# Python's values of the constants (math.log), as numba froze them into its kernels
_WINDOW = 10.0  # widths: beyond, the grid takes the logistic as a plateau (expit(-10) = 5e-5)
_LOG_W_CLIP = 50.0  # |log width| bound inside exp(), keeps wild trial steps finite
_MAX_ITER = 200  # LM iterations per polish; converged fits take 5-40
_N_POLISH = 3  # grid candidates polished, each the best centre of a width level
_MAX_POLISH = 10  # ... and more while all end at about the sharpest width, up to this many
_SAME_BASIN = math.log(4.0)  # log width: a start this near a polish's end is in its basin
_HELD = 3  # iterations with the width on its lower bound after which a polish ends
_RUN = 3  # LM steps the same way, after which longer steps are tried (a crawl)
_FTOL = 1e-10  # LM stopping tolerances (relative cost reduction, relative step);
_XTOL = 1e-10  # MINPACK's defaults are 1e-8
_ON_BOUND = 1e-3  # log width: a polish this near the lowest width ends on it
_NEAR_STEP = math.log(2.0)  # log width: ends below keep the search going
_CENTRE_BOX = 2.0  # spans from the middle: the centre's box (the former fit's limit)
_LOG_W_TOP = math.log(100.0)  # spans: the widest width (a straight line over the window)

cdef double WINDOW = _WINDOW
cdef double LOG_W_CLIP = _LOG_W_CLIP
cdef int MAX_ITER = _MAX_ITER
cdef int N_POLISH = _N_POLISH
cdef int MAX_POLISH = _MAX_POLISH
cdef double SAME_BASIN = _SAME_BASIN
cdef int HELD = _HELD
cdef int RUN = _RUN
cdef double FTOL = _FTOL
cdef double XTOL = _XTOL
cdef double ON_BOUND = _ON_BOUND
cdef double NEAR_STEP = _NEAR_STEP
cdef double CENTRE_BOX = _CENTRE_BOX
cdef double LOG_W_TOP = _LOG_W_TOP
cdef double LOG2 = math.log(2.0)


cdef inline double _max(double a, double b) noexcept nogil:
    return b if b > a else a  # Python's (and numba's) max(a, b)


cdef inline double _min(double a, double b) noexcept nogil:
    return b if b < a else a


cdef inline double _expit(double z) noexcept nogil:
    cdef double ez
    if z >= 0.0:
        return 1.0 / (1.0 + exp(-z))
    ez = exp(z)
    return ez / (1.0 + ez)


cdef int _grid(const double[::1] tau, const double[::1] vs, const double *w2, const double *log_widths,
               Py_ssize_t n_lev, double h_min, double *out) noexcept nogil:
    """Best (cost, centre, offset, amplitude) on each log-width level of a grid, into ``out``
    (n_lev, 4) C order; returns 0, or -1 when out of memory.

    Level ``j`` has the width ``w = exp(log_widths[j])`` and uniform centres from the
    first sample on, ``max(w, h_min)`` apart, to the last.  Cost is the weighted sum of
    squares (not halved) with (offset, amplitude) solved for.  A sample further than
    ``_WINDOW`` widths from a centre counts as on a plateau; nearer, its logistic
    values at the successive centres are a geometric series (one exp per sample and
    level).  Rows of levels where the logistic is constant over the samples are NaN.
    """
    cdef Py_ssize_t n = tau.shape[0], i, j, q, k, n_c, n_ratio, k_lo, k_hi
    cdef double s1 = 0.0, sv = 0.0, svv = 0.0, base, span, w, h, reach, x, e0, e, wi, wvi
    cdef double best, p1, pv, s_e, ve, cv, cost, b
    cdef double *w2v = <double *>malloc((n + 1) * sizeof(double))
    cdef double *buf
    cdef double *se
    cdef double *see
    cdef double *sev
    cdef double *up
    cdef double *up_v
    cdef double *ratio
    if w2v == NULL:
        return -1
    for i in range(n):
        w2v[i] = w2[i] * vs[i]
        s1 += w2[i]
        sv += w2v[i]
        svv += w2v[i] * vs[i]
    base = svv - sv * sv / s1  # the constant fit
    span = tau[n - 1] - tau[0]
    for j in range(n_lev):
        for q in range(4):
            out[4 * j + q] = NAN
    for j in range(n_lev):
        w = exp(log_widths[j])
        h = _max(w, h_min)
        n_c = <Py_ssize_t>(span / h) + 2  # the last centre at or beyond the last sample
        reach = WINDOW * w
        n_ratio = <Py_ssize_t>(2.0 * reach / h) + 2
        buf = <double *>malloc((5 * (n_c + 1) + n_ratio) * sizeof(double))
        if buf == NULL:
            free(w2v)
            return -1
        se = buf
        see = buf + (n_c + 1)
        sev = buf + 2 * (n_c + 1)
        up = buf + 3 * (n_c + 1)  # difference arrays of the upper-plateau sums (e = 1)
        up_v = buf + 4 * (n_c + 1)
        ratio = buf + 5 * (n_c + 1)
        for q in range(5 * (n_c + 1)):
            buf[q] = 0.0
        for q in range(n_ratio):
            ratio[q] = exp(q * (h / w))
        for i in range(n):
            x = tau[i] - tau[0]
            k_lo = <Py_ssize_t>ceil((x - reach) / h)
            if k_lo < 0:
                k_lo = 0
            if k_lo > n_c:
                k_lo = n_c
            k_hi = <Py_ssize_t>floor((x + reach) / h)
            if k_hi > n_c - 1:
                k_hi = n_c - 1
            # centres below k_lo lie more than the window before the sample: e = 1
            up[0] += w2[i]
            up[k_lo] -= w2[i]
            up_v[0] += w2v[i]
            up_v[k_lo] -= w2v[i]
            if k_hi < k_lo:
                continue
            e0 = exp(-(x - k_lo * h) / w)
            wi = w2[i]
            wvi = w2v[i]
            for q in range(k_hi - k_lo + 1):
                e = 1.0 / (1.0 + e0 * ratio[q])
                se[k_lo + q] += wi * e
                see[k_lo + q] += wi * e * e
                sev[k_lo + q] += wvi * e
        best = INFINITY
        p1 = 0.0
        pv = 0.0
        for k in range(n_c):
            p1 += up[k]
            pv += up_v[k]
            s_e = se[k] + p1
            ve = see[k] + p1 - s_e * s_e / s1  # s1 x weighted variance of e
            if not ve > 1e-10 * s1:
                continue  # e constant over the samples: (offset, amplitude) not separable
            cv = sev[k] + pv - s_e * sv / s1
            cost = base - cv * cv / ve
            if cost < best:
                best = cost
                b = cv / ve
                out[4 * j + 0] = cost
                out[4 * j + 1] = tau[0] + k * h
                out[4 * j + 2] = (sv - b * s_e) / s1
                out[4 * j + 3] = b
        free(buf)
    free(w2v)
    return 0


cdef double _projected(const double[::1] tau, const double[::1] vs, const double[::1] ws, double c, double lw,
                       double *e, double *out, bint want_jac) noexcept nogil:
    """Variable projection at (centre ``c``, log width ``lw``): returns the cost.

    Solves the weighted linear least squares for (offset, amplitude) into ``out[0:2]``;
    with ``want_jac`` also the Gauss-Newton matrix of the projected residuals (Kaufman's
    Jacobian ``P_perp D``, ``D`` the weighted derivatives of the model in (c, lw)) into
    ``out[2:5]`` (its entries 00, 01, 11) and the exact gradient ``D^T r`` into
    ``out[5:7]``.  ``e`` (n,) is work space.  Cost is the sum of squares / 2; a logistic
    constant over the samples leaves the amplitude 0 (and the derivatives 0).
    """
    cdef Py_ssize_t n = tau.shape[0], i
    cdef double inv_w = exp(-_min(_max(lw, -LOG_W_CLIP), LOG_W_CLIP))
    cdef double s11 = 0.0, s1e = 0.0, see = 0.0, s1v = 0.0, sev = 0.0, ei, w2, det, a, b, cost, wi, r
    cdef double d0d0 = 0.0, d0d1 = 0.0, d1d1 = 0.0, g0 = 0.0, g1 = 0.0, dc, dl
    cdef double f10 = 0.0, f11 = 0.0, fe0 = 0.0, fe1 = 0.0  # Phi^T D, Phi = weighted (1, e)
    cdef double q00, q01, q11
    for i in range(n):
        ei = _expit((tau[i] - c) * inv_w)
        e[i] = ei
        w2 = ws[i] * ws[i]
        s11 += w2
        s1e += w2 * ei
        see += w2 * ei * ei
        s1v += w2 * vs[i]
        sev += w2 * ei * vs[i]
    det = s11 * see - s1e * s1e
    if det > 1e-12 * s11 * see:
        a = (see * s1v - s1e * sev) / det
        b = (s11 * sev - s1e * s1v) / det
    else:
        a = s1v / s11
        b = 0.0
    out[0] = a
    out[1] = b
    cost = 0.0
    for i in range(n):
        wi = ws[i]
        ei = e[i]
        r = (a + b * ei - vs[i]) * wi
        cost += r * r
        if want_jac:
            dc = -b * ei * (1.0 - ei) * inv_w * wi
            dl = dc * (tau[i] - c)
            d0d0 += dc * dc
            d0d1 += dc * dl
            d1d1 += dl * dl
            g0 += dc * r
            g1 += dl * r
            f10 += wi * dc
            f11 += wi * dl
            fe0 += wi * ei * dc
            fe1 += wi * ei * dl
    if want_jac:
        # D^T D - (Phi^T D)^T (Phi^T Phi)^-1 (Phi^T D), (Phi^T Phi) = [[s11, s1e], [s1e, see]]
        if det > 1e-12 * s11 * see:
            q00 = (see * f10 * f10 - 2.0 * s1e * f10 * fe0 + s11 * fe0 * fe0) / det
            q01 = (see * f10 * f11 - s1e * (f10 * fe1 + f11 * fe0) + s11 * fe0 * fe1) / det
            q11 = (see * f11 * f11 - 2.0 * s1e * f11 * fe1 + s11 * fe1 * fe1) / det
        else:
            q00 = 0.0
            q01 = 0.0
            q11 = 0.0
        out[2] = _max(d0d0 - q00, 0.0)
        out[3] = d0d1 - q01
        out[4] = _max(d1d1 - q11, 0.0)
        out[5] = g0
        out[6] = g1
    return 0.5 * cost


cdef double _polish(const double[::1] tau, const double[::1] vs, const double[::1] ws, double c0, double lw0,
                    const double *lo, const double *hi, double *e, double *p) noexcept nogil:
    """Levenberg-Marquardt on the projected problem in (centre, log width) from the grid.

    Box ``lo``, ``hi`` (2,): a parameter on a bound whose gradient points out of the box
    is held there (projected LM), trial points are clipped into it.  Marquardt's
    diagonal scaling.  Stops as MINPACK's lmder does but with tighter tolerances
    (ftol = xtol = 1e-10, MINPACK's default 1e-8): when both the actual and the
    predicted relative reduction of the cost are below ftol, or the step is below xtol
    relative to the parameters, or no damping gives a descent (damping updated by
    Nielsen's gain-ratio rule); also after ``_HELD`` iterations with the width held
    on its lower bound (a step sharper than the sampling: the cost is flat in the
    centre but for exponentially small tails, and the polish is not a fit anyway).  After
    ``_RUN`` successive steps the same way (a crawl), the step is doubled while the cost
    falls.

    Writes ``p`` (4,): (offset, amplitude, centre, log width), scaled; returns the cost
    (sum of squares / 2).  ``e`` (n,) is work space.
    """
    cdef double out[7]
    cdef double trial_out[7]
    cdef double x[2]
    cdef double trial[2]
    cdef double step[2]
    cdef double cost, lam, nu, prev0, prev1, a00, a01, a11, g0, g1, top, d0, d1, c_new, m00, m11, det
    cdef double du0, du1, predicted, rho, t3, m, y0, y1, c_y, reduction, old_cost
    cdef bint free0, free1, accepted, same, small_step
    cdef int held, run, it
    x[0] = _min(_max(c0, lo[0]), hi[0])
    x[1] = _min(_max(lw0, lo[1]), hi[1])
    cost = _projected(tau, vs, ws, x[0], x[1], e, out, True)
    lam = 1e-3
    nu = 2.0
    held = 0
    run = 0
    prev0 = 0.0
    prev1 = 0.0
    for it in range(MAX_ITER):
        a00 = out[2]
        a01 = out[3]
        a11 = out[4]
        g0 = out[5]
        g1 = out[6]
        top = _max(a00, a11)
        if not top > 0.0 or cost == 0.0:
            break
        d0 = _max(a00, 1e-12 * top)
        d1 = _max(a11, 1e-12 * top)
        free0 = not ((x[0] <= lo[0] and g0 > 0.0) or (x[0] >= hi[0] and g0 < 0.0))
        free1 = not ((x[1] <= lo[1] and g1 > 0.0) or (x[1] >= hi[1] and g1 < 0.0))
        held = held + 1 if not free1 and x[1] <= lo[1] else 0
        if held > HELD or not (free0 or free1):
            break  # pressed against the box: ends on its edge
        accepted = False
        c_new = cost
        while lam < 1e16:
            m00 = a00 + lam * d0
            m11 = a11 + lam * d1
            if free0 and free1:
                det = m00 * m11 - a01 * a01
                if not det > 0.0:
                    lam *= nu
                    nu *= 2.0
                    continue
                step[0] = (-g0 * m11 + g1 * a01) / det
                step[1] = (-g1 * m00 + g0 * a01) / det
            elif free0:
                step[0] = -g0 / m00
                step[1] = 0.0
            else:
                step[0] = 0.0
                step[1] = -g1 / m11
            trial[0] = _min(_max(x[0] + step[0], lo[0]), hi[0])
            trial[1] = _min(_max(x[1] + step[1], lo[1]), hi[1])
            c_new = _projected(tau, vs, ws, trial[0], trial[1], e, trial_out, False)
            if c_new <= cost:
                accepted = True
                break
            lam *= nu
            nu *= 2.0
        if not accepted:
            break  # no descent left at any damping: a minimum to rounding
        du0 = trial[0] - x[0]
        du1 = trial[1] - x[1]
        predicted = -(g0 * du0 + g1 * du1) - 0.5 * (a00 * du0 * du0 + 2.0 * a01 * du0 * du1
                                                     + a11 * du1 * du1)
        # Nielsen's damping update from the gain ratio (the model's prediction is poor
        # where residuals are large, e.g. noise fitted by a step: damp more)
        rho = (cost - c_new) / predicted if predicted > 0.0 else 0.0
        t3 = 2.0 * rho - 1.0
        lam = _max(lam * _max(1.0 / 3.0, 1.0 - t3 * (t3 * t3)), 1e-12)  # numba's unrolled ** 3
        nu = 2.0
        # successive steps the same way: a crawl along a valley (for a step sharper than
        # the sampling the cost flattens as exp(-gap / width), so each Gauss-Newton step
        # is short); try doubling the step while the cost falls
        same = (du0 > 0.0) == (prev0 > 0.0) and (du1 > 0.0) == (prev1 > 0.0)
        run = run + 1 if same else 1
        prev0 = du0
        prev1 = du1
        if run >= RUN:
            m = 2.0
            while m <= 1024.0:
                y0 = _min(_max(x[0] + m * du0, lo[0]), hi[0])
                y1 = _min(_max(x[1] + m * du1, lo[1]), hi[1])
                c_y = _projected(tau, vs, ws, y0, y1, e, trial_out, False)
                if not c_y < c_new:
                    break
                trial[0] = y0
                trial[1] = y1
                c_new = c_y
                predicted = INFINITY  # not a converged step
                if y0 == lo[0] or y0 == hi[0] or y1 == lo[1] or y1 == hi[1]:
                    break
                m *= 2.0
            du0 = trial[0] - x[0]
            du1 = trial[1] - x[1]
        small_step = (fabs(du0) <= XTOL * (fabs(x[0]) + XTOL)
                      and fabs(du1) <= XTOL * (fabs(x[1]) + XTOL))
        reduction = cost - c_new
        old_cost = cost
        x[0] = trial[0]
        x[1] = trial[1]
        cost = _projected(tau, vs, ws, x[0], x[1], e, out, True)
        if small_step or (reduction <= FTOL * old_cost and fabs(predicted) <= FTOL * old_cost):
            break
    p[0] = out[0]
    p[1] = out[1]
    p[2] = x[0]
    p[3] = x[1]
    return cost


def _jacobian(const double[::1] tau, const double[::1] vs, const double[::1] ws, const double[::1] p):
    """Weighted residuals (n,) and their Jacobian (n, 4) in the scaled parameters ``p``.

    The same as the former MINPACK fit's (offset, amplitude, centre, log width).
    """
    cdef Py_ssize_t n = tau.shape[0], i
    jac_a = np.empty((n, 4))
    fun_a = np.empty(n)
    cdef double[:, ::1] jac = jac_a
    cdef double[::1] fun = fun_a
    cdef double inv_w, z, e, de, wi
    with nogil:
        inv_w = exp(-_min(_max(p[3], -LOG_W_CLIP), LOG_W_CLIP))
        for i in range(n):
            z = (tau[i] - p[2]) * inv_w
            e = _expit(z)
            de = e * (1.0 - e)
            wi = ws[i]
            fun[i] = (p[0] + p[1] * e - vs[i]) * wi
            jac[i, 0] = wi
            jac[i, 1] = e * wi
            jac[i, 2] = -p[1] * de * inv_w * wi
            jac[i, 3] = -p[1] * de * z * wi
    return jac_a, fun_a


cdef int _fit(const double[::1] tau, const double[::1] vs, const double[::1] ws, double log_w_min,
              double log_w_max, double h_min, double *p_in, double *p_edge) noexcept nogil:
    cdef Py_ssize_t n = tau.shape[0], n_lev, j, k, q, r, n_cand, first, n_done
    cdef double cj, c0, lw0, reach, cost, cost_in, cost_edge
    cdef double lo[2]
    cdef double hi[2]
    cdef double p[4]
    cdef bint resolved, explored
    cdef int status = 0
    n_lev = <Py_ssize_t>floor((log_w_max - log_w_min) / LOG2) + 2
    # one block: log widths, squared weights, the grid's rows, the order, the polishes' ends, e
    cdef double *buf = <double *>malloc((n_lev + n + 4 * n_lev + 2 * n_lev + n + 1) * sizeof(double))
    cdef Py_ssize_t *order = <Py_ssize_t *>malloc((n_lev + 1) * sizeof(Py_ssize_t))
    if buf == NULL or order == NULL:
        free(buf)
        free(order)
        return -1
    cdef double *log_widths = buf
    cdef double *w2 = buf + n_lev
    cdef double *cand = w2 + n
    cdef double *ends = cand + 4 * n_lev  # (centre, log width) where the polishes ended
    cdef double *e = ends + 2 * n_lev
    for j in range(n_lev):
        log_widths[j] = log_w_min + j * ((log_w_max - log_w_min) / (n_lev - 1))
    for j in range(n):
        w2[j] = ws[j] * ws[j]
    if _grid(tau, vs, w2, log_widths, n_lev, h_min, cand) != 0:
        free(buf)
        free(order)
        return -1
    lo[0] = -CENTRE_BOX
    lo[1] = log_w_min
    hi[0] = CENTRE_BOX
    hi[1] = LOG_W_TOP
    # the levels by grid cost, by insertion (a dozen or two; NaN levels, where nothing
    # is separable, left out)
    n_cand = 0
    for j in range(n_lev):
        cj = cand[4 * j]
        if isnan(cj):
            continue
        k = n_cand
        while k > 0 and cand[4 * order[k - 1]] > cj:
            order[k] = order[k - 1]
            k -= 1
        order[k] = j
        n_cand += 1
    for q in range(4):
        p_in[q] = NAN
        p_edge[q] = NAN
    cost_in = INFINITY
    cost_edge = INFINITY
    # the best level of widths of a sample spacing or more goes first: a resolved
    # transition, which steps at outliers can outrank on the grid
    first = -1
    for r in range(n_cand):
        if exp(log_widths[order[r]]) >= 4.0 * h_min:
            first = r
            break
    if first > 0:
        k = order[first]
        for r in range(first, 0, -1):
            order[r] = order[r - 1]
        order[0] = k
    n_done = 0
    resolved = False
    for r in range(n_cand):
        if n_done >= MAX_POLISH or (n_done >= N_POLISH and resolved):
            break
        c0 = cand[4 * order[r] + 1]
        lw0 = log_widths[order[r]]
        # a start near where a polish ended lies in a basin already explored
        reach = _max(exp(lw0), h_min)
        explored = False
        for q in range(n_done):
            if fabs(ends[2 * q] - c0) < reach and fabs(ends[2 * q + 1] - lw0) < SAME_BASIN:
                explored = True
        if explored:
            continue
        cost = _polish(tau, vs, ws, c0, lw0, lo, hi, e, p)
        ends[2 * n_done] = p[2]
        ends[2 * n_done + 1] = p[3]
        n_done += 1
        if not (fabs(p[0]) < INFINITY and fabs(p[1]) < INFINITY and cost < INFINITY):
            continue
        if p[3] <= log_w_min + ON_BOUND:
            if cost < cost_edge:
                cost_edge = cost
                for q in range(4):
                    p_edge[q] = p[q]
        else:
            # an end within a factor _NEAR_STEP of the sharpest width is most often a
            # crawl towards the step that stopped short: the search goes on
            resolved = resolved or p[3] > log_w_min + NEAR_STEP
            if cost < cost_in:
                cost_in = cost
                for q in range(4):
                    p_in[q] = p[q]
    free(buf)
    free(order)
    return status


def _fit_scaled(const double[::1] tau, const double[::1] vs, const double[::1] ws, double log_w_min,
                double log_w_max, double h_min):
    """Least squares of the scaled logistic from the grid's best width levels.

    Polishes are confined to a box: width from ``exp(log_w_min)`` to
    ``exp(_LOG_W_TOP)`` spans, centre within ``_CENTRE_BOX`` spans of the middle.  As
    in the three-start MINPACK fit this replaces, a polish ending on the lowest width
    (a step sharper than the sampling) is not a fit: the best other one is taken.
    Each width level's best grid point is a candidate.  In the order of their grid
    cost (but the best level of widths of at least a sample spacing first) they are
    polished, but for those that start near where an earlier polish ended (within one
    of their widths in centre and ``_SAME_BASIN`` in log width: the same basin),
    ``_N_POLISH`` of them, and on while all have ended on the lowest width or within
    a factor 2 of it, up to ``_MAX_POLISH`` in all.

    ``tau`` (n >= 2, sorted, not all equal), ``vs``, ``ws`` (n,): scaled times, velocities
    and weights.

    Returns
    -------
    p_in, p_edge : (4,) ndarray
        Best polish not on the lowest width, and the best on it; NaN if none.
    """
    if tau.shape[0] < 2 or vs.shape[0] != tau.shape[0] or ws.shape[0] != tau.shape[0]:
        raise ValueError("_fit_scaled: tau, vs, ws must be of one length, at least 2")
    p_in_a = np.empty(4)
    p_edge_a = np.empty(4)
    cdef double[::1] p_in = p_in_a, p_edge = p_edge_a
    cdef int status
    with nogil:
        status = _fit(tau, vs, ws, log_w_min, log_w_max, h_min, &p_in[0], &p_edge[0])
    if status != 0:
        raise MemoryError()
    return p_in_a, p_edge_a
