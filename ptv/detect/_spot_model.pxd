# cython: language_level=3
# The pixel-integrated unit Gaussian of ptv.detect._mle (its docstring), shared by the
# compiled kernels of _mle_cy.pyx and _centroid_cy.pyx: inline, as numba inlined it.

from libc.math cimport erfc, exp, sqrt, M_PI


cdef inline void erf_parts(const double* u, Py_ssize_t w, double c, double s, double* e, double* de_dc,
                           double* de_ds) noexcept nogil:
    """Pixel-integrated unit 1-D Gaussian of centre ``c``, sigma ``s`` at pixel centres
    ``u`` (w,), consecutive integers, and its derivatives in ``c`` and ``s``: fills
    ``e, de_dc, de_ds`` (w,).  The normal CDF and density once per pixel edge (w + 1)."""
    # np.sqrt(2 pi) and 1 / math.sqrt(2) of _mle.py (sqrt correctly rounded: the same doubles)
    cdef double SQRT2PI = sqrt(2.0 * M_PI), INV_SQRT2 = 1.0 / sqrt(2.0)
    cdef double inv_s = 1.0 / s
    cdef double a_lo = (u[0] - 0.5 - c) * inv_s
    cdef double cdf_lo = 0.5 * erfc(-a_lo * INV_SQRT2)
    cdef double p_lo = exp(-0.5 * a_lo * a_lo) / SQRT2PI
    cdef double a_hi, cdf_hi, p_hi
    cdef Py_ssize_t k
    for k in range(w):
        a_hi = (u[k] + 0.5 - c) * inv_s
        cdf_hi = 0.5 * erfc(-a_hi * INV_SQRT2)
        p_hi = exp(-0.5 * a_hi * a_hi) / SQRT2PI
        e[k] = cdf_hi - cdf_lo
        de_dc[k] = -(p_hi - p_lo) * inv_s
        de_ds[k] = -(a_hi * p_hi - a_lo * p_lo) * inv_s
        a_lo, cdf_lo, p_lo = a_hi, cdf_hi, p_hi
