"""Cells of a synthetic scene drawn from a closed triangle mesh (a :mod:`ptv.bim` shape).

:class:`MeshCellSpec` is a :class:`~ptv.synth.CellSpec` whose body is a closed,
outward-oriented triangulated surface (for example a ``ptv.bim.croissant()``: its
vertices, triangles and edge midpoints) instead of ptv.synth's parametric croissant.
Everything in :mod:`ptv.synth` that reads a cell's body goes through
:func:`ptv.synth._cells.cell_sdf`, which hands a mesh cell to :meth:`MeshCellSpec.sdf`,
so the tracers' exclusion sees the body the boundary-integral flow was solved for.
The renderer's projected thickness and the ground truth's nose, rear and tail do not go
through the signed distance: they are read off the curved elements themselves
(:meth:`MeshCellSpec.thickness`, :meth:`MeshCellSpec.axis_extent`,
:meth:`MeshCellSpec.tail_on_row`), each element split into 16 flat triangles at points
of its quadratic map (``_SPLIT``): rays along z give the exact thickness of that
polyhedron at every sample of the sprite's grid, and a ray along x the nose and rear.
The split lies within 0.006 um of the curved surface (its nodes on it); the solver's
surface is the curved one.  Measured on ``ptv.bim.croissant()`` (h 0.8 um, 500
elements; ``tests/test_synth_mesh_edges.py``): the vertices' flat triangles (what
``Shape.axis_extent`` intersects) put the rear surface on the axis 0.094 um behind the
curved one and the nose 0.004 um; the signed distance below puts them 0.020 um behind
and 0.007 um ahead; the 64 slices the renderer summed through the depth quantized the
thickness in 0.16 um steps, so the summit of the thickness on the axis row (where the
dimple's hole closes) lay 0.03 um behind the rear surface and was flat for 0.14 um.

The signed distance is tabulated once per mesh on a 0.05 um grid around the body:
inside/outside by casting rays along the optical axis z through every (x, y) column
of the grid (each curved element split into four flat triangles at its edge
midpoints; a crossing is counted on the half-open triangle, so shared edges count
once), then the Euclidean distance transform of the inside and the outside
(:func:`scipy.ndimage.distance_transform_edt`), interpolated trilinearly.  The zero
level lies within half a grid step (0.025 um) of the surface, a ninth of the default
pixel (0.228 um); the magnitude is the distance to the nearest voxel of the other
side (so within 0.05 um of the Euclidean distance to the surface).
"""

import dataclasses
import hashlib

import numpy as np
from scipy.ndimage import distance_transform_edt, map_coordinates

from ptv.bim._shapes import ray_x_hits
from ptv.errors import InputError
from ptv.synth._cells import CellSpec

__all__ = ["MeshCellSpec", "mesh_cell", "curved_axis_extent", "curved_tail_on_row"]

_STEP_UM = 0.05  # grid of the tabulated signed distance
_SPLIT = 4  # the thickness and the axis truth: each curved element split into _SPLIT^2 flat triangles
_PAD_UM = 0.6  # grid margin around the body
_TABLES = {}  # mesh key -> (origin, step, sdf grid)


@dataclasses.dataclass(frozen=True)
class MeshCellSpec(CellSpec):
    """A cell whose body is a closed triangle mesh (local coordinates, um).

    Parameters
    ----------
    shape, x_um, y_um, z_um
        As :class:`CellSpec` (``shape`` is the class label used by the ground truth;
        the body is the mesh).  ``tilt_deg`` must be 0 and ``scale`` 1 (rotate or scale
        the mesh itself).
    mesh_key : str
        Digest of the mesh (set by :func:`mesh_cell`); two specs with the same key have
        the same body.
    mesh : tuple
        ``(vertices (n, 3), triangles (m, 3), midpoints (m, 3, 3) or None)`` in the
        cell's own coordinates (its reference point is the origin); not compared.
    source : str
        Where the mesh comes from (for the sidecar).
    """

    mesh_key: str = ""
    mesh: tuple = dataclasses.field(default=None, compare=False, hash=False, repr=False)
    source: str = "mesh"

    def __post_init__(self):
        super().__post_init__()
        if self.tilt_deg != 0.0 or self.scale != 1.0:
            raise InputError("a mesh cell has tilt_deg 0 and scale 1 (rotate or scale the mesh itself)")
        if self.mesh is None or not self.mesh_key:
            raise InputError("a MeshCellSpec needs its mesh: build it with mesh_cell()")

    def sdf(self, points_um):
        """Signed distance (um) to the mesh surface, negative inside (see the module notes)."""
        origin, step, grid = _table(self)
        p = np.asarray(points_um, dtype=float)
        q = (p - np.array([self.x_um, self.y_um, self.z_um]) - origin) / step
        shape = q.shape[:-1]
        q = q.reshape(-1, 3)
        n = np.array(grid.shape, float) - 1
        qc = np.clip(q, 0.0, n)
        d = map_coordinates(grid, qc.T, order=1, mode="nearest")
        # off the grid: the grid's boundary value (positive: the grid has a margin) plus
        # the distance to the grid, an upper bound of the distance to the body
        off = np.linalg.norm((q - qc) * step, axis=1)
        return (d + off).reshape(shape)

    def _triangles(self):
        """(k, 3, 3) flat triangles of the finely split curved elements, lab frame at t = 0."""
        return _fine_triangles(self) + np.array([self.x_um, self.y_um, self.z_um])

    def axis_extent(self, y_um, z_um):
        """Rear and nose (um, lab x) where the line through (y_um, z_um) parallel to x crosses
        the curved surface (its fine split); ``(nan, nan)`` if it misses."""
        return _extent(self._triangles(), float(y_um), float(z_um))

    def tail_on_row(self, y_um):
        """Rear-most x (um, lab) of the body's projection along z on the row y = ``y_um``
        (the rear end of the outline the image shows there); NaN if the row misses it."""
        return _tail(self._triangles(), float(y_um))

    def thickness(self, xs, ys, z_lo, z_hi):
        """Thickness (um) of the body within ``z_lo <= z <= z_hi`` along z, on the columns
        (xs[j], ys[i]) (lab um): (len(ys), len(xs)), exact for the fine split.

        Each triangle is rasterised onto the columns its projection covers (the
        half-open barycentric test of the signed distance's table, so a shared edge
        counts once); the closed surface's crossings of a column, ``+z`` where it leaves
        the body (a triangle facing +z) and ``-z`` where it enters, clipped to the slab,
        sum to the length of the column inside the body within the slab.
        """
        xs = np.asarray(xs, float)
        ys = np.asarray(ys, float)
        out = np.zeros((len(ys), len(xs)))
        if len(xs) < 2 or len(ys) < 2:
            raise InputError("thickness needs at least two columns along x and y")
        tri = self._triangles()
        x0, dx = xs[0], xs[1] - xs[0]
        y0, dy = ys[0], ys[1] - ys[0]
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        e1, e2 = b - a, c - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        lo = np.minimum(np.minimum(a[:, :2], b[:, :2]), c[:, :2])
        hi = np.maximum(np.maximum(a[:, :2], b[:, :2]), c[:, :2])
        i0 = np.maximum(np.ceil((lo[:, 0] - x0) / dx), 0).astype(int)
        i1 = np.minimum(np.floor((hi[:, 0] - x0) / dx), len(xs) - 1).astype(int)
        j0 = np.maximum(np.ceil((lo[:, 1] - y0) / dy), 0).astype(int)
        j1 = np.minimum(np.floor((hi[:, 1] - y0) / dy), len(ys) - 1).astype(int)
        for k in np.nonzero((np.abs(det) > 1e-14) & (i1 >= i0) & (j1 >= j0))[0]:
            px = xs[i0[k]:i1[k] + 1][None, :] - a[k, 0]
            py = ys[j0[k]:j1[k] + 1][:, None] - a[k, 1]
            u = (px * e2[k, 1] - py * e2[k, 0]) / det[k]
            v = (e1[k, 0] * py - e1[k, 1] * px) / det[k]
            hit = (u >= 0) & (v >= 0) & (u + v < 1)
            if not hit.any():
                continue
            z = np.clip(a[k, 2] + u * e1[k, 2] + v * e2[k, 2], z_lo, z_hi)
            # det > 0: the triangle faces +z (counter-clockwise seen from +z): leaving the body
            out[j0[k]:j1[k] + 1, i0[k]:i1[k] + 1] += np.where(hit, z if det[k] > 0 else -z, 0.0)
        return np.maximum(out, 0.0)

    def to_dict(self):
        """Plain dict (for the sidecar): position, class, the mesh's source and size."""
        return {"shape": self.shape, "x_um": self.x_um, "y_um": self.y_um, "z_um": self.z_um,
                "body": self.source, "mesh_triangles": int(len(self.mesh[1]))}


def mesh_cell(shape, *, kind="croissant", x_um=0.0, y_um=0.0, z_um=0.0, source=None):
    """A :class:`MeshCellSpec` from a :class:`ptv.bim.Shape` (its own coordinates).

    The shape's reference point (its origin) becomes the spec's position; the curved
    elements' edge midpoints are kept (the body is the four-way split of each element).
    """
    v = np.asarray(shape.vertices, float)
    t = np.asarray(shape.triangles, np.int64)
    m = None if getattr(shape, "midpoints", None) is None else np.asarray(shape.midpoints, float)
    h = hashlib.sha1()
    for a in (v, t, m):
        if a is not None:
            h.update(np.ascontiguousarray(a).tobytes())
    name = source or f"ptv.bim {getattr(shape, 'name', 'mesh')} mesh"
    return MeshCellSpec(kind, x_um=float(x_um), y_um=float(y_um), z_um=float(z_um), mesh_key=h.hexdigest(),
                        mesh=(v, t, m), source=name)


def _flat_triangles(mesh):
    """(k, 3, 3) flat triangles: each curved element split in four at its edge midpoints."""
    v, t, m = mesh
    p = v[t]
    if m is None:
        return p
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
    return np.concatenate([np.stack(s, 1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])


def _split_triangles(mesh, level):
    """(k, 3, 3) flat triangles: each element split into level^2 at points of its map.

    A curved element (midpoints given) is mapped through its quadratic shape functions
    (:func:`ptv.bim._shapes.tri6_shape`), a flat one linearly; level 2 gives the four
    triangles at the edge midpoints of :func:`_flat_triangles`.
    """
    from ptv.bim._shapes import tri6_shape

    v, t, m = mesh
    n = int(level)
    ij = [(i, j) for i in range(n + 1) for j in range(n + 1 - i)]
    index = {p: k for k, p in enumerate(ij)}
    uv = np.array(ij, float) / n
    if m is None:
        p = v[t]
        pts = (p[:, None, 0] * (1 - uv[:, 0] - uv[:, 1])[None, :, None] + p[:, None, 1] * uv[None, :, 0, None]
               + p[:, None, 2] * uv[None, :, 1, None])
    else:
        shp, _, _ = tri6_shape(uv[:, 0], uv[:, 1])  # (q, 6)
        pts = np.einsum("qk,mkd->mqd", shp, np.concatenate([v[t], m], axis=1))
    sub = []
    for i in range(n):
        for j in range(n - i):
            sub.append((index[(i, j)], index[(i + 1, j)], index[(i, j + 1)]))
            if i + j < n - 1:
                sub.append((index[(i + 1, j)], index[(i + 1, j + 1)], index[(i, j + 1)]))
    return pts[:, np.array(sub)].reshape(-1, 3, 3)


_FINE = {}  # mesh key -> the split triangles, the cell's own coordinates


def _fine_triangles(spec):
    if spec.mesh_key not in _FINE:
        if len(_FINE) >= 16:
            _FINE.pop(next(iter(_FINE)))
        _FINE[spec.mesh_key] = _split_triangles(spec.mesh, _SPLIT)
    return _FINE[spec.mesh_key]


def curved_axis_extent(shape, y_um=0.0, z_um=0.0):
    """(rear, front) x (um) where the line (y_um, z_um) parallel to x crosses a
    :class:`ptv.bim.Shape`'s curved elements, the surface its solver integrates over
    (``Shape.axis_extent`` intersects the vertices' flat triangles: on ptv.bim's default
    croissant 0.094 um behind the curved rear surface on the axis); NaNs if it misses."""
    return _extent(_split_triangles(_shape_mesh(shape), _SPLIT), float(y_um), float(z_um))


def curved_tail_on_row(shape, y_um=0.0):
    """Rear-most x (um) of a :class:`ptv.bim.Shape`'s projection along z on the row y = ``y_um``,
    on its curved elements (NaN if the row misses it)."""
    return _tail(_split_triangles(_shape_mesh(shape), _SPLIT), float(y_um))


def _shape_mesh(shape):
    v = np.asarray(shape.vertices, float)
    m = getattr(shape, "midpoints", None)
    return v, np.asarray(shape.triangles, np.int64), None if m is None else np.asarray(m, float)


def _extent(tri, y, z):
    t = ray_x_hits(tri, y, z)
    return (float(t.min()), float(t.max())) if t.size else (float("nan"), float("nan"))


def _tail(tri, y):
    a, b = tri, np.roll(tri, -1, axis=1)
    ya, yb = a[..., 1] - y, b[..., 1] - y
    cross = (ya <= 0) != (yb <= 0)
    if not cross.any():
        return float("nan")
    w = ya[cross] / (ya[cross] - yb[cross])
    return float((a[..., 0][cross] + w * (b[..., 0][cross] - a[..., 0][cross])).min())




def _table(spec):
    key = spec.mesh_key
    if key not in _TABLES:
        _TABLES[key] = _build_table(spec.mesh)
    return _TABLES[key]


def _build_table(mesh, step=_STEP_UM, pad=_PAD_UM):
    tri = _flat_triangles(mesh)
    lo = tri.reshape(-1, 3).min(0) - pad
    hi = tri.reshape(-1, 3).max(0) + pad
    n = np.ceil((hi - lo) / step).astype(int) + 1
    # an irrational offset keeps grid columns off the mesh's vertices and edges
    origin = lo - step * np.array([0.1234567, 0.2345678, 0.0])
    inside = _inside_grid(tri, origin, step, n)
    if not inside.any():
        raise InputError("the mesh encloses no volume on the 0.05 um grid")
    out = distance_transform_edt(~inside, sampling=step)
    inn = distance_transform_edt(inside, sampling=step)
    sdf = np.where(inside, -(inn - 0.5 * step), out - 0.5 * step)
    return origin, step, sdf


def _inside_grid(tri, origin, step, n):
    """(nx, ny, nz) bool: grid points inside the closed surface, by rays along +z.

    Every triangle is rasterised onto the (x, y) columns its projection covers; where a
    column pierces it (half-open barycentric test) the crossing at height z adds
    -sign(n_z) to the column from the first grid point above z on (entering through a
    surface facing -z, leaving through one facing +z): the running sum is 1 inside.
    """
    nx, ny, nz = (int(k) for k in n)
    count = np.zeros((nx, ny, nz + 1), np.int16)
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    e1, e2 = b - a, c - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]  # 2 x signed projected area (n_z sign)
    ok = np.abs(det) > 1e-14
    for k in np.nonzero(ok)[0]:
        x0, y0 = np.minimum(np.minimum(a[k, :2], b[k, :2]), c[k, :2])
        x1, y1 = np.maximum(np.maximum(a[k, :2], b[k, :2]), c[k, :2])
        i0, i1 = int(np.ceil((x0 - origin[0]) / step)), int(np.floor((x1 - origin[0]) / step))
        j0, j1 = int(np.ceil((y0 - origin[1]) / step)), int(np.floor((y1 - origin[1]) / step))
        if i1 < i0 or j1 < j0:
            continue
        I, J = np.meshgrid(np.arange(i0, i1 + 1), np.arange(j0, j1 + 1), indexing="ij")
        px = origin[0] + I * step - a[k, 0]
        py = origin[1] + J * step - a[k, 1]
        u = (px * e2[k, 1] - py * e2[k, 0]) / det[k]
        v = (e1[k, 0] * py - e1[k, 1] * px) / det[k]
        hit = (u >= 0) & (v >= 0) & (u + v < 1)
        if not hit.any():
            continue
        z = a[k, 2] + u[hit] * e1[k, 2] + v[hit] * e2[k, 2]
        kz = np.clip(np.ceil((z - origin[2]) / step).astype(int), 0, nz)
        np.add.at(count, (I[hit], J[hit], kz), -1 if det[k] < 0 else 1)
    # det > 0: the triangle faces +z (counter-clockwise seen from +z): leaving the body
    inside = -np.cumsum(count, axis=2)[..., :nz]
    return inside > 0
