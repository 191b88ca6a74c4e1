"""Closed cell surfaces as curved (quadratic) triangle meshes.

Every parametric shape here is the image of the unit sphere under a smooth map
``F: S^2 -> R^3``.  The unit sphere is triangulated as a geodesic icosahedron of
frequency ``n`` (20 n^2 triangles), and both the vertices and the edge midpoints are
pushed through ``F``: each triangle becomes a six-node quadratic element whose edge
midpoints lie on the exact surface.  The solver integrates over these curved elements,
so the geometric error falls like h^3 instead of the h^2 of flat triangles.

A user mesh (:func:`mesh`) has no underlying map; its elements are flat (midpoints on
the chords) and it is used as given, or split 1 -> 4 until its edges are short enough.

All lengths are um.  Shapes are centred on their volume centroid; the croissant and
slipper point their convex "nose" towards +x (the flow direction).
"""

import functools

import numpy as np

from ptv.errors import InputError, positive_number

__all__ = ["Shape", "sphere", "ellipsoid", "biconcave", "croissant", "slipper", "mesh",
           "BICONCAVE_VOLUME_UM3", "BICONCAVE_AREA_UM2"]

# Evans & Fung (1972) biconcave disc.
_R0 = 3.91
_C0, _C2, _C4 = 0.207161, 2.002558, -1.122762

# Reference quadrature on the triangle (Radon/Dunavant 7 points, degree 5), in (u, v)
# with weights summing to 1/2 (the area of the reference triangle).
_T7_A1, _T7_B1 = 0.059715871789770, 0.470142064105115
_T7_A2, _T7_B2 = 0.797426985353087, 0.101286507323456
T7_UV = np.array([
    [1 / 3, 1 / 3],
    [_T7_B1, _T7_B1], [_T7_A1, _T7_B1], [_T7_B1, _T7_A1],
    [_T7_B2, _T7_B2], [_T7_A2, _T7_B2], [_T7_B2, _T7_A2],
])
T7_W = 0.5 * np.array([0.225] + [0.132394152788506] * 3 + [0.125939180544827] * 3)


def tri6_shape(u, v):
    """Quadratic shape functions (..., 6) and their u, v derivatives at (u, v).

    Node order: the three vertices, then the midpoints of edges 01, 12, 20.
    """
    u = np.asarray(u, float)
    v = np.asarray(v, float)
    l1 = 1 - u - v
    n = np.stack([l1 * (2 * l1 - 1), u * (2 * u - 1), v * (2 * v - 1),
                  4 * l1 * u, 4 * u * v, 4 * v * l1], axis=-1)
    du = np.stack([-(4 * l1 - 1), 4 * u - 1, 0 * u, 4 * (l1 - u), 4 * v, -4 * v], axis=-1)
    dv = np.stack([-(4 * l1 - 1), 0 * u, 4 * v - 1, -4 * u, 4 * u, 4 * (l1 - v)], axis=-1)
    return n, du, dv



def ray_x_hits(tri, y, z):
    """x of the crossings of the line (y, z) parallel to x with the flat triangles ``tri``
    (m, 3, 3) (Moller-Trumbore)."""
    o = np.array([0.0, y, z])
    d = np.array([1.0, 0.0, 0.0])
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    h = np.cross(d, e2)
    det = np.einsum("md,md->m", e1, h)
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    sv = o - tri[:, 0]
    u = np.einsum("md,md->m", sv, h) * inv
    qv = np.cross(sv, e1)
    v = (qv @ d) * inv
    t = np.einsum("md,md->m", e2, qv) * inv
    return t[ok & (u >= 0) & (v >= 0) & (u + v <= 1)]


class Shape:
    """A closed surface: a triangle mesh with curved (quadratic) or flat elements.

    Attributes
    ----------
    vertices : (n, 3) ndarray
        Mesh vertices (um).
    triangles : (m, 3) ndarray of int
        Vertex indices, counter-clockwise seen from outside (normals point outwards).
    midpoints : (m, 3, 3) ndarray
        Points on the surface near the midpoints of edges 01, 12, 20 of each triangle
        (um); for a flat mesh the chord midpoints.
    name : str
        What the shape is ("sphere", "croissant", "mesh", ...).

    Notes
    -----
    The arrays are read-only; :meth:`translated` and :meth:`rotated` return new shapes.
    """

    def __init__(self, vertices, triangles, midpoints=None, *, name="mesh", remesh=None):
        v = np.array(vertices, dtype=float)
        t = np.array(triangles, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3:
            raise InputError("a mesh needs vertices of shape (n, 3) and triangles of shape (m, 3)")
        if t.size == 0 or t.min() < 0 or t.max() >= len(v):
            raise InputError("triangle indices must lie in 0..len(vertices)-1")
        if not np.all(np.isfinite(v)):
            raise InputError("mesh vertices must be finite")
        if midpoints is None:
            p = v[t]
            midpoints = 0.5 * (p + np.roll(p, -1, axis=1))
        m = np.array(midpoints, dtype=float)
        for a in (v, t, m):
            a.setflags(write=False)
        self.vertices, self.triangles, self.midpoints, self.name = v, t, m, name
        self._remesh = remesh

    def remeshed(self, element_size_um):
        """The same surface meshed with mean edge about ``element_size_um`` (um).

        Parametric shapes are rebuilt from their map; a user mesh is split 1 -> 4
        until its mean edge is at most the size (never coarsened).
        """
        if self._remesh is not None:
            return self._remesh(element_size_um)
        h = positive_number(element_size_um, "element_size_um")
        s = self
        while s.element_size() > h and len(s.triangles) < 200000:
            s = _split(s)
        return s

    # -- geometry ---------------------------------------------------------------
    def nodes6(self):
        """(m, 6, 3) quadratic element nodes: the 3 vertices then the 3 edge midpoints."""
        return np.concatenate([self.vertices[self.triangles], self.midpoints], axis=1)

    def _quad(self):
        nodes = self.nodes6()
        n, du, dv = tri6_shape(T7_UV[:, 0], T7_UV[:, 1])
        y = np.einsum("qk,mkd->mqd", n, nodes)
        yu = np.einsum("qk,mkd->mqd", du, nodes)
        yv = np.einsum("qk,mkd->mqd", dv, nodes)
        nds = np.cross(yu, yv) * T7_W[None, :, None]  # n dS
        return y, nds

    def area(self):
        """Surface area (um^2), integrated over the curved elements."""
        _, nds = self._quad()
        return float(np.linalg.norm(nds, axis=-1).sum())

    def volume(self):
        """Enclosed volume (um^3), from the divergence theorem on the curved elements."""
        y, nds = self._quad()
        return float(np.einsum("mqd,mqd->", y, nds) / 3.0)

    def centroid(self):
        """Volume centroid (um), (3,) array."""
        y, nds = self._quad()
        # int x dV = 1/2 int x^2 n_x dS per component.
        c = 0.5 * np.einsum("mqd,mqd->d", y * y, nds)
        return c / self.volume()

    def element_size(self):
        """Mean edge length (um)."""
        p = self.vertices[self.triangles]
        return float(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=-1).mean())

    def axis_extent(self, y_um=0.0, z_um=0.0):
        """(x_rear, x_front) where the line y = y_um, z = z_um (parallel to x) enters and
        leaves the surface (um); NaNs if it misses.  Flat-triangle intersection."""
        t = ray_x_hits(self.vertices[self.triangles], y_um, z_um)
        if not t.size:
            return (np.nan, np.nan)
        return (float(t.min()), float(t.max()))

    def extent(self):
        """(2, 3) array: minimum and maximum of the vertices along x, y, z (um)."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    def translated(self, offset_um):
        """The same shape moved by ``offset_um`` (3,)."""
        o = np.asarray(offset_um, float).reshape(3)
        old = self._remesh
        remesh = None if old is None else (lambda h: old(h).translated(o))
        return Shape(self.vertices + o, self.triangles, self.midpoints + o, name=self.name, remesh=remesh)

    def rotated(self, matrix):
        """The shape rotated about the origin by a (3, 3) rotation ``matrix``."""
        r = np.asarray(matrix, float)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-9) or np.linalg.det(r) < 0:
            raise InputError("rotation matrix must be a proper (3, 3) rotation")
        old = self._remesh
        remesh = None if old is None else (lambda h: old(h).rotated(r))
        return Shape(self.vertices @ r.T, self.triangles, self.midpoints @ r.T, name=self.name, remesh=remesh)

    def __repr__(self):
        return (f"Shape({self.name!r}, {len(self.vertices)} vertices, {len(self.triangles)} triangles, "
                f"area {self.area():.2f} um^2, volume {self.volume():.2f} um^3)")


# -- geodesic unit sphere ---------------------------------------------------------
def _icosahedron():
    p = (1 + 5 ** 0.5) / 2
    v = np.array([[-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                  [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


@functools.lru_cache(maxsize=32)
def _geodesic(freq):
    """Unit-sphere geodesic mesh of frequency ``freq``: (vertices, triangles, midpoints)."""
    v0, f0 = _icosahedron()
    n = int(freq)
    pts, tris = [], []
    base = 0
    for a, b, c in f0:
        idx = {}
        local = []
        for i in range(n + 1):
            for j in range(n + 1 - i):
                k = n - i - j
                idx[i, j] = len(local)
                local.append((k * v0[a] + i * v0[b] + j * v0[c]) / n)
        for i in range(n):
            for j in range(n - i):
                tris.append((base + idx[i, j], base + idx[i + 1, j], base + idx[i, j + 1]))
                if j < n - i - 1:
                    tris.append((base + idx[i + 1, j], base + idx[i + 1, j + 1], base + idx[i, j + 1]))
        pts.extend(local)
        base += len(local)
    pts = np.array(pts)
    pts /= np.linalg.norm(pts, axis=1, keepdims=True)
    key = np.round(pts * 1e9).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    verts = pts[first]
    tris = inverse.reshape(-1)[np.array(tris)]
    p = verts[tris]
    # Outward orientation.
    normal = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    flip = np.einsum("md,md->m", normal, p.mean(1)) < 0
    tris[flip] = tris[flip][:, ::-1]
    p = verts[tris]
    mid = 0.5 * (p + np.roll(p, -1, axis=1))
    mid /= np.linalg.norm(mid, axis=-1, keepdims=True)
    for arr in (verts, tris, mid):
        arr.setflags(write=False)
    return verts, tris, mid


def _mapped(fmap, freq, name, remesh=None):
    v, t, m = _geodesic(freq)
    return Shape(fmap(v), t, fmap(m.reshape(-1, 3)).reshape(m.shape), name=name, remesh=remesh)


def _parametric(fmap, element_size_um, name):
    """The mapped geodesic mesh with edges of about ``element_size_um``, remeshable."""
    return _mapped(fmap, _frequency_for(fmap, element_size_um, name), name,
                   remesh=lambda h: _parametric(fmap, h, name))


def _frequency_for(fmap, element_size_um, name):
    """Geodesic frequency whose mapped mesh has a mean edge of about ``element_size_um``."""
    if element_size_um is None:
        raise InputError("element_size_um must be given")
    h = float(element_size_um)
    if not np.isfinite(h) or h <= 0:
        raise InputError("element_size_um must be a positive number")
    probe = _mapped(fmap, 6, name).element_size()
    freq = max(2, int(np.ceil(6 * probe / h)))
    if freq > 200:
        raise InputError(f"element_size_um={h} is far too small for this shape (frequency {freq} > 200)")
    return freq


def _centred(fmap, freq=24):
    """Wrap ``fmap`` so that the shape's volume centroid sits at the origin."""
    c = _mapped(fmap, freq, "probe").centroid()
    return lambda p: fmap(p) - c


# -- public shapes ---------------------------------------------------------------------
DEFAULT_ELEMENT_SIZE_UM = 0.8


def sphere(radius_um=1.0, *, element_size_um=None):
    """A sphere centred at the origin.

    Parameters
    ----------
    radius_um : float
        Radius (um).
    element_size_um : float, optional
        Target mean edge length (um); default radius / 4 (320 elements at radius 1
        is the coarsest default; see Notes).

    Returns
    -------
    Shape

    Notes
    -----
    The mesh is a geodesic icosahedron with quadratic elements whose vertices and edge
    midpoints lie on the sphere.
    """
    a = positive_number(radius_um, "radius_um")
    h = a / 4 if element_size_um is None else element_size_um
    fmap = lambda p: a * p  # noqa: E731
    return _parametric(fmap, h, "sphere")


def ellipsoid(semi_axes_um=(4.0, 2.0, 2.0), *, element_size_um=None):
    """An ellipsoid with semi-axes (a, b, c) along x, y, z (um), centred at the origin."""
    ax = np.asarray(semi_axes_um, float).reshape(-1)
    if ax.shape != (3,) or np.any(~np.isfinite(ax)) or np.any(ax <= 0):
        raise InputError("semi_axes_um must be three positive numbers")
    h = ax.min() / 4 if element_size_um is None else element_size_um
    fmap = lambda p: p * ax  # noqa: E731
    return _parametric(fmap, h, "ellipsoid")


def _disc_map(p, radius=_R0, thickness_scale=1.0):
    """Unit sphere -> Evans-Fung biconcave disc with its symmetry axis along x.

    A unit-sphere point (X, Y, Z) (axis X) maps to rho = R0 sqrt(Y^2 + Z^2) and
    x = (R0 / 2) X (c0 + c2 r^2 + c4 r^4) with r^2 = Y^2 + Z^2, which is the
    Evans-Fung profile because sqrt(1 - r^2) = |X| on the sphere.
    """
    r2 = p[:, 1] ** 2 + p[:, 2] ** 2
    x = 0.5 * radius * thickness_scale * p[:, 0] * (_C0 + _C2 * r2 + _C4 * r2 ** 2)
    return np.stack([x, radius * p[:, 1], radius * p[:, 2]], axis=1)


def biconcave(*, element_size_um=None):
    """The Evans-Fung biconcave disc of a resting red blood cell, axis along x.

    R0 = 3.91 um, c0 = 0.207161, c2 = 2.002558, c4 = -1.122762: volume 94.1 um^3,
    area 134.1 um^2 (see :data:`BICONCAVE_VOLUME_UM3`, :data:`BICONCAVE_AREA_UM2`).
    The disc faces the flow: its symmetry axis is x, its rim lies in the y-z plane.

    Parameters
    ----------
    element_size_um : float, optional
        Target mean edge length (um); default 0.8.
    """
    h = DEFAULT_ELEMENT_SIZE_UM if element_size_um is None else element_size_um
    return _parametric(_disc_map, h, "biconcave")


#: Volume and area of the Evans-Fung disc (um^3, um^2), by 1-D quadrature of its
#: profile (tests/test_bim_shapes.py recomputes them).
BICONCAVE_VOLUME_UM3 = 94.09107545369946
BICONCAVE_AREA_UM2 = 134.08970170988664


def _bend(q, curvature_radius, centre_y=0.0):
    """Wrap a disc (axis x, mid-surface x = 0) onto a sphere of radius ``curvature_radius``.

    The mid-surface point at distance rho from the bending centre goes to arc length
    rho on the sphere (an isometry of the mid-surface), the offset x along the sphere
    normal; the convex side faces +x and the rim trails towards -x.
    """
    rc = curvature_radius
    dy = q[:, 1] - centre_y
    dz = q[:, 2]
    rho = np.hypot(dy, dz)
    alpha = rho / rc
    cphi = np.where(rho > 0, dy / np.where(rho > 0, rho, 1), 1.0)
    sphi = np.where(rho > 0, dz / np.where(rho > 0, rho, 1), 0.0)
    r = rc + q[:, 0]
    return np.stack([-rc + r * np.cos(alpha), centre_y + r * np.sin(alpha) * cphi,
                     r * np.sin(alpha) * sphi], axis=1)


def _frozen_map(thick, scale, curvature_radius, squeeze, centre_y, tilt_rad):
    def fmap(p):
        q = _disc_map(p, thickness_scale=thick)
        q = _bend(q, curvature_radius, centre_y) * scale
        q[:, 1] *= squeeze
        q[:, 2] /= squeeze
        c, s = np.cos(tilt_rad), np.sin(tilt_rad)
        return np.stack([c * q[:, 0] - s * q[:, 1], s * q[:, 0] + c * q[:, 1], q[:, 2]], axis=1)
    return fmap


@functools.lru_cache(maxsize=64)
def _matched_map_params(curvature_radius, squeeze, centre_y, tilt_rad):
    """(thickness scale, uniform scale) giving the biconcave volume and area."""
    freq = 20

    def scaled(thick):
        m = _mapped(_frozen_map(thick, 1.0, curvature_radius, squeeze, centre_y, tilt_rad), freq, "probe")
        s = (BICONCAVE_VOLUME_UM3 / m.volume()) ** (1 / 3)
        return s, m.area() * s * s

    def excess(thick):
        return scaled(thick)[1] - BICONCAVE_AREA_UM2

    from scipy.optimize import brentq  # lazily: scipy.optimize is slow to import

    lo, hi = 0.5, 3.0
    if excess(lo) * excess(hi) > 0:
        raise InputError("these croissant/slipper parameters cannot keep the red-cell area and volume; "
                         "use a larger curvature radius or a squeeze nearer 1")
    thick = brentq(excess, lo, hi, xtol=1e-7)
    return thick, scaled(thick)[0]


def _frozen(name, element_size_um, curvature_radius, squeeze, centre_y, tilt_rad):
    rc = positive_number(curvature_radius, "curvature_radius_um")
    sq = positive_number(squeeze, "squeeze")
    thick, scale = _matched_map_params(rc, sq, float(centre_y), float(tilt_rad))
    fmap = _centred(_frozen_map(thick, scale, rc, sq, float(centre_y), float(tilt_rad)))
    h = DEFAULT_ELEMENT_SIZE_UM if element_size_um is None else element_size_um
    return _parametric(fmap, h, name)


def croissant(curvature_radius_um=2.6, squeeze=1.1, *, element_size_um=None):
    """A frozen croissant: the biconcave disc bent into a bowl, nose towards +x.

    Construction (all steps smooth maps of the unit sphere): the Evans-Fung disc with
    axis x and its thickness scaled by t; its mid-surface wrapped isometrically onto a
    sphere of radius ``curvature_radius_um`` (convex side to +x, rim trailing towards
    -x, the parachute/croissant of a cell in a capillary); stretched by ``squeeze``
    across the width (y) and shrunk by the same factor through the depth (z), as in
    the 12 x 10 um channel; scaled uniformly by s.  t and s are solved for so that the
    volume and area equal the biconcave disc's (94.1 um^3, 134.1 um^2).

    Parameters
    ----------
    curvature_radius_um : float
        Bending radius of the mid-surface (um); smaller is more cupped.
    squeeze : float
        y / z aspect factor (1 = axisymmetric parachute).
    element_size_um : float, optional
        Target mean edge length (um); default 0.8.
    """
    return _frozen("croissant", element_size_um, curvature_radius_um, squeeze, 0.0, 0.0)


def slipper(curvature_radius_um=3.0, offset_um=1.5, tilt_deg=20.0, *, element_size_um=None):
    """A frozen slipper: an asymmetrically bent, tilted biconcave disc, nose towards +x.

    As :func:`croissant` but the bending centre is moved by ``offset_um`` along +y (one
    lobe of the rim trails further back than the other) and the body is tilted by
    ``tilt_deg`` about z (front up towards +y), the non-axisymmetric shape of a cell
    flowing off the channel centre.  Volume and area equal the biconcave disc's.
    """
    return _frozen("slipper", element_size_um, curvature_radius_um, 1.0, offset_um,
                   np.deg2rad(float(tilt_deg)))


def mesh(vertices, triangles, *, element_size_um=None):
    """A user triangle mesh (flat elements), closed and consistently oriented.

    Parameters
    ----------
    vertices : (n, 3) array_like
        Vertex positions (um).
    triangles : (m, 3) array_like of int
        Vertex indices; the orientation is made outward if the mesh is inside out.
    element_size_um : float, optional
        If given, triangles are split 1 -> 4 until the mean edge is at most this.

    Returns
    -------
    Shape

    Raises
    ------
    InputError
        If the mesh is not closed (every edge shared by exactly two triangles).
    """
    s = Shape(vertices, triangles, name="mesh")
    t = s.triangles
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    if np.any(counts != 2):
        raise InputError("the mesh is not closed: every edge must belong to exactly two triangles")
    if s.volume() < 0:
        s = Shape(s.vertices, s.triangles[:, ::-1], name="mesh")
    if element_size_um is not None:
        h = positive_number(element_size_um, "element_size_um")
        while s.element_size() > h and len(s.triangles) < 200000:
            s = _split(s)
    return s


def _split(s):
    v, t = s.vertices, s.triangles
    edges = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    key = np.sort(edges, axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    mids = 0.5 * (v[uniq[:, 0]] + v[uniq[:, 1]])
    m = len(t)
    i01, i12, i20 = (len(v) + inv.reshape(3, m))
    a, b, c = t.T
    nt = np.concatenate([np.stack([a, i01, i20], 1), np.stack([i01, b, i12], 1),
                         np.stack([i20, i12, c], 1), np.stack([i01, i12, i20], 1)])
    return Shape(np.concatenate([v, mids]), nt, name=s.name)


