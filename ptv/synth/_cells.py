"""Cell bodies for synthetic scenes: implicit 3-D shapes of croissants and slippers.

Pure numerics.  A cell is described by a :class:`CellSpec` (shape, size, position,
tilt) and evaluated through an approximate signed distance ``sdf(points) -> (n,) um``
(negative inside).  The synthetic flow keeps every tracer in ``sdf > 0``, the renderer
projects the body along z into a thickness map, and the ground truth reads nose and
rear on the cell's own axis line from the same function, so the three always agree.

Coordinates (um): x along the channel (nose towards +x), y across the 12 um width,
z through the 10 um depth; the channel axis is y = z = 0.

Shapes (numbers for the default sizes, chosen to look like the cells of Yaya et al.
2021 in a 12 x 10 um channel, about 90-100 um^3):

* ``"croissant"``: a parachute-like cap, symmetric about y = 0 and z = 0, with a
  rounded nose (dome height 2.4 um), a concave rear (the membrane is 1.4 um thick on
  the axis and 2.2 um near the rim) and elliptical outline radii 4.5 um (y) x 3.8 um
  (z).  The rear surface on the axis is the bottom of the dimple.
* ``"slipper"``: an elongated, flattened, bent and front-heavy body (half-length
  4.6 um, half-thickness 1.65 um in y, 3.3 um in z), placed off the axis (y offset)
  and tilted in the x-y plane; no mirror symmetry about the channel axis.
"""

import dataclasses
import functools

import numpy as np

from ptv.errors import InputError

__all__ = ["CellSpec", "cell_sdf", "cell_flow_distance", "cell_axis_extent", "cell_bounds"]

_SHAPES = ("croissant", "slipper")


def _smooth_max(a, b, k):
    """max(a, b), rounded over a width k (>= max(a, b), so the body only grows)."""
    m = np.maximum(a, b)
    return m + k * np.log1p(np.exp(-np.abs(a - b) / k))


@dataclasses.dataclass(frozen=True)
class CellSpec:
    """One red blood cell of a synthetic scene.

    Parameters
    ----------
    shape : {"croissant", "slipper"}
        Body shape (see the module notes).
    x_um : float
        Axial position of the cell's reference point at t = 0, lab frame (um); the
        reference point is the origin of the shape's own coordinates (the rim plane of
        a croissant, the centre of a slipper).
    y_um, z_um : float
        Offset of the cell across the width and through the depth (um).
    tilt_deg : float
        Rotation of the body in the x-y plane (degrees, counter-clockwise seen with
        +x right and +y down the image rows).
    scale : float
        Isotropic size factor applied to the default dimensions.

    Notes
    -----
    Use :func:`cell_axis_extent` for nose and rear positions (on the line through
    the cell's reference point parallel to the channel axis).
    """

    shape: str = "croissant"
    x_um: float = 0.0
    y_um: float = 0.0
    z_um: float = 0.0
    tilt_deg: float = 0.0
    scale: float = 1.0

    def __post_init__(self):
        if self.shape not in _SHAPES:
            raise InputError(f"cell shape must be one of {_SHAPES}, not {self.shape!r}")
        for name in ("x_um", "y_um", "z_um", "tilt_deg", "scale"):
            value = getattr(self, name)
            if not np.isfinite(value):
                raise InputError(f"cell {name} must be finite, not {value!r}")
        if self.scale <= 0:
            raise InputError(f"cell scale must be positive, not {self.scale!r}")

    def moved(self, dx_um):
        """A copy shifted by ``dx_um`` along x."""
        return dataclasses.replace(self, x_um=self.x_um + dx_um)

    def to_dict(self):
        """Plain dict (for the sidecar)."""
        return dataclasses.asdict(self)


def _local(spec, points):
    p = np.asarray(points, dtype=float)
    dx = p[..., 0] - spec.x_um
    dy = p[..., 1] - spec.y_um
    dz = p[..., 2] - spec.z_um
    if spec.tilt_deg:
        c, s = np.cos(np.radians(spec.tilt_deg)), np.sin(np.radians(spec.tilt_deg))
        dx, dy = c * dx + s * dy, -s * dx + c * dy
    k = 1.0 / spec.scale
    dx, dy, dz = dx * k, dy * k, dz * k
    if spec.shape == "croissant":
        # The wider (y) lobes of a croissant trail behind: bend the body backwards by
        # _CROISSANT_BEND (y / ry)^2, so its outline seen along z is a crescent.
        dx = dx + _CROISSANT_BEND * (dy / _CROISSANT["ry"]) ** 2
    return dx, dy, dz


_CROISSANT = dict(ry=4.5, rz=3.8, dome=3.2, t_axis=1.5, t_rim=2.5)
_CROISSANT_BEND = 1.2  # um: how far the lobes at y = +-ry trail behind the axis
_CROISSANT_TAIL = -0.76  # rear-most x of the rim (local, um), from _croissant_sdf
_CROISSANT_RHO2_TAIL = 0.847  # rho^2 where the rear surface reaches furthest back


def _croissant_sdf(x, y, z):
    ry, rz, dome, t_axis, t_rim = (_CROISSANT[k] for k in ("ry", "rz", "dome", "t_axis", "t_rim"))
    rho2 = (y / ry) ** 2 + (z / rz) ** 2
    rho = np.sqrt(rho2)
    inside_r = np.clip(rho2, 0.0, 1.0)
    front = dome * (1.0 - inside_r)
    thick = (t_axis + (t_rim - t_axis) * inside_r) * np.sqrt(np.clip(1.0 - inside_r**2, 0.0, None))
    rear = front - thick
    # Distances along x divided by the slope factor, so they approximate the normal distance.
    slope = np.sqrt(1.0 + (2.0 * dome * rho / min(ry, rz)) ** 2)
    d_axial = _smooth_max((x - front) / slope, (rear - x) / slope, 0.1)
    d_radial = (rho - 1.0) * min(ry, rz)
    return _smooth_max(d_axial, d_radial, 0.1)


def _slipper_sdf(x, y, z):
    lx, ly, lz, bend, taper = 4.6, 1.65, 3.3, 0.06, 0.3
    half_y = ly * (1.0 + taper * np.clip(x / lx, -1.0, 1.0))
    yc = bend * x**2
    q = np.sqrt((x / lx) ** 2 + ((y - yc) / half_y) ** 2 + (z / lz) ** 2)
    # (q - 1) times the smallest semi-axis underestimates the distance: a safe margin.
    return (q - 1.0) * min(lx, ly * (1 - taper), lz)


def cell_sdf(spec, points_um):
    """Approximate signed distance to the cell surface (um), negative inside.

    Parameters
    ----------
    spec : CellSpec
        The cell, at its t = 0 position.
    points_um : (..., 3) array_like
        Points (x, y, z) in um, in the same frame as ``spec`` (shift ``spec`` with
        :meth:`CellSpec.moved` for a later time).

    Returns
    -------
    d : (...) ndarray
        Zero on the surface, negative inside; its magnitude approximates the
        Euclidean distance near the surface (within a factor of about 2).
    """
    mesh_sdf = getattr(spec, "sdf", None)  # a body given as a mesh (ptv.synth._mesh_cells)
    if mesh_sdf is not None:
        return mesh_sdf(points_um)
    x, y, z = _local(spec, points_um)
    fn = _croissant_sdf if spec.shape == "croissant" else _slipper_sdf
    return fn(x, y, z) * spec.scale


def cell_flow_distance(spec, points_um):
    """Distance (um, >= 0) that sets how strongly a cell disturbs the flow at a point.

    Zero inside the region the cell blocks.  For a croissant that is its body, with
    the rim extended to the walls as a slab (from the rear of the rim to the rim
    plane), so that the cell works like a piston that nearly plugs the channel: the
    fluid beside it moves with it and the disturbance decays with the axial distance.
    Its cup (the concave rear) stays open.  For a slipper it is the body itself
    (``max(sdf, 0)``): the wide gap beside an off-axis slipper carries flow.
    """
    if spec.shape != "croissant":
        return np.maximum(cell_sdf(spec, points_um), 0.0)
    x, y, z = _local(spec, points_um)
    front, rear = _blocked_surfaces(y, z)
    return np.maximum(np.maximum(x - front, rear - x), 0.0) * spec.scale


def _blocked_surfaces(y, z):
    """Front and rear x (local um) of a croissant's blocked region on the x-line through (y, z).

    The front is the dome inside the rim and the slab's front plane (x = 0) beyond it,
    joined by a smooth maximum (width 0.15 um) so that it has no kink at the rim: a
    kink there would make the flow's velocity jump.  The rear follows the cup down to
    its rear-most point (rho^2 = _CROISSANT_RHO2_TAIL, a minimum, so C^1) and is flat
    (the rear of the rim) beyond.
    """
    k = _CROISSANT
    rho2_raw = (y / k["ry"]) ** 2 + (z / k["rz"]) ** 2
    rho2 = np.minimum(rho2_raw, 1.0)
    front = _smooth_max(k["dome"] * (1.0 - rho2_raw), 0.0, 0.15)
    thick = (k["t_axis"] + (k["t_rim"] - k["t_axis"]) * rho2) * np.sqrt(np.clip(1.0 - rho2**2, 0.0, None))
    rear = np.where(rho2 < _CROISSANT_RHO2_TAIL, k["dome"] * (1.0 - rho2) - thick, _CROISSANT_TAIL)
    return front, np.minimum(rear, front)


def cell_flow_surfaces(spec, points_um):
    """Rear and front x (um) of the region a cell blocks, on the x-lines through the points.

    For a croissant, the surfaces of :func:`cell_flow_distance`'s blocked region (the
    rear follows the cup, then the rear of the rim); for a slipper, its bounding box.

    Returns
    -------
    rear, front : (...) ndarray
    """
    if spec.shape != "croissant":
        (x0, x1), _, _ = cell_bounds(spec)
        shape = np.shape(points_um)[:-1]
        return np.full(shape, x0), np.full(shape, x1)
    x, y, z = _local(spec, points_um)
    bend = (np.asarray(points_um, float)[..., 0] - spec.x_um) / spec.scale - x  # -(the bend), untilted cells
    front, rear = _blocked_surfaces(y, z)
    return spec.x_um + (rear + bend) * spec.scale, spec.x_um + (front + bend) * spec.scale


def cell_bounds(spec, *, margin_um=0.0):
    """Axis-aligned bounding box of the body: ((x0, x1), (y0, y1), (z0, z1)) in um.

    Sampled on a 0.2 um grid and widened by one grid step (so it always contains
    the body), plus ``margin_um``.
    """
    (x0, x1), (y0, y1), (z0, z1) = _bounds(spec)
    m = float(margin_um)
    return ((x0 - m, x1 + m), (y0 - m, y1 + m), (z0 - m, z1 + m))


@functools.lru_cache(maxsize=64)
def _bounds(spec):
    r = 6.0 * spec.scale
    g = np.linspace(-r, r, 61)
    X, Y, Z = np.meshgrid(g + spec.x_um, g + spec.y_um, g + spec.z_um, indexing="ij")
    inside = cell_sdf(spec, np.stack([X, Y, Z], -1)) < 0
    if not inside.any():  # pragma: no cover - the default shapes are never empty
        raise InputError("cell body is empty")
    step = g[1] - g[0]
    out = []
    for axis, centre in enumerate((spec.x_um, spec.y_um, spec.z_um)):
        other = tuple(a for a in range(3) if a != axis)
        hit = np.nonzero(inside.any(axis=other))[0]
        out.append((float(centre + g[hit[0]] - step), float(centre + g[hit[-1]] + step)))
    return tuple(out)


def cell_axis_extent(spec, *, y_um=None, z_um=None):
    """Rear and nose of the body on a line parallel to x (um, lab frame at t = 0).

    Parameters
    ----------
    spec : CellSpec
    y_um, z_um : float, optional
        The line; default the cell's own axis line (its y and z offset), which is the
        channel axis for a centred croissant.

    Returns
    -------
    rear, nose : float
        The rear-most and front-most x where the line is inside the body (um), found
        by sampling at 0.01 um and refining by bisection to 1e-6 um; the rear of a
        croissant is the bottom of its dimple. ``(nan, nan)`` if the line misses the
        body.  A cell drawn from a mesh (:class:`ptv.synth._mesh_cells.MeshCellSpec`):
        where the line crosses the mesh's curved elements, the surface its flow was
        solved for (not the signed distance's zero level, 0.02 um off it).
    """
    y = spec.y_um if y_um is None else float(y_um)
    z = spec.z_um if z_um is None else float(z_um)
    own = getattr(spec, "axis_extent", None)  # a mesh cell: on its curved elements (ptv.synth._mesh_cells)
    if own is not None:
        return own(y, z)
    xs = spec.x_um + np.arange(-7.0, 7.0, 0.01) * spec.scale
    pts = np.stack([xs, np.full_like(xs, y), np.full_like(xs, z)], -1)
    inside = cell_sdf(spec, pts) < 0
    if not inside.any():
        return float("nan"), float("nan")
    idx = np.nonzero(inside)[0]

    def refine(x_out, x_in):
        for _ in range(40):
            mid = 0.5 * (x_out + x_in)
            if cell_sdf(spec, np.array([mid, y, z])) < 0:
                x_in = mid
            else:
                x_out = mid
        return 0.5 * (x_out + x_in)

    i0, i1 = idx[0], idx[-1]
    rear = refine(xs[i0 - 1], xs[i0]) if i0 > 0 else xs[i0]
    nose = refine(xs[i1 + 1], xs[i1]) if i1 + 1 < len(xs) else xs[i1]
    return float(rear), float(nose)
