"""A boundary-integral Stokes flow for synthetic scenes: :class:`BimFlow`.

The cells (:class:`~ptv.synth._mesh_cells.MeshCellSpec`, drawn from the very mesh the
flow is solved for) are placed in the rectangular duct as free cells of a
:class:`ptv.bim.Scene` at a mean flow of 1 mm/s; Stokes flow is linear in the mean
flow, so the solution is scaled by ``v_rbc / U_trailing`` to give the trailing (or only)
cell the requested speed.  The field is tabulated once (:meth:`ptv.bim.Solution.tabulate`
on a rectilinear grid around the cells, refined near the central plane where the
in-focus tracers are) and carried along with the cells as a :class:`FrozenFlow`:
``u(x, t) = table(x - v t e_x)``.  Beyond the table (``margin_um`` up- and downstream of
the cells) the undisturbed duct flow; the relative jump there is
``describe()["table_edge_jump_rel"]``.

A scene symmetric about the planes y = 0 and z = 0 (cells on the axis, meshes
symmetric) is tabulated in one quadrant and mirrored, with v_y = 0 on y = 0 and
v_z = 0 on z = 0 exactly, so tracers in the central plane stay there.

Where it is not the experiment: the cells are frozen (rigid, the snapshot's
configuration moves at one speed; two free cells of a pair move at speeds
``describe()["speed_difference_rel"]`` apart, which a frozen pair ignores).
"""

import numpy as np

from ptv.errors import InputError
from ptv.synth._flow import FrozenFlow

__all__ = ["BimFlow"]

_UM_PER_MM = 1000.0


def _axis(lo, hi, step, *, outer_lo=None, outer_hi=None, growth=1.35):
    """Increasing grid coordinates: ``step`` on [lo, hi], growing geometrically beyond to the outer ends."""
    n = max(int(np.ceil((hi - lo) / step)), 1)
    core = np.linspace(lo, hi, n + 1)
    left, right = [], []
    if outer_lo is not None:
        x, h = lo, step
        while x > outer_lo + 1e-9:
            h *= growth
            x = max(x - h, outer_lo)
            left.append(x)
    if outer_hi is not None:
        x, h = hi, step
        while x < outer_hi - 1e-9:
            h *= growth
            x = min(x + h, outer_hi)
            right.append(x)
    return np.concatenate([left[::-1], core, right])


def _symmetric(vertices, axis):
    """True if the vertex set is its own mirror image across the plane ``axis`` = 0."""
    from scipy.spatial import cKDTree

    v = np.asarray(vertices, float)
    m = v.copy()
    m[:, axis] *= -1
    d, _ = cKDTree(v).query(m)
    return bool(d.max() < 1e-6)


class BimFlow(FrozenFlow):
    """The boundary-integral flow around frozen cells, tabulated and carried with them.

    Parameters
    ----------
    shapes : sequence of ptv.bim.Shape
        Each cell's body in its own coordinates (the meshes the cells are drawn from).
    positions_um : sequence of (3,)
        Lab positions of the cells at t = 0 (their reference points).
    v_rbc_mm_s : float
        Speed of the cells (mm/s): the flow is scaled so that the trailing cell moves at it.
    width_um, depth_um : float
        The duct (um).
    viscosity_mpa_s : float
    table_step_um : float
        Grid step of the table in x (around the cells) and y (um).
    table_step_z_um : (float, float)
        Grid step through the depth within ``fine_z_um`` of the central plane, and beyond.
    fine_z_um : float
    margin_um : float
        The table reaches this far up- and downstream of the cells (um).
    trapped_tracers : int
        Pair scenes: tracers to seed in the central plane on closed orbits (in the gap,
        clear of the cells' projected outlines by ``clearance_um``).
    clearance_um : float
    """

    def __init__(self, shapes, positions_um, v_rbc_mm_s, *, width_um=12.0, depth_um=10.0, viscosity_mpa_s=1.2,
                 table_step_um=0.25, table_step_z_um=(0.25, 0.6), fine_z_um=1.5, margin_um=20.0,
                 trapped_tracers=0, clearance_um=0.5):
        from ptv import bim

        v = float(v_rbc_mm_s)
        if not (np.isfinite(v) and v > 0):
            raise InputError(f"v_rbc_mm_s must be positive, not {v_rbc_mm_s!r}")
        pos = np.asarray(positions_um, float).reshape(-1, 3)
        if len(pos) != len(shapes) or not len(shapes):
            raise InputError("BimFlow needs one position per shape, and at least one cell")
        order = np.argsort(pos[:, 0])  # trailing (upstream) first
        self.shapes = [shapes[i] for i in order]
        self.positions_um = pos[order]
        self.a, self.b = 0.5 * float(width_um), 0.5 * float(depth_um)
        channel = bim.Channel.rectangular(width_um=float(width_um), depth_um=float(depth_um))
        cells = [bim.Cell(s, position_um=tuple(p)) for s, p in zip(self.shapes, self.positions_um)]
        self.scene = bim.Scene(cells, channel=channel, mean_velocity_mm_s=1.0, viscosity_mpa_s=viscosity_mpa_s)
        self.solution = sol = bim.solve(self.scene)
        U = np.asarray(sol.cell_velocity_mm_s, float)
        if not U[0, 0] > 0:
            raise InputError("the solved cell does not move downstream")
        self.scale = v / float(U[0, 0])  # the mean flow (mm/s) that gives the trailing cell v_rbc
        super().__init__(self._snapshot, v)
        self.cell_velocity_mm_s = U * self.scale
        # the table: the cells with 3 um around at table_step_um, coarser out to the margin
        lo = min(float((s.extent()[0] + p)[0]) for s, p in zip(self.shapes, self.positions_um))
        hi = max(float((s.extent()[1] + p)[0]) for s, p in zip(self.shapes, self.positions_um))
        xs = _axis(lo - 3.0, hi + 3.0, table_step_um, outer_lo=lo - margin_um, outer_hi=hi + margin_um)
        self.symmetric = bool(np.allclose(self.positions_um[:, 1:], 0.0)
                              and all(_symmetric(s.vertices, 1) and _symmetric(s.vertices, 2) for s in self.shapes))
        ys = _axis(0.0, self.a, table_step_um)
        fz = min(float(fine_z_um), self.b)
        zs = np.concatenate([_axis(0.0, fz, table_step_z_um[0]),
                             _axis(fz, self.b, table_step_z_um[1])[1:]]) if fz < self.b else \
            _axis(0.0, self.b, table_step_z_um[0])
        if not self.symmetric:
            ys = np.concatenate([-ys[:0:-1], ys])
            zs = np.concatenate([-zs[:0:-1], zs])
        raw = sol.tabulate(xs, ys, zs)
        vals = raw.values
        if self.symmetric:  # mirror the quadrant: v_y odd in y, v_z odd in z
            vals = vals.copy()
            vals[:, 0, :, 1] = 0.0
            vals[:, :, 0, 2] = 0.0
            my = vals[:, :0:-1].copy()
            my[..., 1] *= -1
            vals = np.concatenate([my, vals], axis=1)
            mz = vals[:, :, :0:-1].copy()
            mz[..., 2] *= -1
            vals = np.concatenate([mz, vals], axis=2)
            ys = np.concatenate([-ys[:0:-1], ys])
            zs = np.concatenate([-zs[:0:-1], zs])
        self.table = bim.VelocityTable(sol, (xs, ys, zs), vals)
        self.x_range = (float(xs[0]), float(xs[-1]))
        self.tabulate_time_s = None
        edge = np.array([[xs[0], 0.0, 0.0], [xs[-1], 0.0, 0.0]])
        jump = np.abs(self.table(edge)[:, 0] - self.scene.background(edge)[:, 0])
        self.edge_jump_rel = float(jump.max() * self.scale / v)
        self.seeds_um = np.zeros((0, 3))
        self.orbit_periods_s = []
        if trapped_tracers and len(self.shapes) >= 2:
            self.seeds_um, self.orbit_periods_s = self._trapped_seeds(int(trapped_tracers), float(clearance_um))

    # -- the flow ----------------------------------------------------------------------
    def _snapshot(self, p):
        """Lab velocity (n, 3) mm/s with the cells at their t = 0 positions (scaled)."""
        out = np.zeros_like(p)
        on = (p[:, 0] >= self.x_range[0]) & (p[:, 0] <= self.x_range[1])
        inside = (np.abs(p[:, 1]) <= self.a) & (np.abs(p[:, 2]) <= self.b)
        tab = on & inside
        if tab.any():
            out[tab] = self.table(p[tab])
        far = ~on & inside
        if far.any():
            out[far] = self.scene.background(p[far])
        return out * self.scale

    def velocity_comoving(self, points_cm):
        """Velocity (n, 3) mm/s relative to the cells at co-moving points (um; cells at t = 0)."""
        p = np.asarray(points_cm, float).reshape(-1, 3)
        u = self._snapshot(p)
        u[:, 0] -= self.v
        return u

    # -- trapped tracers ---------------------------------------------------------------
    def _trapped_seeds(self, n, clearance, n_steps=400):
        """n seeds in the central plane on closed orbits in the first gap, and their periods (s)."""
        from ptv.analysis import orbit_periods
        from ptv.synth._flow import follow_comoving

        trail, lead = self.shapes[0], self.shapes[1]
        nose = trail.axis_extent()[1] + self.positions_um[0, 0]
        rear = lead.axis_extent()[0] + self.positions_um[1, 0]
        gap = rear - nose
        mid = 0.5 * (nose + rear)
        xs = mid + np.linspace(-0.3, 0.3, 3) * gap
        ys = np.linspace(1.0, self.a - 1.5, 6)
        X, Y = np.meshgrid(xs, ys)
        cand = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
        cand = np.concatenate([cand, cand * [1, -1, 1]])
        # a loop of the gap is about 2 (gap + 6 um) long at a few tenths of v_rbc
        dur = 2.0 * 2.0 * (gap + 6.0) / (0.2 * self.v * _UM_PER_MM)
        path = follow_comoving(self, cand, dur / n_steps, n_steps)  # (n_steps + 1, m, 3)
        t = np.arange(n_steps + 1) * dur / n_steps
        import pandas as pd

        tr = pd.DataFrame({"particle": np.repeat(np.arange(len(cand))[None], n_steps + 1, 0).ravel(),
                           "t_s": np.repeat(t, len(cand)), "x_um": path[..., 0].ravel(),
                           "y_um": path[..., 1].ravel()})
        fits = orbit_periods(tr, x="x_um", y="y_um", t="t_s", id="particle", min_fraction=0.9)
        ok = fits[fits["success"]].set_index("particle")
        keep, periods = [], []
        zs = np.linspace(-self.b, self.b, 41)
        for k in ok.index:
            pk = path[:, k]
            if np.any(np.abs(pk[:, 1]) > self.a - clearance - 0.5) or np.any(pk[:, 0] < nose) or np.any(pk[:, 0] > rear):
                continue
            q = np.repeat(pk[:, None, :], len(zs), 1)
            q[..., 2] = zs[None, :]
            d = np.min([s_sdf(q) for s_sdf in self._cell_sdfs()], axis=0).min(axis=1)
            if d.min() < clearance:
                continue
            keep.append(k)
            periods.append(float(ok.at[k, "period_s"]))
        if len(keep) < n:
            raise InputError(f"could not seed {n} trapped tracers in the gap of the bim flow "
                             f"({len(keep)} closed orbits clear of the cells found)")
        pick = np.linspace(0, len(keep) - 1, n).round().astype(int)
        return cand[np.array(keep)[pick]], [periods[i] for i in pick]

    def _cell_sdfs(self):
        from ptv.synth._mesh_cells import mesh_cell

        out = []
        for s, p in zip(self.shapes, self.positions_um):
            c = mesh_cell(s, x_um=p[0], y_um=p[1], z_um=p[2])
            out.append(c.sdf)
        return out

    def describe(self):
        """What the sidecar records about the flow (TOML-able)."""
        U = self.cell_velocity_mm_s
        d = {"kind": "ptv.bim boundary-integral Stokes flow around frozen free cells, tabulated",
             "mean_velocity_mm_s": float(self.scale),
             "cell_velocity_mm_s": [float(u) for u in U[:, 0]],
             "element_size_um": float(self.solution.info["element_size_um"]),
             "unknowns": int(self.solution.info["unknowns"]),
             "table_points": int(np.prod([len(a) for a in self.table.axes])),
             "table_x_um": list(self.x_range), "table_edge_jump_rel": self.edge_jump_rel,
             "symmetric_table": self.symmetric}
        if len(U) > 1:
            d["speed_difference_rel"] = float(abs(U[1, 0] - U[0, 0]) / abs(U[0, 0]))
        if self.orbit_periods_s:
            d["trapped_orbit_periods_s"] = [float(t) for t in self.orbit_periods_s]
        return d
