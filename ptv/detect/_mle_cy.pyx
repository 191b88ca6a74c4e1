# cython: language_level=3
"""The maximum-likelihood fit of stacked spot windows and the score test for a second
spot (:mod:`ptv.detect._mle`), compiled at install time (issue 14: the first run must
not compile them).  The former numba kernels, line for line: the same double operations
in the same order (IEEE, no contraction into FMA: setup.py), Python's ``min``/``max``
(``b if b < a else a``: NaN as numba had it), libm's erfc, exp and sqrt.  The loops run
without the GIL.
"""

from libc.math cimport fabs, isfinite, sqrt, NAN, INFINITY
from libc.stdint cimport int64_t
from libc.stdlib cimport malloc, free

from ptv.detect._spot_model cimport erf_parts

import numpy as np

cdef double _EPS = 1e-6


cdef inline double _max(double a, double b) noexcept nogil:
    return b if b > a else a  # Python's max(a, b)


cdef inline double _min(double a, double b) noexcept nogil:
    return b if b < a else a  # Python's min(a, b)


def _erf_parts(const double[::1] u, double c, double s, double[::1] e, double[::1] de_dc, double[::1] de_ds):
    """Pixel-integrated unit 1-D Gaussian of centre ``c``, sigma ``s`` at pixel centres
    ``u`` (w,), consecutive integers, and its derivatives in ``c`` and ``s``: fills
    ``e, de_dc, de_ds`` (w,).  Neighbouring pixels share an edge, so the normal CDF and
    density are evaluated once per edge (w + 1), not twice per pixel."""
    if u.shape[0] == 0:
        return
    with nogil:
        erf_parts(&u[0], u.shape[0], c, s, &e[0], &de_dc[0], &de_ds[0])


cdef bint _cholesky(const double* H, Py_ssize_t p, double* L) noexcept nogil:
    """Lower Cholesky factor of a small symmetric ``H`` (p x p) into ``L``; False if not positive definite."""
    cdef Py_ssize_t i, j, k
    cdef double acc
    for i in range(p):
        for j in range(i + 1):
            acc = H[i * p + j]
            for k in range(j):
                acc -= L[i * p + k] * L[j * p + k]
            if i == j:
                if not acc > 0.0:
                    return False
                L[i * p + i] = sqrt(acc)
            else:
                L[i * p + j] = acc / L[j * p + j]
    return True


cdef void _cholesky_apply(const double* L, const double* g, Py_ssize_t p, double* z, double* out) noexcept nogil:
    """Solve ``L L^T out = g`` (``z`` a work vector)."""
    cdef Py_ssize_t i, k
    cdef double acc
    for i in range(p):
        acc = g[i]
        for k in range(i):
            acc -= L[i * p + k] * z[k]
        z[i] = acc / L[i * p + i]
    for i in range(p - 1, -1, -1):
        acc = z[i]
        for k in range(i + 1, p):
            acc -= L[k * p + i] * out[k]
        out[i] = acc / L[i * p + i]


cdef void _neighbour_light(Py_ssize_t i, const int64_t[::1] ptr, const int64_t[::1] nbr, const int64_t[::1] cy,
                           const int64_t[::1] cx, const double[::1] x, const double[::1] y, const double[::1] A,
                           const double[::1] s, const double* u, Py_ssize_t w, double* out, double* ex, double* ey,
                           double* d1, double* d2) noexcept nogil:
    """Light of the neighbours of candidate ``i`` (current parameters) in its window (w x w)."""
    cdef Py_ssize_t a, c, k, j
    for a in range(w * w):
        out[a] = 0.0
    for k in range(ptr[i], ptr[i + 1]):
        j = nbr[k]
        erf_parts(u, w, x[j] + <double>(cx[j] - cx[i]), s[j], ex, d1, d2)
        erf_parts(u, w, y[j] + <double>(cy[j] - cy[i]), s[j], ey, d1, d2)
        for a in range(w):
            for c in range(w):
                out[a * w + c] += A[j] * ey[a] * ex[c]


cdef void _fisher(const double* win, double* wt, const double* nbi, double x, double y, double A, double b,
                  double s, const double* u, Py_ssize_t w, double gain, double offset, double read_var,
                  double sat_cut, Py_ssize_t p, double* H, double* g, double* ex, double* dex, double* dsx,
                  double* ey, double* dey, double* dsy, double* chi2_out, double* nval_out) noexcept nogil:
    """Fisher information ``H`` (p x p) and score ``g`` of one window (``win``, ``wt``: its
    w x w pixels) at the parameters given; the window's chi-square and the weight of the
    pixels it sums into ``chi2_out``, ``nval_out`` (see _mle.py's ``_fisher``)."""
    erf_parts(u, w, x, s, ex, dex, dsx)
    erf_parts(u, w, y, s, ey, dey, dsy)
    cdef double h00 = 0.0, h01 = 0.0, h02 = 0.0, h03 = 0.0, h11 = 0.0, h12 = 0.0, h13 = 0.0, h22 = 0.0
    cdef double h23 = 0.0, h33 = 0.0, h04 = 0.0, h14 = 0.0, h24 = 0.0, h34 = 0.0, h44 = 0.0
    cdef double g0 = 0.0, g1 = 0.0, g2 = 0.0, g3 = 0.0, g4 = 0.0
    cdef double chi2 = 0.0, nval = 0.0
    cdef bint five = p == 5
    cdef Py_ssize_t a, c, q, t
    cdef double eya, Aeya, Adeya, Adsya, wgt, E, mu, m, var, winv, j0, j1, j2, j4, d, res, w0, w1, w2, w4
    for a in range(w):
        eya = ey[a]
        Aeya = A * eya
        Adeya = A * dey[a]
        Adsya = A * dsy[a]
        for c in range(w):
            wgt = wt[a * w + c]
            if wgt == 0.0:
                continue
            E = eya * ex[c]
            mu = b + A * E + nbi[a * w + c]
            if mu > sat_cut:
                # expected near or above saturation: left out for good (see _mle.py)
                wt[a * w + c] = 0.0
                continue
            m = mu - offset
            if m < _EPS:
                m = _EPS
            var = gain * m + read_var
            if var < _EPS:
                var = _EPS
            winv = wgt / var
            j0 = Aeya * dex[c]
            j1 = Adeya * ex[c]
            j2 = E
            d = win[a * w + c] - mu
            res = d * winv
            chi2 += d * res
            nval += wgt
            w0 = j0 * winv
            w1 = j1 * winv
            w2 = j2 * winv
            g0 += j0 * res
            g1 += j1 * res
            g2 += j2 * res
            g3 += res
            h00 += w0 * j0
            h01 += w0 * j1
            h02 += w0 * j2
            h03 += w0
            h11 += w1 * j1
            h12 += w1 * j2
            h13 += w1
            h22 += w2 * j2
            h23 += w2
            h33 += winv
            if five:
                j4 = Adsya * ex[c] + Aeya * dsx[c]
                w4 = j4 * winv
                g4 += j4 * res
                h04 += w0 * j4
                h14 += w1 * j4
                h24 += w2 * j4
                h34 += w4
                h44 += w4 * j4
    H[0 * p + 0] = h00
    H[0 * p + 1] = h01
    H[0 * p + 2] = h02
    H[0 * p + 3] = h03
    H[1 * p + 1] = h11
    H[1 * p + 2] = h12
    H[1 * p + 3] = h13
    H[2 * p + 2] = h22
    H[2 * p + 3] = h23
    H[3 * p + 3] = h33
    g[0] = g0
    g[1] = g1
    g[2] = g2
    g[3] = g3
    if five:
        H[0 * p + 4] = h04
        H[1 * p + 4] = h14
        H[2 * p + 4] = h24
        H[3 * p + 4] = h34
        H[4 * p + 4] = h44
        g[4] = g4
    for q in range(p):
        for t in range(q):
            H[q * p + t] = H[t * p + q]
    chi2_out[0] = chi2
    nval_out[0] = nval


cdef Py_ssize_t _mle_k(const double[:, :, ::1] win, double[:, :, ::1] wt, double[::1] x, double[::1] y,
                       double[::1] A, double[::1] b, double[::1] s, double sign, double gain, double offset,
                       double read_var, double sat_cut, bint fit_sigma, int64_t n_iter, double tol,
                       double rel_tol, int64_t stall_after, const int64_t[::1] ptr, const int64_t[::1] nbr,
                       const int64_t[::1] cy, const int64_t[::1] cx, double[:, :, ::1] cov,
                       unsigned char[::1] ok, int64_t[::1] steps, double[::1] chi, double* work,
                       unsigned char* flags) noexcept nogil:
    cdef Py_ssize_t n = win.shape[0], w = win.shape[1]
    cdef Py_ssize_t r = (w - 1) // 2
    cdef Py_ssize_t p = 5 if fit_sigma else 4
    cdef Py_ssize_t i, k, q, t, it, n_done = 0
    # the work arrays, in one block: u (w), nbi (w * w), t1..t4 (4 w), ex..dsy (6 w),
    # H, Lf (p * p each), g, step, zf, e_col, col (p each), last, last1, last2, lamp (n each)
    cdef double* u = work
    cdef double* nbi = u + w
    cdef double* t1 = nbi + w * w
    cdef double* t2 = t1 + w
    cdef double* t3 = t2 + w
    cdef double* t4 = t3 + w
    cdef double* ex = t4 + w
    cdef double* dex = ex + w
    cdef double* dsx = dex + w
    cdef double* ey = dsx + w
    cdef double* dey = ey + w
    cdef double* dsy = dey + w
    cdef double* H = dsy + w
    cdef double* Lf = H + p * p
    cdef double* g = Lf + p * p
    cdef double* step = g + p
    cdef double* zf = step + p
    cdef double* e_col = zf + p
    cdef double* col = e_col + p
    cdef double* last = col + p
    cdef double* last1 = last + n
    cdef double* last2 = last1 + n
    cdef double* lamp = last2 + n
    cdef unsigned char* active = flags
    cdef unsigned char* moved = active + n
    cdef unsigned char* stalled = moved + n
    cdef unsigned char* good = stalled + n
    cdef bint final, any_active
    cdef double chi2, nval, dx, dy, a_new, s_new, lam2, move, lam, pred
    for k in range(w):
        u[k] = <double>(k - r)
    for q in range(p * p):
        Lf[q] = 0.0
    for i in range(n):
        active[i] = True
        moved[i] = False
        stalled[i] = False
        good[i] = False
        last[i] = INFINITY
        last1[i] = INFINITY
        last2[i] = INFINITY
        lamp[i] = INFINITY
    it = 0
    final = n_iter <= 0
    while True:
        if not final:
            n_done = it + 1
        any_active = False
        for i in range(n):
            if not final:
                moved[i] = False
                if not active[i]:
                    continue
                any_active = True
                steps[i] += 1
            _neighbour_light(i, ptr, nbr, cy, cx, x, y, A, s, u, w, nbi, t1, t2, t3, t4)
            _fisher(&win[i, 0, 0], &wt[i, 0, 0], nbi, x[i], y[i], A[i], b[i], s[i], u, w, gain, offset, read_var,
                    sat_cut, p, H, g, ex, dex, dsx, ey, dey, dsy, &chi2, &nval)
            chi[i] = chi2 / _max(nval - 4.0, 1.0)
            if not final:
                # a relative ridge keeps degenerate windows solvable (see _mle.py)
                for q in range(p):
                    H[q * p + q] += 1e-10 * H[q * p + q] + 1e-300
            good[i] = _cholesky(H, p, Lf)
            if good[i]:
                for q in range(p):
                    for t in range(q + 1):
                        cov[i, q, t] = Lf[q * p + t]
            if final:
                continue
            if not good[i]:
                active[i] = False
                continue
            _cholesky_apply(Lf, g, p, zf, step)
            dx = _min(_max(step[0], -0.5), 0.5)
            dy = _min(_max(step[1], -0.5), 0.5)
            if not (isfinite(dx) and isfinite(dy)):
                active[i] = False
                good[i] = False
                continue
            x[i] += dx
            y[i] += dy
            a_new = A[i] + step[2]
            A[i] = a_new if sign * a_new > 0 else 0.5 * A[i]
            b[i] += step[3]
            if p == 5:
                s_new = _min(_max(s[i] + step[4], s[i] / 1.5), s[i] * 1.5)
                s[i] = _min(_max(s_new, 0.3), 3.0 * <double>r)
            # converged by the Newton decrement or the centre's move (see _mle.py)
            lam2 = 0.0
            for q in range(p):
                lam2 += step[q] * g[q]
            move = _max(fabs(dx), fabs(dy)) / tol
            if fabs(step[2]) > 1e-3 * fabs(A[i]):
                move = _max(move, 2.0)
            last2[i] = last1[i]
            last1[i] = last[i]
            lam = sqrt(_max(lam2, 0.0))
            if lam < lamp[i] and lamp[i] < INFINITY and lam < 5.0 * rel_tol:
                pred = lam * lam / lamp[i]
            else:
                pred = lam
            lamp[i] = lam
            last[i] = _min(move, _min(lam, pred) / rel_tol)
            if last[i] < 1.0:
                active[i] = False
            elif steps[i] >= stall_after and last[i] > 0.5 * last2[i]:
                active[i] = False  # stalled (see _mle.py)
                stalled[i] = True
                moved[i] = True
            else:
                moved[i] = True
        if final or not any_active:
            break
        for i in range(n):
            if moved[i]:
                for k in range(ptr[i], ptr[i + 1]):
                    if not stalled[nbr[k]]:
                        active[nbr[k]] = True
        it += 1
        if it >= n_iter:
            break
    for i in range(n):
        ok[i] = (good[i] and sign * A[i] > 0 and fabs(x[i]) <= r and fabs(y[i]) <= r
                 and isfinite(x[i]) and isfinite(y[i]) and last[i] < 10.0)
        if not good[i]:
            for q in range(p):
                for t in range(p):
                    cov[i, q, t] = NAN
            continue
        # the inverse from the kept factor: one factorization, p solves
        for q in range(p):
            for t in range(p):
                Lf[q * p + t] = cov[i, q, t] if t <= q else 0.0
        for q in range(p):
            for t in range(p):
                e_col[t] = 1.0 if t == q else 0.0
            _cholesky_apply(Lf, e_col, p, zf, col)
            for t in range(p):
                cov[i, t, q] = col[t]
        if ok[i]:
            for q in range(p):
                if not cov[i, q, q] > 0:
                    ok[i] = False
    return n_done


def _mle_kernel(const double[:, :, ::1] win, double[:, :, ::1] wt, double[::1] x, double[::1] y, double[::1] A,
                double[::1] b, double[::1] s, double sign, double gain, double offset, double read_var,
                double sat_cut, bint fit_sigma, int64_t n_iter, double tol, double rel_tol, int64_t stall_after,
                const int64_t[::1] ptr, const int64_t[::1] nbr, const int64_t[::1] cy, const int64_t[::1] cx,
                double[:, :, ::1] cov, ok, int64_t[::1] steps, double[::1] chi):
    """Fisher scoring of the windows (see :func:`ptv.detect._mle.fit_mle`), in place:
    ``x, y, A, b, s, wt, cov, ok, steps, chi``; returns the number of passes."""
    cdef Py_ssize_t n = win.shape[0], w = win.shape[1], p = 5 if fit_sigma else 4
    cdef unsigned char[::1] okv = ok.view(np.uint8)
    cdef double* work = <double*>malloc((14 * w + w * w + 2 * p * p + 5 * p + 4 * n + 1) * sizeof(double))
    cdef unsigned char* flags = <unsigned char*>malloc(4 * n + 1)
    cdef Py_ssize_t n_done
    if work == NULL or flags == NULL:
        free(work)
        free(flags)
        raise MemoryError()
    try:
        with nogil:
            n_done = _mle_k(win, wt, x, y, A, b, s, sign, gain, offset, read_var, sat_cut, fit_sigma, n_iter, tol,
                            rel_tol, stall_after, ptr, nbr, cy, cx, cov, okv, steps, chi, work, flags)
    finally:
        free(work)
        free(flags)
    return n_done


cdef void _split_k(const double[:, :, ::1] win, const double[:, :, ::1] wt, const double[::1] x,
                   const double[::1] y, const double[::1] A, const double[::1] b, const double[::1] s,
                   const int64_t[::1] ptr, const int64_t[::1] nbr, const int64_t[::1] cy, const int64_t[::1] cx,
                   double sign, double gain, double offset, double read_var, const unsigned char[::1] check,
                   double min_d, double gate, const double[::1] disp, double[::1] T_out, int64_t[::1] px_out,
                   int64_t[::1] py_out, double[::1] chi_out, double* work) noexcept nogil:
    cdef Py_ssize_t n = win.shape[0], w = win.shape[1]
    cdef Py_ssize_t r = (w - 1) // 2
    cdef Py_ssize_t i, k, a, c, pa, pc
    # work: u (w), nbi, wr, winv, E (w * w each), t1..t4, ex, ey (w each)
    cdef double* u = work
    cdef double* nbi = u + w
    cdef double* wr = nbi + w * w
    cdef double* winv = wr + w * w
    cdef double* E = winv + w * w  # E[k]: the unit spot's pixel integrals along one axis, centre u[k]
    cdef double* t1 = E + w * w
    cdef double* t2 = t1 + w
    cdef double* t3 = t2 + w
    cdef double* t4 = t3 + w
    cdef double* ex = t4 + w
    cdef double* ey = ex + w
    cdef double chi2, nval, mu, var, res, dof, best, dx, dy, num, den, e, tt
    for k in range(w):
        u[k] = <double>(k - r)
    for i in range(n):
        T_out[i] = 0.0
        px_out[i] = 0
        py_out[i] = 0
        if not check[i]:
            continue
        _neighbour_light(i, ptr, nbr, cy, cx, x, y, A, s, u, w, nbi, t1, t2, t3, t4)
        erf_parts(u, w, x[i], s[i], ex, t1, t2)
        erf_parts(u, w, y[i], s[i], ey, t1, t2)
        chi2 = 0.0
        nval = 0.0
        for a in range(w):
            for c in range(w):
                mu = b[i] + A[i] * ey[a] * ex[c] + nbi[a * w + c]
                var = _max(gain * _max(mu - offset, _EPS) + read_var, _EPS)
                res = win[i, a, c] - mu
                wr[a * w + c] = wt[i, a, c] * res / var
                winv[a * w + c] = wt[i, a, c] / var
                chi2 += wt[i, a, c] * res * res / var
                nval += wt[i, a, c]
        dof = _max(nval - 4.0, 1.0)
        chi_out[i] = chi2 / dof
        if chi2 / disp[i] - dof < gate * sqrt(2.0 * dof):
            continue  # the one-spot model explains the window: nothing to split
        for k in range(1, w - 1):
            erf_parts(u, w, u[k], s[i], E + k * w, t1, t2)
        best = 0.0
        for pa in range(1, w - 1):
            for pc in range(1, w - 1):
                dx = u[pc] - x[i]
                dy = u[pa] - y[i]
                if dx * dx + dy * dy < min_d * min_d:
                    continue
                num = 0.0
                den = 0.0
                for a in range(w):
                    for c in range(w):
                        e = E[pa * w + a] * E[pc * w + c]
                        num += e * wr[a * w + c]
                        den += e * e * winv[a * w + c]
                if den <= 0.0:
                    continue
                tt = sign * num / sqrt(den * disp[i])
                if tt > best:
                    best = tt
                    px_out[i] = pc - r
                    py_out[i] = pa - r
        T_out[i] = best


def _split_kernel(const double[:, :, ::1] win, const double[:, :, ::1] wt, const double[::1] x, const double[::1] y,
                  const double[::1] A, const double[::1] b, const double[::1] s, const int64_t[::1] ptr,
                  const int64_t[::1] nbr, const int64_t[::1] cy, const int64_t[::1] cx, double sign, double gain,
                  double offset, double read_var, check, double min_d, double gate, const double[::1] disp,
                  double[::1] T_out, int64_t[::1] px_out, int64_t[::1] py_out, double[::1] chi_out):
    """The score test for one more spot in each checked window (see
    :func:`ptv.detect._mle.split_scan`), into ``T_out, px_out, py_out, chi_out``."""
    cdef Py_ssize_t w = win.shape[1]
    cdef const unsigned char[::1] chk = np.ascontiguousarray(check).view(np.uint8)
    cdef double* work = <double*>malloc((8 * w + 4 * w * w + 1) * sizeof(double))
    if work == NULL:
        raise MemoryError()
    try:
        with nogil:
            _split_k(win, wt, x, y, A, b, s, ptr, nbr, cy, cx, sign, gain, offset, read_var, chk, min_d, gate,
                     disp, T_out, px_out, py_out, chi_out, work)
    finally:
        free(work)
