"""settle(): advance elastic cells in a scene until their shape and speed are steady.

Orchestration over :mod:`ptv.bim._elastic` (the velocities) and
:mod:`ptv.bim._membrane` (the forces); see docs/bim.md, "Elastic cells".
"""

import time

import numpy as np

from ptv.errors import InputError

from . import _double_layer as DL
from . import _elastic as E
from . import _implicit as IM
from . import _kernels as K
from ._shapes import Shape
from ._solver import Cell, Scene, Solution, _Mesh

__all__ = ["settle", "SettleResult", "ElasticSolution"]

#: Steady when the rms normal velocity of the membrane relative to the cell's
#: translation is below this fraction of the velocity scale, for STEADY_STEPS steps.
STEADY_TOL = 2e-3
STEADY_STEPS = 20
#: A settle stops (unconverged) when the area of a cell changes by more than this
#: (a blow-up; physical area changes of area-compliant membranes, e.g. Skalak C = 1
#: at Ca ~ 2, reach 5-10 %).
AREA_STOP = 0.3
#: Accuracy cap of the default step: at most this much shear strain of the background
#: flow per step (soft membranes have a loose stability limit; without the cap a step
#: could shear the cell by order one).
FLOW_CFL = 0.05


class ElasticSolution(Solution):
    """The flow of a settled (frozen) elastic state: background + single layers of the
    membrane loads and of the wall.  At viscosity ratio 1 the same representation
    holds inside the cells, so :meth:`velocity` includes the membrane's motion
    (tank-treading) and the inner flow; at other ratios minus the double layers of
    the membrane velocities, and inside cell a that divided by lambda_a
    (:mod:`ptv.bim._double_layer`).  ``cell_velocity_mm_s`` is the velocity of each
    cell's volume centroid; forces and torques are zero (free cells)."""

    def velocity(self, points_um):
        p = np.asarray(points_um, float)
        shape = p.shape
        if shape[-1] != 3:
            raise InputError("points_um must have shape (..., 3)")
        p = np.ascontiguousarray(p.reshape(-1, 3))
        out = np.zeros_like(p)
        fluid = np.ones(len(p), bool)
        if self.scene.channel is not None:
            fluid &= self.scene.channel.contains(p)
            lo, hi = self.info["window_um"]
            beyond = fluid & ((p[:, 0] < lo) | (p[:, 0] > hi))
            out[beyond] = self.scene.background(p[beyond])
            fluid &= ~beyond
        if fluid.any():
            m = self._mesh
            pf = np.ascontiguousarray(p[fluid])
            u = np.empty_like(pf)
            K.apply(pf, np.full(len(pf), -1, np.int64), *m.args(), self._q, u)
            u = self.scene.background(pf) + u / (8 * np.pi * self.scene.viscosity_mpa_s)
            dl = getattr(self, "_double_layer", None)
            if dl is not None:
                # Viscosity ratio != 1: minus the double layers (outside), and inside
                # cell a the right-hand side divided by lambda_a (_double_layer.py).
                xs, tris, lams, us, proj = dl
                inside = np.full(len(pf), -1, np.int64)
                for i, (x, t) in enumerate(zip(xs, tris)):
                    w = np.zeros(len(pf))
                    DL.winding(pf, np.ascontiguousarray(x), np.ascontiguousarray(t, dtype=np.int64), w)
                    inside[w > 0.5] = i
                u = u - DL.off_surface(pf, xs, tris, lams, us, proj, inside)
                for i, lam in enumerate(lams):
                    u[inside == i] /= lam
            out[fluid] = u
        return out.reshape(shape)


class SettleResult:
    """Result of :func:`settle`; true when it converged.

    Attributes
    ----------
    converged : bool
        The shapes became steady (``duration_s=None``) or the run reached
        ``duration_s`` without instability.
    steady : bool
        The steadiness criterion held at the end.
    reason : str
        Why the run stopped.
    history : pandas.DataFrame
        ``t_s, cell, x_um, y_um, z_um, vx_mm_s, area_um2, volume_um3`` (centroids and
        their velocities).
    cells : list of Cell
        The settled cells (shape in the cell frame, stress-free state kept).
    shapes : list of Shape
        Settled surfaces at their positions (flat triangles).
    solution : ElasticSolution
        The settled state's flow (``velocity``, ``field``, ``trace``, ``tabulate``,
        ``cell_velocity_mm_s``).
    info : dict
        Time step, its stability limit, steps, wall elements, timings.
    """

    def __init__(self, converged, steady, reason, history, cells, shapes, solution, info):
        self.converged, self.steady, self.reason = bool(converged), bool(steady), reason
        self.history, self.cells, self.shapes, self.solution, self.info = history, cells, shapes, solution, info

    def __bool__(self):
        return self.converged

    def __repr__(self):
        return (f"SettleResult(converged={self.converged}, steady={self.steady}, reason={self.reason!r}, "
                f"{self.info.get('steps')} steps, t = {self.info.get('t_s', 0):.4g} s)")


def _centroid_velocity(x, t, u):
    """d/dt of the volume centroid c: (1/V) int_S (x - c) (u . n) dS, exact for linear
    x and u.  (The continuum form (1/V) int x (u . n) dS assumes int u . n dS = 0; the
    discrete flux is small but not zero (the volume correction removes its effect on
    the shape), and without the - c it entered as c x flux / V: 1.2e-3 mm/s per um of
    travel for a red cell, 1.9 % after 45 um, measured.)"""
    p, N = E._triangle_normals(x, t)
    c = E.second_moment(x, t)[0]
    p = p - c
    w = u[t]
    # int phi_a phi_b dS = A (1 + delta_ab) / 12 on a flat triangle; N = 2 A n.
    un = np.einsum("mad,md->ma", w, N) * 0.5  # (u_a . n) A
    S = (np.einsum("mad,ma->d", p, un) + np.einsum("mad,m->d", p, un.sum(1))) / 12.0
    return S / E.volume(x, t)


def settle(scene, *, duration_s=None, element_size_um=None, time_step_s=None, max_steps=20000,
           record_every=None, tol=2e-3, scheme="semi-implicit", flow_cfl=None):
    """Advance the elastic cells of ``scene`` until they are steady (or for ``duration_s``).

    Parameters
    ----------
    scene : Scene
        Every cell needs a ``membrane`` (any viscosity ratio); a channel or an unbounded
        background (uniform stream, ``shear_rate_1_s``).
    duration_s : float, optional
        Run exactly this long (s); None: until steady, at most ``max_steps``.
    element_size_um : float, optional
        Remesh every cell to this edge (um) (its stress-free state is the remeshed
        rest shape); None: the shapes' own meshes (0.8 um for red cells).  Settled
        cells (with a stored stress-free state) cannot be remeshed.
    time_step_s : float, optional
        Time step (s); default ``DT_SAFETY`` x the scheme's stability limit
        (:func:`ptv.bim._implicit.stable_time_step` or, explicit,
        :func:`ptv.bim._elastic.stable_time_step`), and at most ``flow_cfl`` / (the
        background's shear rate).  A step beyond the stability limit raises InputError.
    scheme : {"semi-implicit", "explicit"}
        "semi-implicit" (default): the Rosenbrock-W step of :mod:`ptv.bim._implicit`
        (in-plane elasticity linearised implicitly, bending and the couplings
        explicit), whose limit is set by G_s and bending, not by the area modulus;
        "explicit": Heun, limited by the area modulus (~50 x smaller steps for a red
        cell).
    flow_cfl : float, optional
        Accuracy cap: at most this shear strain of the background per step
        (default ``FLOW_CFL``).
    max_steps : int
        Step budget when ``duration_s`` is None.
    record_every : int, optional
        History rows every this many steps (default: about 200 rows per run).
    tol : float
        Wall-window tolerance (as :func:`ptv.bim.solve`).

    Returns
    -------
    SettleResult
        Falsy when the run stopped without converging (``reason`` says why: unsteady
        after the step budget, area drift, a cell crossing the wall, non-finite
        velocities).  Never NaN shapes.
    """
    t_start = time.perf_counter()
    if not isinstance(scene, Scene):
        raise InputError("settle needs a ptv.bim.Scene")
    if not scene.cells:
        raise InputError("settle needs at least one cell")
    if any(c.membrane is None for c in scene.cells):
        raise InputError("settle needs every cell to have a membrane (rigid cells: use solve)")
    if duration_s is not None:
        duration_s = float(duration_s)
        if not np.isfinite(duration_s) or duration_s <= 0:
            raise InputError("duration_s must be a positive number")
    mu = scene.viscosity_mpa_s
    xs, tris, refs, mechs = [], [], [], []
    for i, c in enumerate(scene.cells):
        shape = c.shape
        ref = c.reference_shape
        if element_size_um is not None:
            if ref is not None:
                raise InputError(f"cell {i} is a settled cell (it stores its stress-free state); it cannot be "
                                 "remeshed: use element_size_um=None")
            h = float(element_size_um)
            if not np.isfinite(h) or h <= 0:
                raise InputError("element_size_um must be a positive number")
            shape = shape.remeshed(h)
        if ref is None:
            # The membrane is the flat-triangle mesh of the shape's vertices, which is
            # inscribed in the curved surface (an RBC at 1.4 um edges: 6 % less volume,
            # 4 % less area).  Scale it about the centroid to the shape's exact volume,
            # so that a cell of the rest shape has the right size (area then within
            # ~0.3 %, so the reduced volume is kept).
            v = np.asarray(shape.vertices, float)
            cen = shape.centroid()
            k = (shape.volume() / E.volume(v, shape.triangles)) ** (1 / 3)
            shape = Shape(cen + k * (v - cen), shape.triangles, name=shape.name)
            ref = shape
        mechs.append(E.make_mechanics(shape, ref, c.membrane))
        xs.append(np.array(shape.vertices, float) + c.position_um)
        tris.append(np.array(shape.triangles))
        refs.append(ref)
    V0 = [E.volume(x, t) for x, t in zip(xs, tris)]
    A0 = [E.area(x, t) for x, t in zip(xs, tris)]
    ch = scene.channel
    wall = None
    x_ref = float(np.mean([x.mean(0)[0] for x in xs]))
    h_cell = min(float(np.linalg.norm(x[t] - np.roll(x[t], -1, axis=1), axis=-1).mean()) for x, t in zip(xs, tris))
    if ch is not None:
        for i, x in enumerate(xs):
            if np.any(ch.wall_distance(x) <= 0):
                raise InputError(f"cell {i} does not fit inside the channel at its position")
        allv = np.concatenate(xs)
        wall = ch.wall_nodes(allv[:, 0].min(), allv[:, 0].max(), 1.5 * h_cell, tol)
    flow = E.ElasticFlow(scene, mechs, wall, x_ref)
    if scheme not in ("semi-implicit", "explicit"):
        raise InputError('scheme must be "semi-implicit" or "explicit"')
    limit = IM.stable_time_step if scheme == "semi-implicit" else E.stable_time_step
    dt_max = min(limit(m, x, mu) for m, x in zip(mechs, xs))
    cfl = FLOW_CFL if flow_cfl is None else float(flow_cfl)
    if not np.isfinite(cfl) or cfl <= 0:
        raise InputError("flow_cfl must be a positive number")
    if time_step_s is not None:
        dt = float(time_step_s)
        if not np.isfinite(dt) or dt <= 0:
            raise InputError("time_step_s must be a positive number")
        if dt > dt_max:
            raise InputError(f"time_step_s={dt:.3g} s exceeds the {scheme} scheme's stability limit {dt_max:.3g} s "
                             "(docs/bim.md, 'Elastic cells'): use a smaller step or None")
    else:
        dt = E.DT_SAFETY * dt_max
        # Shear rate of the background: the imposed shear, or the wall shear of the
        # channel's Poiseuille flow (4 u_mean / h for a tube of radius h; the duct's is
        # of the same order).
        rate = abs(scene.shear_rate_1_s)
        if ch is not None:
            rate += 4e3 * abs(scene.mean_velocity_mm_s) / ch.half_width_um
        if rate > 0:
            dt = min(dt, cfl / rate)
    n_steps = max_steps if duration_s is None else int(np.ceil(duration_s / dt))
    if duration_s is not None:
        dt = duration_s / n_steps
    every = record_every or max(1, n_steps // 200 if duration_s is not None else 10)
    G = min(c.membrane.shear_modulus_uN_m for c in scene.cells)
    req = min((3 * v / (4 * np.pi)) ** (1 / 3) for v in V0)
    v_scale = max(abs(scene.mean_velocity_mm_s), 1e-3 * abs(scene.shear_rate_1_s) * req, G / mu * 1e-2)
    rows = []
    t_s = 0.0
    steady_count = 0
    reason = "reached duration_s" if duration_s is not None else None
    converged = steady = False

    def record(xs_, us_, t_):
        for i, (x, u) in enumerate(zip(xs_, us_)):
            c = E.second_moment(x, tris[i])[0]
            v = _centroid_velocity(x, tris[i], u)
            rows.append((t_, i, c[0], c[1], c[2], v[0], E.area(x, tris[i]), E.volume(x, tris[i])))

    us, *_ = flow.solve(xs)
    step = 0
    failed = False
    for step in range(1, n_steps + 1):
        if scheme == "semi-implicit":
            if (step - 1) % IM.REFACTOR_EVERY == 0:
                lus = IM.factorise(mechs, xs, mu, dt, flow.lams)
            new = IM.ros2_step(lambda y: flow.solve(y)[0], mechs, xs, dt, mu, us, lus)
        else:
            xp = [x + 1e3 * dt * u for x, u in zip(xs, us)]
            u2, *_ = flow.solve(xp)
            new = [x + 0.5e3 * dt * (u + v) for x, u, v in zip(xs, us, u2)]
        new = [E.correct_volume(x, t, v0) for x, t, v0 in zip(new, tris, V0)]
        if not all(np.all(np.isfinite(x)) for x in new):
            reason, failed = f"non-finite positions at step {step} (t = {t_s:.3g} s): unstable", True
            break
        bad = ""
        for i, (x, t, a0) in enumerate(zip(new, tris, A0)):
            if abs(E.area(x, t) / a0 - 1) > AREA_STOP:
                bad = f"cell {i} area changed by more than {AREA_STOP:.0%} at t = {t_s + dt:.3g} s (unstable or too soft)"
            if ch is not None and np.any(ch.wall_distance(x) <= 0):
                bad = f"cell {i} touched the channel wall at t = {t_s + dt:.3g} s"
        if bad:
            reason, failed = bad, True
            break
        xs = new
        t_s += dt
        us, *_ = flow.solve(xs)
        if not all(np.all(np.isfinite(u)) for u in us):
            reason, failed = f"non-finite velocities at t = {t_s:.3g} s", True
            break
        # Steadiness: normal velocity relative to the cell's translation.
        worst = 0.0
        for x, t, u in zip(xs, tris, us):
            n, Ai = E.vertex_normals(x, t)
            U = _centroid_velocity(x, t, u)
            un = np.einsum("nd,nd->n", u - U, n)
            worst = max(worst, float(np.sqrt((Ai * un ** 2).sum() / Ai.sum())))
        steady_count = steady_count + 1 if worst < STEADY_TOL * v_scale else 0
        steady = steady_count >= STEADY_STEPS
        if step % every == 0 or step == n_steps or (duration_s is None and steady):
            record(xs, us, t_s)
        if duration_s is None and steady:
            reason, converged = f"steady after {step} steps (t = {t_s:.3g} s)", True
            break
    else:
        if duration_s is None:
            reason = f"not steady after {n_steps} steps (t = {t_s:.3g} s); rms normal velocity {worst:.3g} mm/s"
        else:
            converged = True
    if not rows or rows[-1][0] != t_s:
        record(xs, us, t_s)
    import pandas as pd

    hist = pd.DataFrame(rows, columns=["t_s", "cell", "x_um", "y_um", "z_um", "vx_mm_s", "area_um2", "volume_um3"])
    us, wall_now, qw, qm = flow.solve(xs)
    shapes = [Shape(x, t, name="settled") for x, t in zip(xs, tris)]
    mesh = _Mesh(shapes, wall_now)
    q = np.concatenate(qm + ([qw] if qw is not None else []))
    cents = [E.second_moment(x, t)[0] for x, t in zip(xs, tris)]
    cells = []
    for c, x, t, cen, ref in zip(scene.cells, xs, tris, cents, refs):
        cells.append(Cell(Shape(x - cen, t, name="settled"), position_um=cen, membrane=c.membrane,
                          reference_shape=Shape(ref.vertices, ref.triangles, name="reference")))
    new_scene = Scene(cells, channel=ch, mean_velocity_mm_s=scene.mean_velocity_mm_s, viscosity_mpa_s=mu,
                      shear_rate_1_s=scene.shear_rate_1_s)
    U = np.array([_centroid_velocity(x, t, u) for x, t, u in zip(xs, tris, us)])
    z = np.zeros_like(U)
    window = None if wall_now is None else (float(wall_now[:, :, 0].min()), float(wall_now[:, :, 0].max()))
    info = {"time_step_s": dt, "stability_limit_s": dt_max, "scheme": scheme, "steps": step, "t_s": t_s,
            "element_size_um": h_cell, "vertices": [len(x) for x in xs],
            "wall_elements": 0 if wall_now is None else len(wall_now), "window_um": window,
            "unknowns": 3 * len(mesh), "time_total_s": time.perf_counter() - t_start}
    sol = ElasticSolution(new_scene, mesh, np.ascontiguousarray(q), U, z, z, z, info)
    if flow.proj is not None:
        sol._double_layer = ([np.ascontiguousarray(x) for x in xs], tris, flow.lams,
                             [np.ascontiguousarray(u) for u in us], flow.proj)
    if failed:
        converged = steady = False
    return SettleResult(converged, steady, reason, hist, cells, shapes, sol, info)
