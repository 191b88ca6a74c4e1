"""Elastic cells in Stokes flow: membrane forces -> single layer -> vertex velocities,
with the channel wall's traction solved as in the rigid solver (viscosity ratio 1
here; other ratios add the double layer of :mod:`ptv.bim._double_layer`, solved in
:meth:`ElasticFlow._double_layer`).

Pure numerics (arrays in, arrays out); :mod:`ptv.bim._settle` drives it.

Formulation
-----------
With equal inner and outer viscosities the velocity everywhere (inside the cells too)
is the background flow plus single layers of the membrane load and of the wall:

    u(x) = u_inf(x) + 1/(8 pi mu) [ sum_cells int G(x, y) f(y) dS + int_wall G(x, y) q(y) dS ],

f the force per area each membrane exerts on the fluid (its elastic and bending
forces, massless membrane), q the wall's traction density (Pozrikidis 1992, Ch. 5).
The membrane is a mesh of flat triangles (the cell's vertices and triangles); the
nodal forces F_i of :class:`~ptv.bim._membrane.MembraneMechanics` become a constant
density per triangle, f_t = sum_{i in t} F_i / (3 A_i) (A_i one third of the areas
around vertex i), which conserves the total force exactly.  The membrane's own flow
is evaluated at the triangle centroids by :func:`membrane_apply` (a hand-written
kernel for flat triangles, ~5x cheaper than the rigid solver's curved
elements) and spread to the vertices with the transpose of that map, u_i =
sum_t A_t u_t / (3 A_i): the discrete mobility is then nearly symmetric and the
dynamics dissipates the elastic energy (collocation at the vertices let mesh-scale
modes grow slowly, measured).  The wall's flow at the vertices uses the rigid
solver's quadrature (:func:`ptv.bim._kernels.apply`).  Vertices move with the fluid
(no slip): dx_i/dt = u(x_i).

Wall: collocation at the wall panel centres, u = 0 there (the background already
vanishes on the walls and is the inflow on the end caps), so the wall density solves
S_ww q = -S_wm f, with the deflation of the closed window's null space as in
:func:`ptv.bim.solve`.  S_ww depends only on the wall mesh, which is translated
rigidly along the duct with the cells (the window follows them): the duct is
invariant under that translation, so S_ww is assembled and LU-factorised once.

Time stepping and its stability limit
-------------------------------------
(The explicit scheme, ``settle(..., scheme="explicit")``; the default semi-implicit
step and its limit are in :mod:`ptv.bim._implicit`.)
Heun's method (explicit RK2, second order).  The linearised dynamics is
dx/dt = -M H x with M the (symmetric positive) Stokes mobility and H the elastic
Hessian, so the eigenvalues are real and negative; Heun, like Euler, is stable for
dt |lambda|_max <= 2.  A membrane mode of wavenumber k under a tension modulus K has
force density ~ K k^2 delta and, on a sheet in fluid of viscosity mu on both sides,
velocity f / (4 mu k): rate K k / (4 mu); bending, force density kappa k^4 delta:
rate kappa k^3 / (4 mu).  The shortest resolved wave has k ~ pi / h (h the smallest
edge), so

    dt_max = 2 / (c_s K pi / (4 mu h) + c_b kappa pi^3 / (4 mu h^3)),

K the stiffest in-plane modulus (Skalak K_a = G_s (1 + 2C), or 3 G_s for
neo-Hookean).  The order-one constants c_s, c_b (the discrete operators are not
exactly the continuum ones) were measured on a perturbed capsule relaxing at rest
(92 vertices): with c = 1 the run was stable at 2 x the formula's dt, marginal at
4 x and blew up within 2 steps at 8 x; ``C_SHEAR = C_BEND = 0.5`` keeps a factor ~2
of margin, and the default step is ``DT_SAFETY`` = 0.8 of the limit
(tests/test_bim_settle.py checks stability at the limit and a clean stop far beyond).
"""

import numpy as np
import scipy.linalg
from numba import njit, prange

from . import _double_layer as DL
from . import _flat as F
from . import _kernels as K
from ._membrane import MembraneMechanics
from ._solver import _Mesh

__all__ = ["ElasticFlow", "stable_time_step", "vertex_normals", "volume", "area", "second_moment"]

#: Measured constants of the stability limit (module docstring).
C_SHEAR, C_BEND = 0.5, 0.5
#: Fraction of the stability limit used by default.
DT_SAFETY = 0.8
#: Viscosity ratio != 1: the wall's response to the double layer is iterated until the
#: velocity changes by less than this fraction of the largest velocity (at most
#: WALL_DL_MAX_ITER iterations).
WALL_DL_TOL = 1e-6
WALL_DL_MAX_ITER = 30


_GL8X, _GL8W = K.gauss_legendre01(8)


@njit(cache=True, inline="always")
def _stokeslet(acc, x, y0, y1, y2, w, f):
    r0 = x[0] - y0; r1 = x[1] - y1; r2 = x[2] - y2
    rr = r0 * r0 + r1 * r1 + r2 * r2
    ir = 1.0 / np.sqrt(rr)
    rf = (r0 * f[0] + r1 * f[1] + r2 * f[2]) * ir * ir * ir * w
    acc[0] += w * ir * f[0] + r0 * rf
    acc[1] += w * ir * f[1] + r1 * rf
    acc[2] += w * ir * f[2] + r2 * rf


@njit(cache=True)
def _tri7(acc, x, a, b, c, area, f):
    for q in range(7):
        u = K.T7U[q]; v = K.T7V[q]; l = 1.0 - u - v
        _stokeslet(acc, x, l * a[0] + u * b[0] + v * c[0], l * a[1] + u * b[1] + v * c[1],
                   l * a[2] + u * b[2] + v * c[2], 2.0 * K.T7W[q] * area, f)


@njit(cache=True)
def _tri_sub(acc, x, a, b, c, area, f, level):
    """Uniform 1 -> 4 subdivision ``level`` times, 7-point rule on each piece."""
    if level == 0:
        _tri7(acc, x, a, b, c, area, f)
        return
    ab = 0.5 * (a + b); bc = 0.5 * (b + c); ca = 0.5 * (c + a)
    _tri_sub(acc, x, a, ab, ca, 0.25 * area, f, level - 1)
    _tri_sub(acc, x, ab, b, bc, 0.25 * area, f, level - 1)
    _tri_sub(acc, x, ca, bc, c, 0.25 * area, f, level - 1)
    _tri_sub(acc, x, ab, bc, ca, 0.25 * area, f, level - 1)


@njit(cache=True, inline="always")
def _corner(acc, x, a, b, c, area, f):
    """Triangle (a, b, c) with the target x at corner a (see membrane_apply)."""
    for k in range(_GL8X.shape[0]):
        t = _GL8X[k]
        d0 = b[0] - a[0] + t * (c[0] - b[0])
        d1 = b[1] - a[1] + t * (c[1] - b[1])
        d2 = b[2] - a[2] + t * (c[2] - b[2])
        _stokeslet(acc, x, x[0] - d0, x[1] - d1, x[2] - d2, 2.0 * area * _GL8W[k], f)


@njit(cache=True, parallel=True)
def membrane_apply(X, target_vertex, target_triangle, V, T, q, out):
    """out (P, 3) += int G(X_p, y) q dS over flat triangles T of vertices V with a
    constant density q (m, 3) per triangle (G = I/r + r r^T/r^3, no 1/(8 pi mu)).

    target_vertex[p] is the vertex X_p sits on (or -1), target_triangle[p] the
    triangle whose centroid it is (or -1; that triangle is split into three at the
    centroid).  A triangle with the target at
    a corner a: y = a + s (b - a + t (c - b)) makes G J = 2 A G(b - a + t (c - b)) (G
    is homogeneous of degree -1), a smooth 1-D integral in t (8-point Gauss).  Other
    triangles by distance d from the centroid in units of the longest edge h: > 4:
    centroid; > 1.5: 7-point rule; closer: 7-point rule on 4^L pieces with
    h / 2^L <= d / 1.5 (L <= 5).  Hand-written for speed: the rigid solver's curved
    element quadrature took ~5x longer (162 vertices, measured) and the velocities are
    needed twice per time step."""
    P = X.shape[0]
    M = T.shape[0]
    for p in prange(P):
        x = X[p]
        acc = np.zeros(3)
        iv = target_vertex[p]
        it = target_triangle[p]
        for j in range(M):
            i0 = T[j, 0]; i1 = T[j, 1]; i2 = T[j, 2]
            a = V[i0]; b = V[i1]; c = V[i2]
            f = q[j]
            area = F.area_vector(a, b, c)[3]
            if j == it:
                _corner(acc, x, x, b, c, area / 3.0, f)
                _corner(acc, x, x, c, a, area / 3.0, f)
                _corner(acc, x, x, a, b, area / 3.0, f)
                continue
            if iv == i0 or iv == i1 or iv == i2:
                if iv == i1:
                    a, b, c = b, c, a
                elif iv == i2:
                    a, b, c = c, a, b
                _corner(acc, x, a, b, c, area, f)
                continue
            g0, g1, g2, d, h = F.distance_size(x, a, b, c)
            level = F.quadrature_level(d, h)
            if level == F.POINT:
                _stokeslet(acc, x, g0, g1, g2, area, f)
            elif level == F.SEVEN:
                _tri7(acc, x, a, b, c, area, f)
            else:
                _tri_sub(acc, x, a, b, c, area, f, level)
        out[p, 0] += acc[0]; out[p, 1] += acc[1]; out[p, 2] += acc[2]


def stable_time_step(mechanics, vertices, viscosity_mpa_s):
    """Explicit stability limit dt_max (s) of one membrane (module docstring)."""
    x = np.asarray(vertices, float)
    t = mechanics.triangles
    p = x[t]
    h = float(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=-1).min())
    Kmax = mechanics.G * (1 + 2 * mechanics.C) if mechanics.law == "skalak" else 3 * mechanics.G
    Kmax = max(Kmax, mechanics.G)
    mu = viscosity_mpa_s
    rate = C_SHEAR * Kmax * np.pi / (4 * mu * h) + C_BEND * mechanics.kappa * np.pi ** 3 / (4 * mu * h ** 3)
    # Units: mu [mPa s] h [um] / K [pN/um] = 1e-3 s.
    return 2.0 / rate * 1e-3


def _triangle_normals(x, t):
    p = x[t]
    return p, np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])


def volume(x, t):
    """Enclosed volume of the flat mesh (um^3)."""
    p, N = _triangle_normals(x, t)
    return float(np.einsum("md,md->", p[:, 0], N) / 6.0)


def area(x, t):
    """Area of the flat mesh (um^2)."""
    _, N = _triangle_normals(x, t)
    return float(0.5 * np.linalg.norm(N, axis=1).sum())


def vertex_normals(x, t):
    """Area-weighted unit normals at the vertices, and the barycentric vertex areas."""
    _, N = _triangle_normals(x, t)
    n = np.zeros_like(x)
    for k in range(3):
        np.add.at(n, t[:, k], N)
    A = np.zeros(len(x))
    np.add.at(A, t.ravel(), np.repeat(0.5 * np.linalg.norm(N, axis=1) / 3, 3))
    return n / np.linalg.norm(n, axis=1, keepdims=True), A


def second_moment(x, t):
    """Centroid (3,) and second moment S_ij = int (x - c)_i (x - c)_j dV (3, 3) of the
    enclosed volume: int x_i x_j dV = 1/5 int_S x_i x_j (x . n) dS (divergence theorem,
    div(x_i x_j x) = 5 x_i x_j), integrated exactly on the flat triangles."""
    from ._shapes import T7_UV, T7_W

    p, N = _triangle_normals(x, t)
    u, v = T7_UV[:, 0], T7_UV[:, 1]
    y = (p[:, None, 0] * (1 - u - v)[None, :, None] + p[:, None, 1] * u[None, :, None]
         + p[:, None, 2] * v[None, :, None])                         # (m, 7, 3)
    w = T7_W[None, :] * np.einsum("mqd,md->mq", y, N)                  # (x.n) dS
    V = float(w.sum() / 3.0)
    c = 0.25 * np.einsum("mq,mqd->d", w, y) / V                       # div(x_i x) = 4 x_i
    S = 0.2 * np.einsum("mq,mqi,mqj->ij", w, y, y) - V * np.outer(c, c)
    return c, S, V


class ElasticFlow:
    """Vertex velocities of elastic cells in a scene (each cell's membrane's viscosity
    ratio; != 1 adds the double layer, :mod:`ptv.bim._double_layer`).

    Parameters
    ----------
    scene : Scene
        Background flow, viscosity, channel.
    mechanics : list of MembraneMechanics
        One per cell (fixed triangulations).
    wall_nodes : (n, 9, 3) ndarray or None
        The wall window at the initial configuration; ``x_ref`` the mean cell
        centroid x it was built around.
    """

    def __init__(self, scene, mechanics, wall_nodes=None, x_ref=0.0):
        self.scene = scene
        self.mu = scene.viscosity_mpa_s
        self.mech = list(mechanics)
        self.tris = [m.triangles for m in self.mech]
        self.x_ref = float(x_ref)
        # Viscosity ratio per cell (the membrane's; 1 for cells without one).
        self.lams = [1.0 if c.membrane is None else float(c.membrane.viscosity_ratio) for c in scene.cells]
        if len(self.lams) != len(self.mech):
            self.lams = [1.0] * len(self.mech)
        #: Iterations of the wall's response to the double layer in the last solve.
        self.wall_iterations = 0
        self.wall0 = wall_nodes
        self.lu = None
        if wall_nodes is not None:
            wm = _Mesh([], wall_nodes)
            n = len(wm)
            A = np.zeros((3 * n, 3 * n))
            X = np.ascontiguousarray(wm.cen)
            K.assemble(X, np.arange(n, dtype=np.int64), *wm.args(), A)
            A /= 8 * np.pi * self.mu
            # Deflation of q = n on the closed window (as in solve()).
            area_c = wm.area.sum()
            s_c = 2 * np.sqrt(area_c / (4 * np.pi)) / (3 * self.mu) / area_c
            nint = np.zeros((n, 3))
            nint[:, 2] = wm.area
            A += np.outer(s_c * wm.nrm.ravel(), nint.ravel())
            self.lu = scipy.linalg.lu_factor(A, overwrite_a=True, check_finite=False)
            self.n_wall = n

    def shift(self, xs):
        """Window translation (um) for vertex sets ``xs``: the mean centroid moved."""
        c = np.mean([x.mean(0)[0] for x in xs])
        return c - self.x_ref

    def densities(self, xs):
        """Membrane forces (list of (n, 3) pN) and per-triangle densities (pN/um^2)."""
        F, q = [], []
        for x, m in zip(xs, self.mech):
            f = m.forces(x)
            _, Ai = vertex_normals(x, m.triangles)
            F.append(f)
            q.append((f / (3 * Ai[:, None]))[m.triangles].sum(1))
        return F, q

    def solve(self, xs):
        """Vertex velocities (list of (n, 3) mm/s), the wall panels and the wall
        density (or None), and the membrane densities."""
        xs = [np.ascontiguousarray(x, dtype=float) for x in xs]
        _, q = self.densities(xs)
        qm = np.ascontiguousarray(np.concatenate(q))
        V = np.ascontiguousarray(np.concatenate(xs))
        offs = np.cumsum([0] + [len(x) for x in xs])
        T = np.ascontiguousarray(np.concatenate([t + o for t, o in zip(self.tris, offs[:-1])]))
        c = 1.0 / (8 * np.pi * self.mu)
        # The membrane's own flow is evaluated at the triangle centroids and spread to
        # the vertices with the transpose of the force -> density map (u_i = sum over
        # the triangles t at i of A_t u_t / (3 A_i)): the discrete mobility is then
        # (nearly) symmetric and the elastic power sum F.u equals sum A_t f_t.u_t, so
        # the dynamics dissipates energy.  Collocating at the vertices instead made
        # a relaxing capsule slowly unstable (mesh-scale modes grew, measured).
        P = V[T]
        cen = np.ascontiguousarray(P.mean(1))
        At = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
        ut = np.zeros_like(cen)
        membrane_apply(cen, np.full(len(cen), -1, np.int64), np.arange(len(T), dtype=np.int64), V, T, qm, ut)
        u = np.zeros_like(V)
        Ai = np.zeros(len(V))
        for k in range(3):
            np.add.at(u, T[:, k], At[:, None] * ut)
            np.add.at(Ai, T[:, k], At)
        u /= Ai[:, None]
        wall = qw = Wv = None
        if self.lu is not None:
            s = self.shift(xs)
            wall = self.wall0.copy()
            wall[:, :, 0] += s
            wm = _Mesh([], wall)
            Xw = np.ascontiguousarray(wm.cen)
            uw = np.zeros_like(Xw)
            none = np.full(len(Xw), -1, np.int64)
            membrane_apply(Xw, none, none, V, T, qm, uw)
            qw = scipy.linalg.lu_solve(self.lu, -(c * uw).ravel(), check_finite=False).reshape(-1, 3)
            if any(lam != 1.0 for lam in self.lams):
                # The wall -> vertex map as a matrix: the double layer's iteration
                # reuses it (_double_layer).
                Wv = np.empty((3 * len(V), 3 * len(Xw)))
                K.assemble(V, np.full(len(V), -1, np.int64), *wm.args(), Wv)
                uwall = (Wv @ qw.ravel()).reshape(-1, 3)
            else:
                uwall = np.empty_like(V)
                K.apply(V, np.full(len(V), -1, np.int64), *wm.args(), np.ascontiguousarray(qw), uwall)
            u += uwall
        u = self.scene.background(V) + c * u
        self.proj = None
        if any(lam != 1.0 for lam in self.lams):
            u, qw = self._double_layer(xs, u, wall, qw, offs, Wv)
        return [u[a:b] for a, b in zip(offs[:-1], offs[1:])], wall, qw, q

    def _double_layer(self, xs, u1, wall, qw, offs, Wv=None):
        """Velocities at viscosity ratios != 1 (:mod:`ptv.bim._double_layer`): A u =
        u1 (u1 the velocity at ratio 1) with the membranes' double layer in A (dense,
        all cells), and the wall's response to the double layer iterated: its
        density q_w gains A_w^-1 (sum (1 - lambda)/(8 pi) D[u]) at its collocation
        points (A_w the factorised wall matrix), whose flow at the vertices enters the
        right-hand side; a fixed-point iteration (the double layer of a rigid motion
        vanishes outside the cell, so only the membrane's motion relative to its
        rigid motion reaches the wall: converges in a few iterations, measured)."""
        A, proj = DL.surface_matrix(xs, self.tris, self.lams)
        self.proj = proj
        lu = scipy.linalg.lu_factor(A, check_finite=False)
        v0 = scipy.linalg.lu_solve(lu, u1.ravel(), check_finite=False)
        v = v0
        self.wall_iterations = 0
        if wall is None:
            return v.reshape(-1, 3), qw
        wm = _Mesh([], wall)
        Xw = np.ascontiguousarray(wm.cen)
        V = np.ascontiguousarray(np.concatenate(xs))
        c = 1.0 / (8 * np.pi * self.mu)
        scale = max(float(np.abs(u1).max()), 1e-300)
        # The two maps of the iteration, as matrices (once per solve; the iterations
        # are then matrix products): double layer -> wall points, wall density ->
        # vertices.
        Dw = DL.off_surface_matrix(Xw, xs, self.tris, self.lams, proj)
        if Wv is None:
            Wv = np.empty((3 * len(V), 3 * len(Xw)))
            K.assemble(V, np.full(len(V), -1, np.int64), *wm.args(), Wv)
        dq = np.zeros_like(qw)
        for it in range(WALL_DL_MAX_ITER):
            dq = scipy.linalg.lu_solve(self.lu, Dw @ v, check_finite=False)
            v_new = v0 + scipy.linalg.lu_solve(lu, c * (Wv @ dq), check_finite=False)
            dq = dq.reshape(-1, 3)
            change = float(np.abs(v_new - v).max())
            v = v_new
            self.wall_iterations = it + 1
            if change < WALL_DL_TOL * scale:
                break
        else:
            import warnings

            from ._scene import ResolutionWarning

            warnings.warn(f"the wall's response to the double layer did not converge in {WALL_DL_MAX_ITER} "
                          f"iterations (last change {change / scale:.2g} of the largest velocity): a cell very "
                          "close to the wall? velocities may be inaccurate", ResolutionWarning, stacklevel=3)
        return v.reshape(-1, 3), qw + dq


def make_mechanics(shape_current, shape_reference, membrane):
    """MembraneMechanics of a cell (flat triangles of its mesh)."""
    return MembraneMechanics(shape_reference.vertices, shape_current.triangles,
                             shear_modulus=membrane.shear_modulus_uN_m, area_modulus=membrane.area_modulus_uN_m,
                             bending_modulus=membrane.bending_modulus_pN_um,
                             spontaneous_curvature=membrane.spontaneous_curvature_1_um, law=membrane.law,
                             area_law=getattr(membrane, "area_law", "triangle"))


def correct_volume(x, t, target):
    """Move the vertices along their normals so that the volume is ``target`` (a
    uniform normal displacement dV / A, iterated twice: exact to O(dV^3))."""
    for _ in range(2):
        n, Ai = vertex_normals(x, t)
        dv = target - volume(x, t)
        x = x + n * (dv / Ai.sum())
    return x


def taylor_deformation(x, t, plane=(0, 1)):
    """Taylor deformation D = (L - B) / (L + B) of a closed mesh in a coordinate plane:
    L, B the largest and smallest semi-axes, in that plane, of the ellipsoid with the
    same second moment of volume (S = V / 5 diag(a^2, b^2, c^2) for an ellipsoid)."""
    _, S, V = second_moment(np.asarray(x, float), np.asarray(t))
    i, j = plane
    w = np.linalg.eigvalsh(S[np.ix_([i, j], [i, j])])
    L, B = np.sqrt(5 * w[::-1] / V)
    return float((L - B) / (L + B))
