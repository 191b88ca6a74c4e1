"""Results of the boundary-integral solver: :class:`Solution` (velocities, forces,
the flow anywhere, plane fields, tracers) and :class:`VelocityTable`; the boundary
element mesh of a scene (:class:`_Mesh`).

Moved from :mod:`ptv.bim._solver` (which re-exports these names); units there.
"""

import numpy as np

from ptv.errors import InputError

from . import _kernels as K

__all__ = ["Solution", "VelocityTable"]

#: rad/s per internal angular unit (mm/s per um).
RAD_S = 1e3
SELF_ORDER = 8


class _Mesh:
    """All boundary elements of a scene, concatenated: cells first, then the wall."""

    def __init__(self, cell_shapes, wall_nodes):
        kinds, nodes, owner = [], [], []
        self.cell_slices = []
        start = 0
        for c, s in enumerate(cell_shapes):
            nd = np.zeros((len(s.triangles), 9, 3))
            nd[:, :6] = s.nodes6()
            nodes.append(nd)
            kinds.append(np.zeros(len(nd), np.int64))
            owner.append(np.full(len(nd), c))
            self.cell_slices.append(slice(start, start + len(nd)))
            start += len(nd)
        if wall_nodes is not None and len(wall_nodes):
            nodes.append(wall_nodes)
            kinds.append(np.ones(len(wall_nodes), np.int64))
            owner.append(np.full(len(wall_nodes), -1))
        self.wall_slice = slice(start, start + (0 if wall_nodes is None else len(wall_nodes)))
        self.kind = np.ascontiguousarray(np.concatenate(kinds))
        self.nodes = np.ascontiguousarray(np.concatenate(nodes))
        self.surface = np.concatenate(owner)
        (self.cen, self.nrm, self.area, self.mom, self.nint, self.size) = K.element_moments(self.kind, self.nodes)
        self.gx, self.gw = K.gauss_legendre01(SELF_ORDER)

    def __len__(self):
        return len(self.kind)

    def args(self):
        return (self.kind, self.nodes, self.cen, self.size, self.area, self.gx, self.gw,
                K.NEAR, K.FAR, K.ETA, K.MAX_DEPTH)


class Solution:
    """Result of :func:`solve`.

    Attributes
    ----------
    scene : Scene
    cell_velocity_mm_s : (n, 3) ndarray
        Translational velocity of each cell (solved or prescribed).
    cell_angular_velocity_rad_s : (n, 3) ndarray
        Angular velocity about each cell's position.
    force_pN : (n, 3) ndarray
        Force the fluid exerts on each cell (about 0 for free cells).
    torque_pN_um : (n, 3) ndarray
        Torque the fluid exerts on each cell about its position.
    info : dict
        Unknowns, element counts, element sizes, window, timings (s).
    """

    def __init__(self, scene, mesh, density, U, W, F, T, info):
        self.scene, self._mesh, self._q = scene, mesh, density
        self.cell_velocity_mm_s, self.cell_angular_velocity_rad_s = U, W * RAD_S
        self.force_pN, self.torque_pN_um, self.info = F, T, info
        self._W = W

    def __repr__(self):
        return (f"Solution({len(self.scene.cells)} cells, {self.info['unknowns']} unknowns, "
                f"{self.info['time_total_s']:.2f} s)")

    def velocity(self, points_um):
        """Velocity (m, 3) mm/s in the lab frame at ``points_um`` (m, 3).

        Inside a cell the cell's rigid motion; outside the channel walls 0; beyond
        the ends of the wall window the undisturbed flow.
        """
        p = np.asarray(points_um, float)
        shape = p.shape
        p = np.ascontiguousarray(p.reshape(-1, 3))
        if shape[-1] != 3:
            raise InputError("points_um must have shape (..., 3)")
        m = self._mesh
        out = np.zeros_like(p)
        inside_cell = np.full(len(p), -1)
        for c, sl in enumerate(m.cell_slices):
            inside_cell[_inside(p, m.nodes[sl, :6])] = c
        fluid = inside_cell < 0
        if self.scene.channel is not None:
            fluid &= self.scene.channel.contains(p)
            # Beyond the closed wall window the disturbance is below the window
            # tolerance by construction: the undisturbed flow (the single layer of the
            # closed window means nothing outside it).
            lo, hi = self.info["window_um"]
            beyond = fluid & ((p[:, 0] < lo) | (p[:, 0] > hi))
            out[beyond] = self._background(p[beyond])
            fluid &= ~beyond
        if fluid.any() and not np.any(self._q):
            out[fluid] = self._background(p[fluid])
        elif fluid.any():
            pf = np.ascontiguousarray(p[fluid])
            u = np.empty_like(pf)
            K.apply(pf, np.full(len(pf), -1, np.int64), *m.args(), self._q, u)
            out[fluid] = self._background(pf) + u / (8 * np.pi * self.scene.viscosity_mpa_s)
        for c in range(len(m.cell_slices)):
            sel = inside_cell == c
            if sel.any():
                r = p[sel] - self.scene.cells[c].position_um
                out[sel] = self.cell_velocity_mm_s[c] + np.cross(self._W[c], r)
        return out.reshape(shape)

    def inside(self, points_um):
        """Which cell contains each point: (m,) int, the cell's index, -1 in the fluid.

        The test :meth:`velocity` and :meth:`field` make (where the rigid motion
        replaces the flow): the winding number of the cell's mesh as flat triangles
        through its element corners (a curved element bulges past them by about
        h^2 / 8R, 0.03 um for 0.8 um elements at a 2.6 um radius of curvature).
        ``points_um`` has shape (..., 3); the result has shape (...).
        """
        p = np.asarray(points_um, float)
        if p.shape[-1:] != (3,):
            raise InputError("points_um must have shape (..., 3)")
        q = np.ascontiguousarray(p.reshape(-1, 3))
        out = np.full(len(q), -1)
        for c, sl in enumerate(self._mesh.cell_slices):
            out[_inside(q, self._mesh.nodes[sl, :6])] = c
        return out.reshape(p.shape[:-1])

    def _background(self, p):
        return self.scene.background(p)

    def field(self, u_um, v_um, *, plane="xy", offset_um=0.0, frame="comoving", cell=0, zero_out_of_plane=False):
        """Velocity on a grid in a coordinate plane.

        Parameters
        ----------
        u_um, v_um : 1-D array_like
            Grid coordinates along the plane's two axes (for "xy": x then y) (um).
        plane : {"xy", "xz", "yz"}
            The plane; ``offset_um`` is its position along the third axis (0 = the
            channel's central plane).
        frame : {"comoving", "lab"}
            "comoving" subtracts the translational velocity of cell ``cell``.
        zero_out_of_plane : bool
            Set the velocity component normal to the plane to zero (as the paper does
            in the central plane, where symmetry makes it vanish up to numerical noise).

        Returns
        -------
        pandas.DataFrame
            Columns ``x_um, y_um, z_um, vx_mm_s, vy_mm_s, vz_mm_s`` and ``in_cell``
            (index of the cell containing the point, -1 in the fluid), one row per
            grid point, u varying fastest.
        """
        import pandas as pd

        axes = _plane_axes(plane)
        uu, vv = np.meshgrid(np.asarray(u_um, float), np.asarray(v_um, float))
        pts = np.zeros((uu.size, 3))
        pts[:, axes[0]] = uu.ravel()
        pts[:, axes[1]] = vv.ravel()
        pts[:, axes[2]] = offset_um
        vel = self.velocity(pts)
        vel = self._to_frame(vel, frame, cell)
        if zero_out_of_plane:
            vel[:, axes[2]] = 0.0
        inside = np.full(len(pts), -1)
        for c, sl in enumerate(self._mesh.cell_slices):
            inside[_inside(pts, self._mesh.nodes[sl, :6])] = c
        return pd.DataFrame({"x_um": pts[:, 0], "y_um": pts[:, 1], "z_um": pts[:, 2],
                             "vx_mm_s": vel[:, 0], "vy_mm_s": vel[:, 1], "vz_mm_s": vel[:, 2],
                             "in_cell": inside})

    def _to_frame(self, vel, frame, cell):
        if frame == "lab":
            return vel
        if frame != "comoving":
            raise InputError('frame must be "comoving" or "lab"')
        if not self.scene.cells:
            raise InputError("the co-moving frame needs a cell")
        if not 0 <= int(cell) < len(self.scene.cells):
            raise InputError(f"cell must be in 0..{len(self.scene.cells) - 1}")
        return vel - self.cell_velocity_mm_s[int(cell)]

    def tabulate(self, x_um, y_um, z_um, *, chunk=20000):
        """The lab-frame velocity on a rectilinear grid, for fast interpolated look-ups.

        Parameters
        ----------
        x_um, y_um, z_um : 1-D array_like
            Increasing grid coordinates (um) in the scene's frame (the cells at their
            positions); an axis of one value makes a plane table (e.g. ``z_um=[0]``
            for the central plane).
        chunk : int
            Grid points evaluated per call of :meth:`velocity` (memory bound).

        Returns
        -------
        VelocityTable
            ``table(points)`` interpolates the lab-frame velocity (mm/s) trilinearly
            (exact :meth:`velocity` off the grid); pass it to :meth:`trace`
            (``table=``) or as a ``ptv.synth.FrozenFlow`` snapshot.
        """
        axes = [np.asarray(a, float).reshape(-1) for a in (x_um, y_um, z_um)]
        for name, a in zip("xyz", axes):
            if a.size == 0 or not np.all(np.isfinite(a)) or np.any(np.diff(a) <= 0):
                raise InputError(f"{name}_um must be finite, increasing grid coordinates")
        grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)
        vals = np.empty_like(grid)
        step = max(1, int(chunk))
        for i in range(0, len(grid), step):
            vals[i:i + step] = self.velocity(grid[i:i + step])
        return VelocityTable(self, axes, vals.reshape(*(len(a) for a in axes), 3))

    def trace(self, seeds_um, duration_s, *, frame="comoving", cell=0, backward=False, n_samples=200,
              zero_out_of_plane=None, rtol=1e-6, atol_um=1e-4, table=None):
        """Virtual tracers advected by the (frozen, steady) flow.

        Parameters
        ----------
        seeds_um : (m, 3) array_like
            Start positions (um), in the frame's coordinates at t = 0 (which coincide
            with the lab coordinates of the scene).
        duration_s : float
            Integration time (s).
        frame : {"comoving", "lab"}
            "comoving": the scene's coordinates, in which cell ``cell`` stays in place
            while the fluid moves with u - U_cell (the paper's frame; only the
            translation is removed, a rotating free cell's spin is not).  "lab": the cell
            configuration translates rigidly with U_cell (an approximation when the
            cells move at different speeds).
        backward : bool
            Integrate backwards in time (t_s runs from 0 to -duration_s).
        n_samples : int
            Output times per tracer, evenly spaced.
        zero_out_of_plane : {None, "x", "y", "z"}
            Zero that velocity component (keeps tracers in their plane, as streamlines
            in the paper's central plane).
        table : VelocityTable, optional
            Interpolate the velocity in this table (:meth:`tabulate`) instead of
            evaluating the single layer at every step: much faster, with the table's
            interpolation error (docs/bim.md); points off the table are evaluated
            exactly.

        Returns
        -------
        pandas.DataFrame
            Columns ``seed, t_s, x_um, y_um, z_um``; a tracer leaving the channel
            stops there (its later rows are dropped).
        """
        import pandas as pd
        from scipy.integrate import solve_ivp

        seeds = np.asarray(seeds_um, float).reshape(-1, 3).copy()
        duration = float(duration_s)
        if not np.isfinite(duration) or duration <= 0:
            raise InputError("duration_s must be positive")
        if frame not in ("comoving", "lab"):
            raise InputError('frame must be "comoving" or "lab"')
        zi = {None: None, "x": 0, "y": 1, "z": 2}
        if zero_out_of_plane not in zi:
            raise InputError('zero_out_of_plane must be None, "x", "y" or "z"')
        ucell = self._to_frame(np.zeros((1, 3)), "comoving", cell)[0] * -1 if self.scene.cells else np.zeros(3)
        m = len(seeds)
        sign = -1.0 if backward else 1.0
        if table is not None and not (isinstance(table, VelocityTable) and table.solution is self):
            raise InputError("table must be a VelocityTable made by this solution's tabulate()")
        field = self.velocity if table is None else table

        def rhs(t, y):
            p = y.reshape(m, 3)
            if frame == "comoving":
                v = field(p) - ucell
            else:
                v = field(p - ucell * 1e3 * (sign * t))  # cells at x_c + U t
            if zi[zero_out_of_plane] is not None:
                v[:, zi[zero_out_of_plane]] = 0.0
            return sign * 1e3 * v.ravel()  # mm/s -> um/s

        t_eval = np.linspace(0.0, duration, int(n_samples))
        sol = solve_ivp(rhs, (0.0, duration), seeds.ravel(), t_eval=t_eval, rtol=rtol, atol=atol_um)
        y = sol.y.reshape(m, 3, -1)
        tt = sol.t
        rows = []
        for k in range(m):
            p = y[k].T
            keep = np.ones(len(tt), bool)
            if self.scene.channel is not None:
                pl = p if frame == "comoving" else p - ucell * 1e3 * tt[:, None]
                bad = ~self.scene.channel.contains(pl)
                if bad.any():
                    keep[np.argmax(bad):] = False
            rows.append(pd.DataFrame({"seed": k, "t_s": sign * tt[keep], "x_um": p[keep, 0],
                                      "y_um": p[keep, 1], "z_um": p[keep, 2]}))
        return pd.concat(rows, ignore_index=True)


class VelocityTable:
    """A Solution's lab-frame velocity tabulated on a rectilinear grid (see
    :meth:`Solution.tabulate`); calling it interpolates.

    Trilinear interpolation (scipy ``RegularGridInterpolator``): the velocity is
    continuous everywhere (rigid motion inside cells, no slip on their surfaces and on
    the walls), so the error is O(h^2) in the grid spacing h, larger only within
    about h of a surface, where the velocity gradient jumps.  Points off the grid,
    or off the plane of a plane table, are evaluated exactly by the solution.

    Attributes
    ----------
    solution : Solution
    axes : tuple of three 1-D ndarrays
        Grid coordinates x, y, z (um).
    values : (nx, ny, nz, 3) ndarray
        Lab-frame velocity (mm/s) at the grid points.
    """

    def __init__(self, solution, axes, values):
        from scipy.interpolate import RegularGridInterpolator

        self.solution = solution
        self.axes = tuple(axes)
        self.values = values
        self._dims = [k for k, a in enumerate(axes) if len(a) > 1]
        if self._dims:
            sub = values.reshape(*(len(axes[k]) for k in self._dims), 3)
            self._interp = RegularGridInterpolator([axes[k] for k in self._dims], sub, method="linear")
        self.lo = np.array([a[0] for a in axes])
        self.hi = np.array([a[-1] for a in axes])

    def __repr__(self):
        return f"VelocityTable({' x '.join(str(len(a)) for a in self.axes)} points)"

    def __call__(self, points_um):
        """Velocity (m, 3) mm/s in the lab frame at ``points_um`` (m, 3)."""
        p = np.asarray(points_um, float).reshape(-1, 3)
        flat = [k for k in range(3) if k not in self._dims]
        on = np.all((p >= self.lo - 1e-12) & (p <= self.hi + 1e-12), axis=1)
        for k in flat:  # a plane table: only points in its plane
            on &= np.abs(p[:, k] - self.axes[k][0]) <= 1e-9
        out = np.empty_like(p)
        if on.any():
            if self._dims:
                q = np.clip(p[on][:, self._dims], self.lo[self._dims], self.hi[self._dims])
                out[on] = self._interp(q)
            else:
                out[on] = self.values.reshape(3)
        if (~on).any():
            out[~on] = self.solution.velocity(p[~on])
        return out

    velocity = __call__


def _plane_axes(plane):
    table = {"xy": (0, 1, 2), "xz": (0, 2, 1), "yz": (1, 2, 0)}
    if plane not in table:
        raise InputError('plane must be "xy", "xz" or "yz"')
    return table[plane]


def _inside(points, nodes6):
    """Boolean (m,): points inside the closed flat-triangle hull of the elements (winding number)."""
    tri = nodes6[:, :3]
    lo = tri.reshape(-1, 3).min(0)
    hi = tri.reshape(-1, 3).max(0)
    cand = np.all((points >= lo) & (points <= hi), axis=1)
    res = np.zeros(len(points), bool)
    idx = np.nonzero(cand)[0]
    for chunk in np.array_split(idx, max(1, len(idx) // 256 + 1)):
        if len(chunk) == 0:
            continue
        a = tri[None, :, 0] - points[chunk, None]
        b = tri[None, :, 1] - points[chunk, None]
        c = tri[None, :, 2] - points[chunk, None]
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        det = np.einsum("pmi,pmi->pm", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pmi,pmi->pm", a, b) * lc + np.einsum("pmi,pmi->pm", b, c) * la
               + np.einsum("pmi,pmi->pm", c, a) * lb)
        w = 2 * np.arctan2(det, den).sum(axis=1)
        res[chunk] = w > 2 * np.pi  # total solid angle 4 pi inside, 0 outside
    return res
