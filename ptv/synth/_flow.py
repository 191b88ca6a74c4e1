"""Flows that carry the tracers of a synthetic scene, and the integrator that moves them.

Pure numerics.  Every flow has the same small interface, so the boundary-integral
flow of :mod:`ptv.bim` can replace the stand-in here without touching the renderer:

    flow.velocity(points_um, t_s) -> (n, 3) ndarray, mm/s, lab frame

with ``points_um`` an (n, 3) array of lab-frame positions (um) and ``t_s`` the time
(s).  Anything with that method (for example ``Solution.velocity`` wrapped in a
function that shifts the points into the frame the solution was computed in) can be
passed as ``Scene(flow=...)``.

:class:`PoiseuilleFlow` is the undisturbed series solution of the rectangular duct.
:class:`FrozenFlow` carries a snapshot field computed for the cells at their t = 0
positions (``ptv.bim.solve(...).velocity``) along with them.

:class:`KinematicFlow` is the documented kinematic stand-in near cells.  All cells
move at one speed ``v`` (the paper's pairs keep their gap within 10 %), so in the
frame co-moving with them the flow is steady.  It is written with a stream function
in the meridional half-planes ``theta = atan2(z, y) = const``:

    u = grad(psi) x grad(theta),   u_x = (d psi / d r) / r,   u_r = -(d psi / d x) / r,
    psi(x, r, theta) = psi_far G + Lambda(s, theta) (1 - G) + sum over pairs of V,
    psi_far(r, theta) = int_0^r (u_duct(r', theta) - v) r' dr',

so the flow is divergence-free for any G, Lambda and V, and tracers keep their theta
and their psi.  ``G`` is 1 far from cells (there ``u_x = u_duct - v``: exact duct
Poiseuille flow in the lab frame), 0 in the region each cell blocks (a croissant's body
with its rim extended to the walls as a slab; a slipper's body) and rises like
``1 - exp(-(d / l)^2)`` with the distance d from it (``l = decay_um``).  Near the cells
psi is ``Lambda`` of ``s = r / R(theta)`` (R: the distance to the wall along the ray):
0 up to the cells' reach s0(theta), then a cubic that ends at the wall value
``F(theta) = psi_far(R)`` with the slope that gives the wall the speed ``-v`` (no slip
in the co-moving frame), plus a bump that raises its maximum to
``P = F+ + 0.5 (max psi_far - F+)`` (``F+ = max(F, 0)``).  Consequences, all of which
the tests check:

* no tracer enters a cell: psi = 0 on the blocked regions, which only the axis
  streamline reaches; the integrator never lets a step end inside a body;
* the walls move at ``-v`` everywhere, also beside the cells;
* single cell: on the axis the relative velocity rises sigmoidally from 0 at the nose
  (a stagnation point) to ``u_duct(0) - v`` ahead; near the walls, fluid on the levels
  ``F+ < psi < P`` (in the focal plane: within ~0.5 um of the side walls) passes the cell
  front to rear through the gap between its rim and the wall, and fluid on the levels
  ``P < psi < max psi_far`` turns in hairpins in front of and behind it.  A passing
  tracer leaves on the r it came in on (same psi and theta), so its ``v_r,x(t)`` is a
  dip, not a step; the sigmoidal ``v_r,x(t)`` of Yaya et al. Fig. 2b ("tracers
  decelerate when approaching the cell and accelerate to the faster fluid motion in
  the middle of the channel when they move away") is the hairpin's, from
  ``u_duct(r2) - v < 0`` along the wall to ``u_duct(r1) - v > 0`` nearer the axis;
* slipper: a bump in G behind the slipper, on its tail side, makes a local maximum
  of psi, i.e. closed streamlines: the small rear recirculation;
* pairs: between consecutive croissants G = 0 (the duct flow is off) and the vortex
  ``V`` alone moves the fluid (the wall layer s > s0 keeps ``Lambda``).  In each
  half-plane its loops are the superellipses ``|X|^3 + |W|^3 = lam^3`` in the
  coordinates ``X = (x - x_mid - beta w) / a_x``, ``W = (w - w_c) / w_c`` of
  ``w = r^2 / 2``: centred in the gap (x_mid: the middle of the gap on the axis; the
  centre line, a cubic in w, bends back with r like 0.8 of the gap's midline, or up to
  all of it where the gap is short), from the axis (lam = 1 touches it) to the start of
  the wall layer, as long as the gap allows (0.3 um, at most a quarter of the half-gap,
  clear of both cells).  In (x, w) the motion is Hamiltonian
  (``dx/dt = d psi / d w``, ``dw/dt = -d psi / d x``), so a loop's period is
  ``dA / d psi`` with A the (x, w) area it encloses; ``V = (A_trap - A) / T + c`` for
  ``lam <= 0.8`` gives every one of those loops (:meth:`KinematicFlow.trapped`) the
  prescribed period T exactly (to the RK4 error: < 1e-5 at 440 steps per orbit); in
  the band 0.8 < lam < 1 the loops slow down smoothly to rest (longer periods, not
  flagged).  In the focal plane the outermost trapped loop spans about 0.75 d in x
  and 2.9 um in y (the paper: ellipses of semi-axes d / 2 and a ~ 3 um), and the
  speed along a loop varies by a factor 3-5 (the bim traces: 3-4).

Where it is not physics: the stand-in reproduces kinematics (hairpins, passing tracers,
orbits of a known period), not dynamics.  Tracers keep their angle theta about the
axis, so each half-plane carries its own fixed flux F(theta) past a cell (forward at
theta = 0, where in focus some fluid near the axis behind a croissant also passes it
through the inner part of the rim-wall gap; backward at the corner diagonals) and no
fluid moves around the axis as in the three-dimensional Stokes flow.  The widths of
the passing band and of the hairpins follow from the chosen ``P``, not from a solution.
Between the cells of a pair the fluid outside the vortex's support (near the axis and
at the cells' surfaces) is at rest in the co-moving frame, and the vortex's period is
imposed (``vortex_period_s``), not computed from the wall's drag.  Compare with
:mod:`ptv.bim` (``benchmarks/bench_synth_orbits.py`` sets the pair orbits beside the
boundary-integral traces).
"""

import numpy as np
from scipy.integrate import cumulative_trapezoid

from ptv.analysis._period_law import period_law
from ptv.bim._duct import duct_profile
from ptv.errors import InputError
from ptv.synth._cells import (
    cell_axis_extent,
    cell_bounds,
    cell_flow_distance,
    cell_flow_surfaces,
    cell_sdf,
)

__all__ = ["PoiseuilleFlow", "KinematicFlow", "FrozenFlow", "advect", "follow_comoving", "period_law_estimate"]

# Pair vortex (see the module notes): in each meridional half-plane theta the loops are
# the ellipses X^2 + W^2 = lam^2, X = (x - m(r)) / a_x, W = (r^2 / 2 - w_c) / w_c, about
# the midline m(r) of the gap; lam <= _LAM_TRAP carry the prescribed period exactly, the
# band _LAM_TRAP < lam < 1 slows down smoothly to rest at lam = 1.
_UM_PER_MM = 1000.0
_PASS_FRACTION = 0.5  # near-wall levels passing a cell: the outer half of the backward-moving fluid
_LAM_TRAP = 0.8
_GAP_MARGIN_UM = 0.3  # the outermost loop (lam = 1) keeps this clear of both cells
_LOOP_P = 3.0  # superellipse exponent of the loops (2: ellipses)
_LOOP_SHEAR = 0.8  # how far the loops follow the bend of the gap's midline (0: straight, 1: fully)
_N_THETA_PAIR = 96

# Tracer speeds v_t on the largest orbit fitted by Yaya et al. (2021, supplement) to the
# experimental periods, at v_RBC = 2.2, 4.7 and 8.6 mm/s.
_VT_EXP = (np.array([2.2, 4.7, 8.6]), np.array([0.364, 0.664, 1.415]))


def period_law_estimate(d_um, v_rbc_mm_s, *, a_um=3.0):
    """Default orbit period of a pair: Eq. (1) of Yaya et al. with their fitted v_t.

    ``T = pi (a + b) (1 + theta^2 / 4) / v_t`` with ``b = d / 2`` and
    ``theta = (a - b) / (a + b)`` (:func:`ptv.analysis.period_law`, the series); ``v_t`` is interpolated linearly in v_RBC between
    the experimental fits (0.364, 0.664, 1.415 mm/s at 2.2, 4.7, 8.6 mm/s, extrapolated
    proportionally outside).

    Parameters
    ----------
    d_um : float
        Interior gap d_RBC (um).
    v_rbc_mm_s : float
        Cell speed (mm/s).
    a_um : float
        Semi-minor axis of the largest orbit (um).

    Returns
    -------
    T : float
        Period (s).
    """
    v = float(v_rbc_mm_s)
    x, y = _VT_EXP
    if v < x[0]:
        vt = y[0] * v / x[0]
    elif v > x[-1]:
        vt = y[-1] * v / x[-1]
    else:
        vt = float(np.interp(v, x, y))
    return float(period_law(d_um, vt, a_um=a_um))


class PoiseuilleFlow:
    """Pressure-driven flow in the rectangular duct, no cells (lab frame).

    Parameters
    ----------
    mean_velocity_mm_s : float
        Bulk (mean) velocity (mm/s); the centre line moves at 2.0886 times this in the
        12 x 10 um duct.
    width_um, depth_um : float
        Duct sides along y and z (um).
    """

    def __init__(self, mean_velocity_mm_s, *, width_um=12.0, depth_um=10.0):
        self.mean_velocity_mm_s = float(mean_velocity_mm_s)
        self.width_um = float(width_um)
        self.depth_um = float(depth_um)

    def velocity(self, points_um, t_s=0.0):
        """Lab-frame velocity (n, 3) mm/s at (n, 3) points (um); time-independent."""
        p = np.asarray(points_um, dtype=float).reshape(-1, 3)
        u = np.zeros_like(p)
        u[:, 0] = duct_profile(p[:, 1], p[:, 2], width_um=self.width_um, depth_um=self.depth_um,
                               mean_velocity=self.mean_velocity_mm_s)
        return u

    def frame_velocity_mm_s(self):
        """Velocity of the frame in which the flow is steady (0: the lab)."""
        return 0.0


class FrozenFlow:
    """A snapshot velocity field carried along with cells that move at constant speed.

    Adapts a field computed once for the cells at their t = 0 positions, such as
    ``ptv.bim.solve(scene).velocity`` (lab-frame velocities around cells placed where the
    scene's :class:`CellSpec` objects are at t = 0), to the ``velocity(points_um, t_s)``
    interface: ``u(x, t) = snapshot(x - v t e_x)``.

    Parameters
    ----------
    snapshot : callable
        ``snapshot(points_um (n, 3)) -> (n, 3)`` mm/s, lab frame, cells at t = 0.
    v_rbc_mm_s : float
        Speed of the cells along +x (mm/s).

    Examples
    --------
    >>> import numpy as np
    >>> flow = FrozenFlow(PoiseuilleFlow(1.0).velocity, 1.0)
    >>> flow.velocity(np.zeros((1, 3)), 0.01)[0, 0].round(4)
    np.float64(2.0886)
    """

    def __init__(self, snapshot, v_rbc_mm_s):
        self.snapshot = snapshot
        self.v = float(v_rbc_mm_s)

    def velocity(self, points_um, t_s):
        """Lab-frame velocity (n, 3) mm/s at lab points (n, 3) um and time t_s (s)."""
        p = np.array(points_um, dtype=float).reshape(-1, 3)
        p[:, 0] -= self.v * t_s * _UM_PER_MM
        return np.asarray(self.snapshot(p), dtype=float).reshape(-1, 3)

    def frame_velocity_mm_s(self):
        """Velocity of the frame in which the flow is steady (the cells' speed)."""
        return self.v


class _FarTable:
    """psi_far(r, phi) on a grid of phi = atan2(|z|, |y|) in [0, pi/2] and s = r / R(phi)."""

    def __init__(self, a, b, mean, v, n_phi=61, n_s=161, n_fine=321):
        self.a, self.b = a, b
        self.phi = np.linspace(0.0, np.pi / 2, n_phi)
        self.s = np.linspace(0.0, 1.0, n_s)
        R = self.ray_length(self.phi)
        sf = np.linspace(0.0, 1.0, n_fine)
        r = R[:, None] * sf[None, :]
        y = r * np.cos(self.phi)[:, None]
        z = r * np.sin(self.phi)[:, None]
        U = duct_profile(y, z, width_um=2 * a, depth_um=2 * b, mean_velocity=mean) - v
        psi = cumulative_trapezoid(U * r, r, axis=1, initial=0.0)
        step = (n_fine - 1) // (n_s - 1)
        self.table = psi[:, ::step]
        assert self.table.shape[1] == n_s

    def ray_length(self, phi):
        c, s = np.cos(phi), np.sin(phi)
        with np.errstate(divide="ignore"):
            ra = np.where(c > 1e-12, self.a / np.maximum(c, 1e-12), np.inf)
            rb = np.where(s > 1e-12, self.b / np.maximum(s, 1e-12), np.inf)
        return np.minimum(ra, rb)

    def wall(self, y, z):
        """F = psi_far at the wall end of the ray through (y, z)."""
        phi = np.arctan2(np.abs(z), np.abs(y))
        return np.interp(phi, self.phi, self.table[:, -1])

    def __call__(self, y, z):
        ay, az = np.abs(y), np.abs(z)
        r = np.hypot(ay, az)
        phi = np.arctan2(az, ay)
        s = np.clip(r / self.ray_length(phi), 0.0, 1.0)
        fp = phi / self.phi[-1] * (len(self.phi) - 1)
        fs = s * (len(self.s) - 1)
        i = np.clip(fp.astype(int), 0, len(self.phi) - 2)
        j = np.clip(fs.astype(int), 0, len(self.s) - 2)
        wp, ws = fp - i, fs - j
        t = self.table
        return ((1 - wp) * ((1 - ws) * t[i, j] + ws * t[i, j + 1])
                + wp * ((1 - ws) * t[i + 1, j] + ws * t[i + 1, j + 1]))


def _duct_spline(width_um, depth_um, mean, step_um=0.05):
    """u_duct(y, z) as a bicubic spline of :func:`duct_profile` on a 0.05 um grid.

    The series costs 60 terms per point and the integrator asks for the velocity
    about 10 times per frame; the spline reproduces the series to ~1e-7 relative
    (checked in the tests) at a fraction of the cost.  Returns a function (y, z) -> u.
    """
    from scipy.interpolate import RectBivariateSpline

    a, b = width_um / 2, depth_um / 2
    ys = np.linspace(-a, a, int(round(width_um / step_um)) + 1)
    zs = np.linspace(-b, b, int(round(depth_um / step_um)) + 1)
    U = duct_profile(ys[:, None], zs[None, :], width_um=width_um, depth_um=depth_um, mean_velocity=mean)
    spline = RectBivariateSpline(ys, zs, U, kx=3, ky=3)

    def u(y, z):
        y = np.asarray(y, float)
        z = np.asarray(z, float)
        inside = (np.abs(y) <= a) & (np.abs(z) <= b)
        return np.where(inside, spline.ev(np.clip(y, -a, a), np.clip(z, -b, b)), 0.0)

    return u


def _superellipse_area(p):
    """Area of |x|^p + |y|^p <= 1: 4 Gamma(1 + 1/p)^2 / Gamma(1 + 2/p) (pi for p = 2)."""
    from math import gamma

    return 4.0 * gamma(1.0 + 1.0 / p) ** 2 / gamma(1.0 + 2.0 / p)


def _smoothstep(u):
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


class _PairVortex:
    """The toroidal vortex between cells ``index`` and ``index + 1`` (see the module notes).

    ``theta`` (n,) angles with the loop parameters ``a_x`` (um), ``w_c`` (um^2) and
    ``beta`` (n, 3); the loops are superellipses in the half-plane's (x, w = r^2 / 2)
    coordinates about the centre line ``x = x_mid + b1 w + b2 w^2 + b3 w^3`` (a shear,
    which keeps areas),
    so ``H = C_p a_x w_c lam^2`` is the (x, w) area a loop encloses.
    """

    def __init__(self, index, x_lo, x_hi, x_mid, theta, a_x, w_c, beta, period_s):
        self.index, self.x_lo, self.x_hi, self.x_mid = index, x_lo, x_hi, x_mid
        self.theta, self.a_x, self.w_c, self.beta = theta, a_x, w_c, beta
        self.period_s = float(period_s)

    def params(self, th):
        """a_x, w_c and beta (n, 3) at the angles th (periodic linear interpolation)."""
        ax, wc = (np.interp(th, self.theta, v, period=2 * np.pi) for v in (self.a_x, self.w_c))
        beta = np.stack([np.interp(th, self.theta, self.beta[:, j], period=2 * np.pi) for j in range(3)], -1)
        return ax, wc, beta

    def centre_line(self, beta, w):
        """x (um) of the loops' centre line at w = r^2 / 2, and its derivative d x / d w."""
        c1, c2, c3 = beta[..., 0], beta[..., 1], beta[..., 2]
        return self.x_mid + w * (c1 + w * (c2 + w * c3)), c1 + w * (2 * c2 + 3 * c3 * w)

    def phi(self, H, H_trap, H_out):
        """psi of the loop of area H (mm/s um^2) and d psi / d H (mm/s / um)."""
        k = 1.0 / (_UM_PER_MM * self.period_s)
        dH = H_out - H_trap
        u = np.clip((H - H_trap) / dH, 0.0, 1.0)
        # psi = (H_trap - H) k + psi(H_trap) inside, and in the band d psi / d H = -k (1 - smoothstep(u)).
        inner = (H_trap - H) * k + 0.5 * dH * k
        band = dH * k * (u**3 - u + 0.5 * (1.0 - u**4))
        val = np.where(H <= H_trap, inner, np.where(H >= H_out, 0.0, band))
        der = np.where(H <= H_trap, -k, -k * (1.0 - _smoothstep(u)))
        return val, der


class KinematicFlow:
    """Documented kinematic stand-in for the flow around cells (see the module notes).

    Parameters
    ----------
    cells : sequence of CellSpec
        The cells at t = 0 (lab frame); all move along +x at ``v_rbc_mm_s``.
    v_rbc_mm_s : float
        Cell speed (mm/s).
    mean_velocity_mm_s : float, optional
        Bulk velocity of the undisturbed flow (mm/s); default ``v_rbc_mm_s`` (the
        cells move at about the mean fluid velocity, as in the paper).
    width_um, depth_um : float
        Channel sides (um).
    decay_um : float
        Length over which the disturbance of a cell decays (um); it sets the width of
        the sigmoidal approach of tracers.
    vortex_period_s : float or sequence of float or None
        Orbit period imposed between consecutive cells (one value, or one per gap);
        None: :func:`period_law_estimate` of each gap.
    rear_vortex : float
        Strength of the rear recirculation of slippers (0: none): the amplitude of a
        Gaussian bump (sigma 1.8 um) in G behind the slipper; from about 2 on, psi has
        a local maximum there, i.e. closed streamlines.
    passing : bool
        Let fluid near the walls pass the cells through the rim-wall gaps (the bump in
        the wall profile, see the module notes); False: only the no-slip wall profile.
    pair_vortex : bool
        Put the toroidal vortex of the prescribed period between consecutive croissants
        (False: the gap between them is still, apart from the wall layer).
    """

    def __init__(self, cells, *, v_rbc_mm_s, mean_velocity_mm_s=None, width_um=12.0, depth_um=10.0,
                 decay_um=2.5, vortex_period_s=None, rear_vortex=3.0, pair_vortex=True,
                 passing=True):
        self.cells = tuple(sorted(cells, key=lambda c: c.x_um))
        self.v = float(v_rbc_mm_s)
        if not np.isfinite(self.v) or self.v <= 0:
            raise InputError(f"v_rbc_mm_s must be positive, not {v_rbc_mm_s!r}")
        self.mean = self.v if mean_velocity_mm_s is None else float(mean_velocity_mm_s)
        self.a, self.b = width_um / 2.0, depth_um / 2.0
        self.width_um, self.depth_um = float(width_um), float(depth_um)
        self.decay_um = float(decay_um)
        if self.decay_um <= 0:
            raise InputError(f"decay_um must be positive, not {decay_um!r}")
        self._far = _FarTable(self.a, self.b, self.mean, self.v)
        self._U = _duct_spline(self.width_um, self.depth_um, self.mean)
        self._bounds = []
        for c in self.cells:
            (x0, x1), (y0, y1), (z0, z1) = cell_bounds(c)
            self._bounds.append((x0, x1))
            if min(self.a - max(abs(y0), abs(y1)), self.b - max(abs(z0), abs(z1))) <= 0.1:
                raise InputError(f"a {c.shape} at y={c.y_um} um, z={c.z_um} um touches the channel walls")
        self._s0_theta, self._s0 = self._reach()
        self._bump_A = self._passing_bump() if passing else np.zeros(len(self._s0))
        # Slipper rear vortices: bumps in G behind the tail, on the tail side.
        self._bumps = []
        for c, (x0, _x1) in zip(self.cells, self._bounds):
            if c.shape == "slipper" and rear_vortex > 0:
                # Behind the body, 1 um further from the axis than its centre: psi gets a
                # local maximum about 4 um behind the tail: a closed vortex ~6 x 2.4 um.
                side = 1.0 if c.y_um >= 0 else -1.0
                yb = float(np.clip(c.y_um + side * 1.0, -self.a + 1.5, self.a - 1.5))
                self._bumps.append((np.array([x0 - 1.6, yb, c.z_um]), 1.8, float(rear_vortex)))
        # Pair vortices between consecutive croissants (see the notes).
        self._pairs = []
        if len(self.cells) > 1:
            n_gaps = len(self.cells) - 1
            periods = vortex_period_s
            if periods is None or np.ndim(periods) == 0:
                periods = [periods] * n_gaps
            if len(periods) != n_gaps:
                raise InputError(f"vortex_period_s needs {n_gaps} values, got {len(periods)}")
            for k in range(n_gaps):
                lead, trail = self.cells[k + 1], self.cells[k]
                T = periods[k]
                if T is None:
                    rear_lead = cell_axis_extent(lead, y_um=0.0, z_um=0.0)[0]
                    nose_trail = cell_axis_extent(trail, y_um=0.0, z_um=0.0)[1]
                    T = period_law_estimate(rear_lead - nose_trail, self.v)
                if not np.isfinite(T) or T <= 0:
                    raise InputError(f"vortex_period_s must be positive, not {T!r}")
                if pair_vortex and trail.shape == "croissant" and lead.shape == "croissant":
                    pair = self._pair_vortex(k, float(T))
                    if pair is not None:
                        self._pairs.append(pair)

    # -- the stream function -------------------------------------------------------------
    def _G(self, p):
        gc = np.ones(p.shape[:-1])
        for c in self.cells:
            d = cell_flow_distance(c, p)
            gc = gc * -np.expm1(-((d / self.decay_um) ** 2))
        for centre, width, amp in self._bumps:
            r2 = np.sum((p - centre) ** 2, axis=-1)
            gc = gc * (1.0 + amp * np.exp(-r2 / (2 * width**2)))
        # Between the cells of a pair the duct flow is switched off (G = 0; G already
        # vanishes quadratically at both blocked surfaces, so G stays C^1): the vortex
        # alone moves the fluid there, and psi = F sigma the wall layer.
        for pair in self._pairs:
            gc = np.where(self._between(pair.index, p), 0.0, gc)
        return gc

    def _wall_profile(self, s, th, F, R):
        """Lambda(s) and d Lambda / d s: the stream function near cells (0 up to their reach, F at the wall).

        On s in [s0, 1] (u = (s - s0) / (1 - s0)) it is the cubic Hermite from (0, slope 0)
        to (F, slope -v R^2), which makes the fluid at the wall move at -v (no slip in the
        co-moving frame), plus the bump A u^2 (1 - u)^2 that raises its maximum to P
        (see :meth:`_passing_bump`): fluid on levels F < psi < P passes a cell through the
        gap between its rim and the wall, backwards along the wall.
        """
        s0 = np.interp(th, self._s0_theta, self._s0, period=2 * np.pi)
        A = np.interp(th, self._s0_theta, self._bump_A, period=2 * np.pi)
        w = 1.0 - s0
        u = np.clip((s - s0) / w, 0.0, 1.0)
        slope = -self.v * R * R * w  # d Lambda / d u at the wall
        lam = F * u * u * (3 - 2 * u) + slope * (u**3 - u * u) + A * u * u * (1 - u) ** 2
        dlam = F * 6 * u * (1 - u) + slope * (3 * u * u - 2 * u) + A * 2 * u * (1 - u) * (1 - 2 * u)
        return lam, dlam / w

    def _passing_bump(self, n_u=201):
        """A(theta) on the s0 grid: the bump that lifts max Lambda to P = F+ + _PASS_FRACTION (psi_max - F+).

        psi_max is the largest far-field psi on the ray and F+ = max(F, 0); fluid on levels
        (max(F, 0), P) near the wall passes the cells, levels (P, psi_max) turn in hairpins.
        """
        u = np.linspace(0.0, 1.0, n_u)
        out = np.zeros(len(self._s0_theta))
        for i, (th, s0) in enumerate(zip(self._s0_theta, self._s0)):
            phi = np.arctan2(abs(np.sin(th)), abs(np.cos(th)))
            R = float(self._far.ray_length(phi))
            rr = np.linspace(0.0, R, 241)
            psi_ray = self._far(rr * np.cos(phi), rr * np.sin(phi))
            F = float(psi_ray[-1])
            Fp = max(F, 0.0)
            P = Fp + _PASS_FRACTION * (float(psi_ray.max()) - Fp)
            slope = -self.v * R * R * (1.0 - s0)
            base = F * u * u * (3 - 2 * u) + slope * (u**3 - u * u)
            bump = u * u * (1 - u) ** 2
            if base.max() >= P:
                continue
            lo, hi = 0.0, 1.0
            while (base + hi * bump).max() < P:
                hi *= 2.0
            for _ in range(50):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if (base + mid * bump).max() < P else (lo, mid)
            out[i] = 0.5 * (lo + hi)
        return out

    def _psi_parts(self, p):
        y, z = p[..., 1], p[..., 2]
        th = np.arctan2(z, y)
        R = self._far.ray_length(np.arctan2(np.abs(z), np.abs(y)))
        s = np.hypot(y, z) / R
        F = self._far.wall(y, z)
        lam, dlam = self._wall_profile(s, th, F, R)
        return self._far(y, z), F, lam, dlam, R, th

    def stream_function(self, points_cm):
        """psi at co-moving points (um; cells at their t = 0 positions), in mm/s um^2."""
        p = np.asarray(points_cm, dtype=float)
        pf, _, lam, _, _, _ = self._psi_parts(p)
        G = self._G(p)
        psi = pf * G + lam * (1.0 - G)
        for pair in self._pairs:
            psi = psi + self._vortex(pair, p)[0]
        return psi

    def _near(self, p):
        """Points where some cell (or rear bump) disturbs the flow: G differs from 1."""
        near = np.zeros(p.shape[:-1], bool)
        reach = 6.5 * self.decay_um  # exp(-6.5^2) < 1e-18: G == 1.0 in double precision
        for c in self.cells:
            near |= cell_flow_distance(c, p) < reach
        for centre, width, _ in self._bumps:
            near |= np.sum((p - centre) ** 2, axis=-1) < (9 * width) ** 2
        for pair in self._pairs:
            near |= self._between(pair.index, p)
        return near

    def _raw_comoving(self, p):
        """Unscaled co-moving velocity (n, 3) mm/s, plus psi, r, theta."""
        # On the axis u_x = (d psi / d r) / r is a limit: evaluate 1 nm off the axis.
        p = p.copy()
        near0 = np.hypot(p[:, 1], p[:, 2]) < 1e-3
        p[near0, 1] = np.where(p[near0, 1] < 0, -1e-3, 1e-3)
        y, z = p[:, 1], p[:, 2]
        U = self._U(y, z) - self.v
        pf, _, lam, dlam, R, th = self._psi_parts(p)
        u = np.zeros_like(p)
        u[:, 0] = U
        psi = pf.copy()
        near = self._near(p)
        if near.any():
            q = p[near]
            r = np.hypot(q[:, 1], q[:, 2])
            cth, sth = q[:, 1] / r, q[:, 2] / r
            h = 1e-4
            ex = np.array([h, 0.0, 0.0])
            er = np.stack([np.zeros_like(r), cth * h, sth * h], -1)
            # G and its central differences along x and r in one vectorized evaluation.
            G5 = self._G(np.stack([q, q + ex, q - ex, q + er, q - er]))
            G = G5[0]
            Gx = (G5[1] - G5[2]) / (2 * h)
            Gr = (G5[3] - G5[4]) / (2 * h)
            pfn, ln = pf[near], lam[near]
            # psi = pf G + Lambda (1 - G);  d pf / d r = U r exactly (no table derivative).
            psi_r = U[near] * r * G + (pfn - ln) * Gr + dlam[near] / R[near] * (1.0 - G)
            psi_x = (pfn - ln) * Gx
            ur = -psi_x / r
            u[near] = np.stack([psi_r / r, ur * cth, ur * sth], -1)
            psi[near] = pfn * G + ln * (1.0 - G)
        for pair in self._pairs:
            V, V_x, V_r, sel = self._vortex(pair, p, derivatives=True)
            if sel.any():
                q = p[sel]
                r = np.hypot(q[:, 1], q[:, 2])
                ur = -V_x / r
                u[sel] += np.stack([V_r / r, ur * q[:, 1] / r, ur * q[:, 2] / r], -1)
                psi = psi + V
        return u, psi, np.hypot(y, z), th

    def velocity_comoving(self, points_cm):
        """Velocity (n, 3) mm/s relative to the cells, at co-moving points (um)."""
        p = np.asarray(points_cm, dtype=float).reshape(-1, 3)
        u, _, _, _ = self._raw_comoving(p)
        outside = (np.abs(p[:, 1]) > self.a) | (np.abs(p[:, 2]) > self.b)
        u[outside] = 0.0
        u[outside, 0] = -self.v
        return u

    def velocity(self, points_um, t_s):
        """Lab-frame velocity (n, 3) mm/s at lab points (n, 3) um and time t_s (s)."""
        p = np.array(points_um, dtype=float).reshape(-1, 3)
        p[:, 0] -= self.v * t_s * _UM_PER_MM
        u = self.velocity_comoving(p)
        u[:, 0] += self.v
        return u

    def frame_velocity_mm_s(self):
        """Velocity of the frame in which this flow is steady (the cells' speed)."""
        return self.v

    def inside_cell(self, points_cm):
        """(n,) bool: points (co-moving, um) inside any cell body."""
        p = np.asarray(points_cm, dtype=float).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        for c in self.cells:
            out |= cell_sdf(c, p) < 0
        return out

    def trapped(self, points_cm):
        """(n,) bool: co-moving points on closed orbits of the prescribed period (lam <= 0.8).

        Exact: those loops lie where psi is the vortex's alone, whose period is T by
        construction.
        """
        p = np.asarray(points_cm, dtype=float).reshape(-1, 3)
        out = np.zeros(len(p), bool)
        for pair in self._pairs:
            lam2, sel = self._vortex_label(pair, p)
            out[sel] |= lam2 <= _LAM_TRAP**2
        return out

    @property
    def vortex_periods_s(self):
        """Prescribed orbit periods, one per pair that has closed orbits (s)."""
        return [p.period_s for p in self._pairs]

    def _between(self, k, p):
        """(n,) bool: points between the blocked regions of cells k and k + 1."""
        _, front_trail = cell_flow_surfaces(self.cells[k], p)
        rear_lead, _ = cell_flow_surfaces(self.cells[k + 1], p)
        return (p[..., 0] > front_trail) & (p[..., 0] < rear_lead)

    def _reach(self, n_theta=72):
        """s0(theta): how far (r / R) the cells reach along each ray, plus a margin."""
        th = -np.pi + 2 * np.pi * (np.arange(n_theta) + 0.5) / n_theta
        s0 = np.zeros(n_theta)
        for c in self.cells:
            (x0, x1), (y0, y1), (z0, z1) = cell_bounds(c, margin_um=0.2)
            X, Y, Z = np.meshgrid(np.linspace(x0, x1, 41), np.linspace(y0, y1, 61),
                                  np.linspace(z0, z1, 61), indexing="ij")
            pts = np.stack([X, Y, Z], -1)[cell_sdf(c, np.stack([X, Y, Z], -1)) < 0.15]
            t = np.arctan2(pts[:, 2], pts[:, 1])
            sp = np.hypot(pts[:, 1], pts[:, 2]) / self._far.ray_length(np.arctan2(np.abs(pts[:, 2]), np.abs(pts[:, 1])))
            k = np.clip(((t + np.pi) / (2 * np.pi) * n_theta).astype(int), 0, n_theta - 1)
            np.maximum.at(s0, k, sp)
        # Neighbouring bins see the body too (it is sampled, not exact): widen by one bin.
        s0 = np.maximum(s0, np.maximum(np.roll(s0, 1), np.roll(s0, -1)))
        return th, np.clip(s0 + 0.03, 0.0, 0.9)

    # -- the vortex between two cells ----------------------------------------------------
    def _gap_midline(self, k, p):
        """Midline m and half-width h (um) of the gap between cells k and k + 1 on the x-lines through p."""
        _, front_trail = cell_flow_surfaces(self.cells[k], p)
        rear_lead, _ = cell_flow_surfaces(self.cells[k + 1], p)
        return 0.5 * (front_trail + rear_lead), 0.5 * (rear_lead - front_trail)

    @staticmethod
    def _loop_centre(pair, p):
        """x (um) of the loops' centre line on the x-lines through p (n, 3)."""
        p = np.asarray(p, dtype=float).reshape(-1, 3)
        _, _, beta = pair.params(np.arctan2(p[:, 2], p[:, 1]))
        return pair.centre_line(beta, 0.5 * (p[:, 1] ** 2 + p[:, 2] ** 2))[0]

    def _pair_vortex(self, k, period_s, n_r=200):
        """The vortex in gap k (loop parameters a_x, w_c, beta per angle), or None if the gap is too short."""
        thetas = -np.pi + 2 * np.pi * np.arange(_N_THETA_PAIR) / _N_THETA_PAIR
        x_mid = float(self._gap_midline(k, np.zeros((1, 3)))[0][0])
        a_x = np.zeros(_N_THETA_PAIR)
        w_c = np.zeros(_N_THETA_PAIR)
        beta = np.zeros((_N_THETA_PAIR, 3))
        for i, th in enumerate(thetas):
            R = float(self._far.ray_length(np.arctan2(abs(np.sin(th)), abs(np.cos(th)))))
            s0 = float(np.interp(th, self._s0_theta, self._s0, period=2 * np.pi))
            # The outermost loop spans w = r^2 / 2 from 0 (it touches the axis) to the
            # start of the wall layer, r = s0 R.
            wc = 0.25 * (s0 * R) ** 2
            rs = np.sqrt(2 * wc * (1 + np.linspace(-1, 1, n_r + 2)[1:-1]))
            pts = np.stack([np.zeros_like(rs), rs * np.cos(th), rs * np.sin(th)], -1)
            w = 0.5 * rs**2
            W = (w - wc) / wc
            m_gap, h = self._gap_midline(k, pts)
            # Centre line x_mid + sigma c(w): c the least-squares cubic (no constant term)
            # through the gap's midline (which is only C^1 where the cup flattens: a kink in
            # the velocity there would cost RK4 its order); sigma = _LOOP_SHEAR, or up to 1
            # where the gap is too short for loops about a less bent line.
            basis = np.stack([w, w * w, w**3], -1)
            coef = np.linalg.lstsq(basis, m_gap - x_mid, rcond=None)[0]
            margin = min(_GAP_MARGIN_UM, 0.25 * float(h[0]))
            best = -np.inf
            for sigma in (_LOOP_SHEAR, 0.5 * (1 + _LOOP_SHEAR), 1.0):
                m = x_mid + sigma * (basis @ coef)
                # Widest loop whose x extent at every r stays `margin` inside the gap.
                room = h - np.abs(m - m_gap) - margin
                ax_s = np.min(room / (1.0 - np.abs(W) ** _LOOP_P) ** (1.0 / _LOOP_P))
                if ax_s > best:
                    best, beta[i] = ax_s, sigma * coef
                if ax_s > 0.5:
                    break
            a_x[i] = best
            w_c[i] = wc
        if not np.all(a_x > 0.1):
            return None
        x_lo = cell_bounds(self.cells[k])[0][0]
        x_hi = cell_bounds(self.cells[k + 1])[0][1]
        pair = _PairVortex(k, x_lo, x_hi, x_mid, thetas, a_x, w_c, beta, period_s)
        return pair

    def _vortex_label(self, pair, p, *, full=False):
        """lam^2 of the loops through the points between the pair's cells, and that selection."""
        sel = (p[..., 0] > pair.x_lo) & (p[..., 0] < pair.x_hi)
        sel[sel] = self._between(pair.index, p[sel])
        q = p[sel]
        y, z = q[:, 1], q[:, 2]
        th = np.arctan2(z, y)
        ax, wc, beta = pair.params(th)
        w = 0.5 * (y * y + z * z)
        X = (q[:, 0] - pair.centre_line(beta, w)[0]) / ax
        W = (w - wc) / wc
        lam2 = (np.abs(X) ** _LOOP_P + np.abs(W) ** _LOOP_P) ** (2.0 / _LOOP_P)
        if full:
            return lam2, sel, q, X, W, ax, wc, beta
        return lam2, sel

    def _vortex(self, pair, p, *, derivatives=False):
        """The vortex's psi (mm/s um^2) at the points; with derivatives also d/dx, d/dr at the selection."""
        p = np.asarray(p, dtype=float)
        shape = p.shape[:-1]
        flat = p.reshape(-1, 3)
        lam2, sel, q, X, W, ax, wc, beta = self._vortex_label(pair, flat, full=True)
        area = _superellipse_area(_LOOP_P) * ax * wc  # (x, w) area of the loop lam = 1
        H = area * lam2
        val, der = pair.phi(H, area * _LAM_TRAP**2, area)
        V = np.zeros(len(flat))
        V[sel] = val
        if not derivatives:
            return (V.reshape(shape),)
        r = np.hypot(q[:, 1], q[:, 2])
        m_r = pair.centre_line(beta, 0.5 * r * r)[1] * r  # d x_c / d r = (d x_c / d w) r
        # lam^2 = (|X|^p + |W|^p)^(2/p): d lam^2 / dX = 2 lam^(2-p) |X|^(p-1) sign(X), same in W.
        p_ = _LOOP_P
        lam = np.sqrt(lam2)
        with np.errstate(divide="ignore", invalid="ignore"):
            f = np.where(lam > 0, 2.0 * lam ** (2.0 - p_), 0.0)
        dX = f * np.abs(X) ** (p_ - 1.0) * np.sign(X)
        dW = f * np.abs(W) ** (p_ - 1.0) * np.sign(W)
        area = _superellipse_area(p_) * ax * wc
        H_x = area * dX / ax
        H_r = area * (dW * r / wc - dX * m_r / ax)
        return V, der * H_x, der * H_r, sel


def follow_comoving(flow, points_um, dt_s, n_steps):
    """Paths of points carried by a flow's co-moving (steady) velocity, classical RK4.

    Parameters
    ----------
    flow : object with ``velocity_comoving(points_um)``
        Co-moving velocity field (mm/s), e.g. :class:`KinematicFlow`.
    points_um : (m, 3) array_like
        Start positions, co-moving (um); not modified.
    dt_s : float
        Step (s).
    n_steps : int

    Returns
    -------
    path : (n_steps + 1, m, 3) ndarray
        Positions (um) at t = 0, dt_s, ..., n_steps dt_s.
    """
    p = np.array(points_um, dtype=float)
    k = _UM_PER_MM * dt_s
    path = [p]
    for _ in range(int(n_steps)):
        k1 = flow.velocity_comoving(p)
        k2 = flow.velocity_comoving(p + 0.5 * k * k1)
        k3 = flow.velocity_comoving(p + 0.5 * k * k2)
        k4 = flow.velocity_comoving(p + k * k3)
        p = p + k / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        path.append(p)
    return np.stack(path)


def advect(flow, points_um, t0_s, t1_s, *, n_steps):
    """Advance tracer positions with classical RK4 (fixed equal steps).

    Parameters
    ----------
    flow : object with ``velocity(points_um, t_s)``
        Lab-frame velocity field (mm/s).
    points_um : (n, 3) ndarray
        Lab positions at ``t0_s`` (um); not modified.
    t0_s, t1_s : float
        Start and end time (s).
    n_steps : int
        RK4 steps (equal sub-steps).

    Returns
    -------
    points : (n, 3) ndarray
        Lab positions at ``t1_s`` (um).
    """
    p = np.array(points_um, dtype=float)
    dt = (t1_s - t0_s) / n_steps
    k = _UM_PER_MM * dt
    t = t0_s
    for _ in range(n_steps):
        k1 = flow.velocity(p, t)
        k2 = flow.velocity(p + 0.5 * k * k1, t + 0.5 * dt)
        k3 = flow.velocity(p + 0.5 * k * k2, t + 0.5 * dt)
        k4 = flow.velocity(p + k * k3, t + dt)
        p = p + k / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        t += dt
    return p
