"""The linker's per-frame loop, compiled at install time (Cython; issue 14: no numba
compilation on the first run).

Ported from the numba kernels of ptv/track/_link.py (``_run`` with ``_predict``,
``_pairs``, ``_update``, ``_add``, and ``_components``), the same floating-point
operations in the same order (tests/test_native_link_sigmoid.py checks the outputs bit for
bit against the numba kernels'), Python's ``min``/``max`` semantics kept.  The loops run
without the GIL (``ptv batch`` links videos in threads); the arrays returned to Python are
allocated with it.  See ptv/track/_link.py for what the loop does and when it hands back to
Python.
"""

import numpy as np

from libc.math cimport sqrt
from libc.stdint cimport int64_t
from libc.stdlib cimport free, malloc, realloc

_SMOOTH = 0.6  # weight of the newest step in the velocity estimate
_FIRST_STEP = 1.5  # a track's first step is less certain: its search radius is wider
_NEIGHBOURS = 4  # established tracks whose velocities predict a new track's first step
_NEED_NOTHING, _NEED_ASSIGNMENT, _NEED_PRIOR, _NEED_TREE = 0, 1, 2, 3

cdef double SMOOTH = _SMOOTH
cdef double FIRST_STEP = _FIRST_STEP
cdef enum:
    NEIGHBOURS = 4
    NEED_NOTHING = 0
    NEED_ASSIGNMENT = 1
    NEED_PRIOR = 2
    NEED_TREE = 3
    NO_MEMORY = -1


cdef struct Work:
    # scratch of one run() call: established tracks, pair counts, the candidate pairs and
    # the ambiguous ones handed back to Python (rows, cols, cost)
    int64_t *est
    int64_t *counts
    int64_t *col_counts
    int64_t *prow
    int64_t *pcol
    Py_ssize_t cap
    int64_t *rows
    int64_t *cols
    double *cost
    Py_ssize_t n_rest


cdef inline double _fmax(double a, double b) noexcept nogil:
    return b if b > a else a  # Python's max(a, b)


cdef void _predict(int64_t t, const int64_t[::1] act, Py_ssize_t nact, const double[:, ::1] pos,
                   const double[:, ::1] vel, const int64_t[::1] last, const int64_t[::1] seen,
                   double search_range, double[:, ::1] pred, double[::1] radius, int64_t *est) noexcept nogil:
    """Predicted position and search radius of each active track (brute-force local flow)."""
    cdef Py_ssize_t n_est = 0, a, q, i, j, k, nb, p
    cdef double ub2, gap, vx, vy, factor, dx, dy, d2, total, sx, sy, w
    cdef double bd[NEIGHBOURS]
    cdef int64_t bi[NEIGHBOURS]
    for a in range(nact):
        if seen[act[a]] >= 2:
            est[n_est] = act[a]
            n_est += 1
    k = NEIGHBOURS if NEIGHBOURS < n_est else n_est
    ub2 = (10 * search_range) * (10 * search_range)
    for a in range(nact):
        i = act[a]
        gap = <double>(t - last[i])
        vx = vel[i, 0]
        vy = vel[i, 1]
        factor = 1.0
        if seen[i] == 1:
            factor = FIRST_STEP
            if n_est:
                # the k nearest established tracks strictly within 10 search ranges, by
                # distance (ties: lower track index first), as cKDTree.query gives them
                nb = 0
                for q in range(n_est):
                    j = est[q]
                    dx = pos[i, 0] - pos[j, 0]
                    dy = pos[i, 1] - pos[j, 1]
                    d2 = dx * dx + dy * dy
                    if not d2 < ub2:
                        continue
                    if nb == k and not d2 < bd[k - 1]:
                        continue
                    p = nb if nb < k else k - 1
                    while p > 0 and bd[p - 1] > d2:
                        bd[p] = bd[p - 1]
                        bi[p] = bi[p - 1]
                        p -= 1
                    bd[p] = d2
                    bi[p] = j
                    if nb < k:
                        nb += 1
                if nb:
                    total = 0.0
                    sx = 0.0
                    sy = 0.0
                    for q in range(nb):
                        w = 1.0 / (sqrt(bd[q]) + search_range)
                        total += w
                        sx += w * vel[bi[q], 0]
                        sy += w * vel[bi[q], 1]
                    total = _fmax(total, 1e-300)
                    vx = sx / total
                    vy = sy / total
        pred[a, 0] = pos[i, 0] + gap * vx
        pred[a, 1] = pos[i, 1] + gap * vy
        radius[a] = search_range * sqrt(gap) * factor


cdef int _pairs(const double[:, ::1] xs, Py_ssize_t s, Py_ssize_t e, Py_ssize_t nact,
                const double[:, ::1] pred, const double[::1] radius, double r2, int64_t[::1] out,
                Work *w) noexcept nogil:
    """Candidate pairs; links the unambiguous ones into ``out``, the others into w.rows/cols/cost.

    Returns 0, or NO_MEMORY.
    """
    cdef Py_ssize_t m = e - s, n_pairs = 0, n_rest = 0, a, j, p, q
    cdef double rr, dx, dy
    cdef int64_t *grown
    for a in range(nact):
        w.counts[a] = 0
    for j in range(m):
        w.col_counts[j] = 0
    for a in range(nact):
        out[a] = -1
        rr = radius[a] * radius[a]
        for j in range(m):
            dx = pred[a, 0] - xs[s + j, 0]
            dy = pred[a, 1] - xs[s + j, 1]
            if dx * dx + dy * dy <= rr:
                if n_pairs == w.cap:
                    grown = <int64_t *>realloc(w.prow, 2 * w.cap * sizeof(int64_t))
                    if grown == NULL:
                        return NO_MEMORY
                    w.prow = grown
                    grown = <int64_t *>realloc(w.pcol, 2 * w.cap * sizeof(int64_t))
                    if grown == NULL:
                        return NO_MEMORY
                    w.pcol = grown
                    w.cap *= 2
                w.prow[n_pairs] = a
                w.pcol[n_pairs] = j
                n_pairs += 1
                w.counts[a] += 1
                w.col_counts[j] += 1
    for p in range(n_pairs):
        a = w.prow[p]
        j = w.pcol[p]
        if w.counts[a] == 1 and w.col_counts[j] == 1:
            out[a] = j
        else:
            n_rest += 1
    free(w.rows)
    free(w.cols)
    free(w.cost)
    w.rows = <int64_t *>malloc((n_rest + 1) * sizeof(int64_t))
    w.cols = <int64_t *>malloc((n_rest + 1) * sizeof(int64_t))
    w.cost = <double *>malloc((n_rest + 1) * sizeof(double))
    if w.rows == NULL or w.cols == NULL or w.cost == NULL:
        return NO_MEMORY
    q = 0
    for p in range(n_pairs):
        a = w.prow[p]
        j = w.pcol[p]
        if not (w.counts[a] == 1 and w.col_counts[j] == 1):
            dx = pred[a, 0] - xs[s + j, 0]
            dy = pred[a, 1] - xs[s + j, 1]
            w.rows[q] = a
            w.cols[q] = j
            w.cost[q] = (dx * dx + dy * dy) / (radius[a] * radius[a]) * r2
            q += 1
    w.n_rest = n_rest
    return 0


cdef Py_ssize_t _update(int64_t t, const double[:, ::1] xs, Py_ssize_t s, Py_ssize_t e,
                        const int64_t[::1] act, Py_ssize_t nact, const int64_t[::1] out, double[:, ::1] pos,
                        double[:, ::1] vel, int64_t[::1] last, int64_t[::1] seen,
                        int64_t[::1] assigned) noexcept nogil:
    """Move the linked tracks on; returns how many features of the frame are unlinked."""
    cdef Py_ssize_t m = e - s, j, a, c, n_new = 0
    cdef int64_t tid
    cdef double dt, w, step
    for j in range(m):
        assigned[s + j] = -1
    for a in range(nact):
        if out[a] >= 0:
            assigned[s + out[a]] = act[a]
    for j in range(m):
        tid = assigned[s + j]
        if tid < 0:
            n_new += 1
            continue
        dt = <double>(t - last[tid])
        w = 1.0 if seen[tid] == 1 else SMOOTH
        for c in range(2):
            step = (xs[s + j, c] - pos[tid, c]) / dt
            vel[tid, c] = w * step + (1 - w) * vel[tid, c]
            pos[tid, c] = xs[s + j, c]
        last[tid] = t
        seen[tid] += 1
    return n_new


cdef void _add(int64_t t, const double[:, ::1] xs, Py_ssize_t s, Py_ssize_t e, const double *start,
               double[:, ::1] pos, double[:, ::1] vel, int64_t[::1] last, int64_t[::1] seen,
               int64_t[::1] assigned, int64_t[::1] act, int64_t[::1] state) noexcept nogil:
    """New tracks for the unlinked features of the frame, moving by ``start`` ((k, 2), C
    order; NULL: at rest)."""
    cdef int64_t n = state[0], nact = state[1]
    cdef Py_ssize_t q = 0, j
    for j in range(e - s):
        if assigned[s + j] < 0:
            pos[n, 0] = xs[s + j, 0]
            pos[n, 1] = xs[s + j, 1]
            vel[n, 0] = start[2 * q] if start != NULL else 0.0
            vel[n, 1] = start[2 * q + 1] if start != NULL else 0.0
            last[n] = t
            seen[n] = 1
            assigned[s + j] = n
            act[nact] = n
            n += 1
            nact += 1
            q += 1
    state[0] = n
    state[1] = nact


def add(int64_t t, const double[:, ::1] xs, Py_ssize_t s, Py_ssize_t e, const double[:, ::1] start,
        double[:, ::1] pos, double[:, ::1] vel, int64_t[::1] last, int64_t[::1] seen,
        int64_t[::1] assigned, int64_t[::1] act, int64_t[::1] state):
    """New tracks for the unlinked features of frame rows ``s:e``, moving by ``start`` (k, 2)."""
    cdef Py_ssize_t j, n_new = 0
    for j in range(e - s):
        if assigned[s + j] < 0:
            n_new += 1
    if n_new and (start.shape[0] < n_new or start.shape[1] != 2):
        raise ValueError(f"add: {n_new} unlinked features need (k >= {n_new}, 2) start velocities,"
                         f" not ({start.shape[0]}, {start.shape[1]})")
    cdef const double *p = &start[0, 0] if n_new else NULL
    with nogil:
        _add(t, xs, s, e, p, pos, vel, last, seen, assigned, act, state)


cdef int _loop(Py_ssize_t *fi_p, int resume, const int64_t[::1] fr, const int64_t[::1] starts,
               const double[:, ::1] xs, int64_t memory, double search_range, double r2, bint has_prior,
               int64_t brute_max, double[:, ::1] pos, double[:, ::1] vel, int64_t[::1] last,
               int64_t[::1] seen, int64_t[::1] act, int64_t[::1] state, double[:, ::1] pred,
               double[::1] radius, int64_t[::1] out, int64_t[::1] assigned, Work *w) noexcept nogil:
    cdef Py_ssize_t fi = fi_p[0], n_chunks = starts.shape[0] - 1, s, e, a, nact, n_new
    cdef int64_t t
    while fi < n_chunks:
        s = starts[fi]
        e = starts[fi + 1]
        t = fr[s]
        if resume == 0:
            # tracks missed for more than memory frames end (they never come back)
            nact = 0
            for a in range(state[1]):
                if t - last[act[a]] <= memory + 1:
                    act[nact] = act[a]
                    nact += 1
            state[1] = nact
            for a in range(nact):
                out[a] = -1
            if nact and e > s:
                if nact * (e - s) > brute_max:
                    fi_p[0] = fi
                    return NEED_TREE
                _predict(t, act, nact, pos, vel, last, seen, search_range, pred, radius, w.est)
                if _pairs(xs, s, e, nact, pred, radius, r2, out, w) == NO_MEMORY:
                    return NO_MEMORY
                if w.n_rest:
                    fi_p[0] = fi
                    return NEED_ASSIGNMENT
        resume = 0
        n_new = _update(t, xs, s, e, act, state[1], out, pos, vel, last, seen, assigned)
        if n_new:
            if has_prior:
                fi_p[0] = fi
                return NEED_PRIOR
            _add(t, xs, s, e, NULL, pos, vel, last, seen, assigned, act, state)
        fi += 1
    fi_p[0] = fi
    return NEED_NOTHING


def run(Py_ssize_t fi, int resume, const int64_t[::1] fr, const int64_t[::1] starts, const double[:, ::1] xs,
        int64_t memory, double search_range, double r2, bint has_prior, int64_t brute_max,
        double[:, ::1] pos, double[:, ::1] vel, int64_t[::1] last, int64_t[::1] seen, int64_t[::1] act,
        int64_t[::1] state, double[:, ::1] pred, double[::1] radius, int64_t[::1] out,
        int64_t[::1] assigned):
    """Link frames from chunk ``fi`` on until Python is needed.

    ``resume``: 0 start frame ``fi``; 1 its pairs are assigned (``out``), update.
    Returns (chunk, need, rows, cols, cost): ``need`` says what Python must do for
    chunk ``chunk`` (_NEED_NOTHING: all done); rows, cols, cost the ambiguous pairs
    (_NEED_ASSIGNMENT), else empty.
    """
    cdef Work w
    cdef int need
    cdef Py_ssize_t n_tracks = pos.shape[0], q
    cdef Py_ssize_t n_rows = xs.shape[0]
    cdef int64_t[::1] rows_v, cols_v
    cdef double[::1] cost_v
    w.est = <int64_t *>malloc((n_tracks + 1) * sizeof(int64_t))
    w.counts = <int64_t *>malloc((n_tracks + 1) * sizeof(int64_t))
    w.col_counts = <int64_t *>malloc((n_rows + 1) * sizeof(int64_t))
    w.cap = 4 * n_tracks + 16
    w.prow = <int64_t *>malloc(w.cap * sizeof(int64_t))
    w.pcol = <int64_t *>malloc(w.cap * sizeof(int64_t))
    w.rows = NULL
    w.cols = NULL
    w.cost = NULL
    w.n_rest = 0
    try:
        if w.est == NULL or w.counts == NULL or w.col_counts == NULL or w.prow == NULL or w.pcol == NULL:
            raise MemoryError()
        with nogil:
            need = _loop(&fi, resume, fr, starts, xs, memory, search_range, r2, has_prior, brute_max,
                         pos, vel, last, seen, act, state, pred, radius, out, assigned, &w)
        if need == NO_MEMORY:
            raise MemoryError()
        n = w.n_rest if need == NEED_ASSIGNMENT else 0
        rows = np.empty(n, np.int64)
        cols = np.empty(n, np.int64)
        cost = np.empty(n)
        rows_v, cols_v, cost_v = rows, cols, cost
        for q in range(n):
            rows_v[q] = w.rows[q]
            cols_v[q] = w.cols[q]
            cost_v[q] = w.cost[q]
        return fi, need, rows, cols, cost
    finally:
        free(w.est)
        free(w.counts)
        free(w.col_counts)
        free(w.prow)
        free(w.pcol)
        free(w.rows)
        free(w.cols)
        free(w.cost)


cdef inline int64_t _find(int64_t *parent, int64_t x) noexcept nogil:
    while parent[x] != x:
        parent[x] = parent[parent[x]]
        x = parent[x]
    return x


def components(const int64_t[::1] rows, const int64_t[::1] cols, const double[::1] cost, int64_t n, int64_t m,
               double r2):
    """The connected components of the ambiguous pairs, each as its assignment matrix.

    The matrix of a component with tracks ``ur`` and features ``uc`` (each sorted) is
    [[C, D], [D', 0]]: C the pair costs (1e18 where not a candidate), D "not linked"
    (r2 on the diagonal, 1e18 elsewhere), as _solve_components builds it.  Returns
    the matrices (flat), each one's offset, a and b, and ur, uc (flat, offsets by
    the cumulative a and b).
    """
    cdef Py_ssize_t nm = n + m, n_pairs = rows.shape[0], x, p, c, q, i, j, a, b, k
    cdef int64_t ra, rb, r, n_comp = 0
    cdef int64_t *parent = <int64_t *>malloc((nm + 1) * sizeof(int64_t))
    cdef int64_t *label = <int64_t *>malloc((nm + 1) * sizeof(int64_t))
    cdef int64_t *root_label = <int64_t *>malloc((nm + 1) * sizeof(int64_t))
    cdef int64_t *local = <int64_t *>malloc((nm + 1) * sizeof(int64_t))
    cdef char *used = <char *>malloc(nm + 1)
    cdef int64_t[::1] na, nb, off, a_off, b_off, ur, uc
    cdef double[::1] mats
    try:
        if parent == NULL or label == NULL or root_label == NULL or local == NULL or used == NULL:
            raise MemoryError()
        with nogil:
            for x in range(nm):
                parent[x] = x
            for p in range(n_pairs):
                ra = _find(parent, rows[p])
                rb = _find(parent, n + cols[p])
                if ra != rb:
                    parent[ra if ra > rb else rb] = rb if rb < ra else ra
            for x in range(nm):
                label[x] = -1
                root_label[x] = -1
                used[x] = 0
            for p in range(n_pairs):
                used[rows[p]] = 1
                used[n + cols[p]] = 1
            for x in range(nm):  # in node order: rows (sorted), then cols (sorted)
                if used[x]:
                    r = _find(parent, x)
                    if root_label[r] < 0:
                        root_label[r] = n_comp
                        n_comp += 1
                    label[x] = root_label[r]
        na_a = np.zeros(n_comp, np.int64)
        nb_a = np.zeros(n_comp, np.int64)
        off_a = np.zeros(n_comp + 1, np.int64)
        a_off_a = np.zeros(n_comp + 1, np.int64)
        b_off_a = np.zeros(n_comp + 1, np.int64)
        na, nb, off, a_off, b_off = na_a, nb_a, off_a, a_off_a, b_off_a
        with nogil:
            for x in range(nm):  # index of a node within its component
                if label[x] >= 0:
                    c = label[x]
                    if x < n:
                        local[x] = na[c]
                        na[c] += 1
                    else:
                        local[x] = nb[c]
                        nb[c] += 1
            for c in range(n_comp):
                k = na[c] + nb[c]
                off[c + 1] = off[c] + k * k
                a_off[c + 1] = a_off[c] + na[c]
                b_off[c + 1] = b_off[c] + nb[c]
        mats_a = np.empty(off[n_comp])
        ur_a = np.empty(a_off[n_comp], np.int64)
        uc_a = np.empty(b_off[n_comp], np.int64)
        mats, ur, uc = mats_a, ur_a, uc_a
        with nogil:
            for q in range(off[n_comp]):
                mats[q] = 1e18
            for x in range(nm):
                if label[x] >= 0:
                    c = label[x]
                    a = na[c]
                    b = nb[c]
                    k = a + b
                    if x < n:
                        i = local[x]
                        ur[a_off[c] + i] = x
                        mats[off[c] + i * k + b + i] = r2  # row i "not linked"
                    else:
                        j = local[x]
                        uc[b_off[c] + j] = x - n
                        mats[off[c] + (a + j) * k + j] = r2  # column j "not linked"
            for c in range(n_comp):
                a = na[c]
                b = nb[c]
                k = a + b
                for i in range(a, k):
                    for j in range(b, k):
                        mats[off[c] + i * k + j] = 0.0
            for p in range(n_pairs):
                c = label[rows[p]]
                k = na[c] + nb[c]
                mats[off[c] + local[rows[p]] * k + local[n + cols[p]]] = cost[p]
        return mats_a, off_a, na_a, nb_a, ur_a, uc_a, a_off_a, b_off_a
    finally:
        free(parent)
        free(label)
        free(root_label)
        free(local)
        free(used)
