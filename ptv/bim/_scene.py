"""Scenes of the boundary-integral solver: :class:`Cell` (a shape at a position,
free, prescribed or elastic) and :class:`Scene` (cells, channel, background flow).

Moved from :mod:`ptv.bim._solver` (which re-exports these names); units there.
"""

import numpy as np

from ptv.errors import InputError

from ._channel import Channel
from ._shapes import Shape

__all__ = ["Cell", "Scene", "ResolutionWarning"]


class ResolutionWarning(UserWarning):
    """The mesh is too coarse for a geometric feature (a gap between surfaces)."""


class Cell:
    """A rigid (frozen) cell in a scene.

    Parameters
    ----------
    shape : Shape
        Surface in the cell's own frame (um), e.g. :func:`ptv.bim.croissant`.
    position_um : (3,) array_like
        Translation applied to the shape's vertices; also the reference point for
        the torque and the angular velocity.
    velocity_mm_s : (3,) array_like or None
        Prescribed translational velocity (mm/s); None makes the cell force- and
        torque-free, its translation and rotation being solved for.
    angular_velocity_rad_s : (3,) array_like, optional
        Prescribed angular velocity (rad/s) about ``position_um``; only with a
        prescribed velocity (default zero rotation).
    membrane : Membrane, optional
        Makes the cell elastic (:func:`ptv.bim.settle` deforms it); None: rigid.
        :func:`solve` treats every cell as frozen.
    reference_shape : Shape, optional
        The membrane's stress-free state (same triangles as ``shape``), in the
        cell's own frame; None: ``shape`` itself.  Settled cells carry it.
    """

    def __init__(self, shape, position_um=(0.0, 0.0, 0.0), velocity_mm_s=None, membrane=None, *,
                 angular_velocity_rad_s=None, reference_shape=None):
        if not isinstance(shape, Shape):
            raise InputError("Cell needs a ptv.bim shape (sphere(), croissant(), mesh(...), ...)")
        from ._membrane import Membrane, topology

        if membrane is not None and not isinstance(membrane, Membrane):
            raise InputError("membrane must be a ptv.bim.Membrane or None")
        if membrane is not None:
            topology(shape.triangles, len(shape.vertices))  # closed and consistently oriented
            if shape.volume() <= 0:
                raise InputError("a membrane needs a shape with outward normals (its volume is negative)")
        if membrane is not None and velocity_mm_s is not None:
            raise InputError("an elastic cell is free: its velocity cannot be prescribed")
        if reference_shape is not None:
            if not isinstance(reference_shape, Shape) or reference_shape.triangles.shape != shape.triangles.shape \
                    or not np.array_equal(reference_shape.triangles, shape.triangles):
                raise InputError("reference_shape must be a Shape with the same triangles as shape")
        self.membrane = membrane
        self.reference_shape = reference_shape
        self.shape = shape
        self.position_um = _vec3(position_um, "position_um")
        self.velocity_mm_s = None if velocity_mm_s is None else _vec3(velocity_mm_s, "velocity_mm_s")
        if angular_velocity_rad_s is not None and velocity_mm_s is None:
            raise InputError("an angular velocity can only be prescribed together with velocity_mm_s")
        self.angular_velocity_rad_s = (np.zeros(3) if angular_velocity_rad_s is None
                                       else _vec3(angular_velocity_rad_s, "angular_velocity_rad_s"))

    @property
    def free(self):
        return self.velocity_mm_s is None

    @property
    def elastic(self):
        return self.membrane is not None

    def at(self, position_um):
        """A copy of this cell whose volume centroid is at ``position_um`` (um); shape,
        stress-free state, membrane and prescribed motion kept."""
        p = _vec3(position_um, "position_um")
        c = Cell.__new__(Cell)
        c.__dict__.update(self.__dict__)
        c.position_um = p - self.shape.centroid()
        return c

    def __repr__(self):
        v = "free" if self.free else f"velocity_mm_s={self.velocity_mm_s.tolist()}"
        m = "" if self.membrane is None else f", {self.membrane!r}"
        return f"Cell({self.shape.name}, position_um={self.position_um.tolist()}, {v}{m})"


class Scene:
    """Cells in a channel (or in unbounded fluid) with a background flow.

    Parameters
    ----------
    cells : sequence of Cell
    channel : Channel or None
        None: unbounded fluid, no walls are modelled.
    mean_velocity_mm_s : float
        Mean velocity of the undisturbed Poiseuille flow (mm/s); without a channel a
        uniform stream along +x of this speed.
    viscosity_mpa_s : float
        Fluid viscosity (mPa s); 1.2 is blood plasma.
    shear_rate_1_s : float
        Without a channel only: a simple shear u_x = shear_rate y added to the stream
        (1/s; the capsule benchmarks).  Vorticity along -z.
    """

    def __init__(self, cells, channel=None, mean_velocity_mm_s=0.0, viscosity_mpa_s=1.2, *, shear_rate_1_s=0.0):
        if isinstance(cells, Cell):
            cells = [cells]
        cells = list(cells)
        if not all(isinstance(c, Cell) for c in cells):
            raise InputError("Scene cells must be ptv.bim.Cell objects")
        if channel is not None and not isinstance(channel, Channel):
            raise InputError("channel must be a ptv.bim.Channel or None")
        if not cells and channel is None:
            raise InputError("a scene needs at least one cell or a channel")
        self.cells = cells
        self.channel = channel
        self.mean_velocity_mm_s = float(mean_velocity_mm_s)
        mu = float(viscosity_mpa_s)
        if not np.isfinite(mu) or mu <= 0:
            raise InputError("viscosity_mpa_s must be positive")
        self.viscosity_mpa_s = mu
        if not np.isfinite(self.mean_velocity_mm_s):
            raise InputError("mean_velocity_mm_s must be finite")
        self.shear_rate_1_s = float(shear_rate_1_s)
        if not np.isfinite(self.shear_rate_1_s):
            raise InputError("shear_rate_1_s must be finite")
        if self.shear_rate_1_s and channel is not None:
            raise InputError("a background shear flow needs channel=None (it does not satisfy no-slip walls)")

    def background(self, points_um):
        """Undisturbed velocity (m, 3) mm/s."""
        p = np.asarray(points_um, float).reshape(-1, 3)
        if self.channel is None:
            u = np.zeros_like(p)
            u[:, 0] = self.mean_velocity_mm_s + 1e-3 * self.shear_rate_1_s * p[:, 1]
            return u
        return self.channel.background(p, self.mean_velocity_mm_s)



def _vec3(v, name):
    try:
        a = np.asarray(v, dtype=float).reshape(3)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be three numbers") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite")
    return a.copy()
