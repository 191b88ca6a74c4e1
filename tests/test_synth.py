"""ptv.synth physics: the duct flow, the kinematic stand-in near cells, cell bodies.

Every number is checked against an analytic value or a property the construction
guarantees; the tolerances are justified next to each assertion.
"""

import numpy as np
import pytest

from _models import comoving_divergence

from ptv.bim._duct import duct_profile
from ptv.errors import InputError
from ptv.synth import (CellSpec, KinematicFlow, PoiseuilleFlow, cell_axis_extent, cell_sdf, make_scene,
                       period_law_estimate)
from ptv.synth._cells import cell_bounds
from ptv.synth._flow import follow_comoving
from ptv.synth._scene import _build_flow


@pytest.fixture(scope="module")
def pair_flow():
    scene = make_scene("cluster", d_rbc_um=6.0)
    return scene, _build_flow(scene)


@pytest.fixture(scope="module")
def single_flow():
    cell = CellSpec("croissant", x_um=0.0)
    return cell, KinematicFlow([cell], v_rbc_mm_s=2.83)


def test_duct_profile_series_value():
    # The reference value of the 12 x 10 um duct (DESIGN, issue 3), to its 4 digits.
    assert duct_profile(0.0, 0.0) == pytest.approx(2.0886, abs=5e-5)
    # Mean of the profile over the cross-section is the mean velocity: midpoint rule on a
    # 240 x 200 grid, error O(h^2) ~ 1e-4 at the walls' square-root-free profile.
    y = (np.arange(240) + 0.5) / 240 * 12 - 6
    z = (np.arange(200) + 0.5) / 200 * 10 - 5
    u = duct_profile(y[:, None], z[None, :], mean_velocity=3.0)
    assert u.mean() == pytest.approx(3.0, rel=2e-4)


def test_poiseuille_flow_is_the_series():
    rng = np.random.default_rng(0)
    p = rng.uniform([-50, -6, -5], [50, 6, 5], (200, 3))
    u = PoiseuilleFlow(2.0).velocity(p, 0.0)
    assert np.array_equal(u[:, 0], duct_profile(p[:, 1], p[:, 2], mean_velocity=2.0))
    assert np.all(u[:, 1:] == 0)


def test_kinematic_flow_is_duct_poiseuille_far_from_cells(single_flow):
    cell, flow = single_flow
    rng = np.random.default_rng(1)
    # 20 um and more from the cell: G == 1 exactly, so only the spline of the series
    # separates the two.  A bicubic spline's error is O(h^4) times the fourth derivative:
    # with h = 0.05 um and the profile varying on ~1 um scales that is ~1e-5 of the
    # centre-line speed (2.0886 x 2.83 = 5.9 mm/s) at worst.
    p = rng.uniform([25, -5.9, -4.9], [80, 5.9, 4.9], (300, 3))
    u = flow.velocity(p, 0.0)
    exact = duct_profile(p[:, 1], p[:, 2], mean_velocity=2.83)
    assert np.max(np.abs(u[:, 0] - exact)) < 1e-5 * 5.9
    assert np.max(np.abs(u[:, 1:])) == 0.0


def test_axis_approach_is_the_documented_sigmoid(single_flow):
    cell, flow = single_flow
    rear, nose = cell_axis_extent(cell)
    d = np.linspace(0.05, 12.0, 40)
    p = np.stack([nose + d, np.zeros_like(d), np.zeros_like(d)], -1)
    u_rel = flow.velocity_comoving(p)[:, 0]
    # On the axis u_x = (u_duct(0) - v) (1 - exp(-(d / l)^2)), d the distance to the nose
    # along the axis (the psi_far G_r / r term vanishes there like r).  The axis value
    # is taken 1 nm off the axis and the finite-difference gradient term contributes
    # O(r) ~ 1e-3 um x |grad G| ~ 1e-3 of the speed.
    expected = (duct_profile(0.0, 0.0, mean_velocity=2.83) - 2.83) * -np.expm1(-(d / 2.5) ** 2)
    np.testing.assert_allclose(u_rel, expected, atol=5e-3)
    # Sigmoidal: zero at the nose (a stagnation point), monotone, saturating.
    assert abs(u_rel[0]) < 0.01 and np.all(np.diff(u_rel) > 0)


def test_flow_is_divergence_free_near_cells(pair_flow):
    scene, flow = pair_flow
    rng = np.random.default_rng(2)
    c0 = scene.cells[0].x_um
    p = rng.uniform([c0 - 6, -5.5, -4.5], [c0 + 22, 5.5, 4.5], (400, 3))
    p = p[np.hypot(p[:, 1], p[:, 2]) > 0.3]
    div, grad = comoving_divergence(flow, p, h=1e-3)
    # psi-form (u = grad psi x grad theta) is solenoidal by construction; what is left is
    # the error of the nested finite differences (G gradient with h = 1e-4, divergence
    # with 1e-3) and of the bilinear psi_far table, well below 1 % of |grad u|.
    inside = flow.inside_cell(p)
    ok = ~inside & (grad > 1e-6)
    assert np.median(np.abs(div[ok]) / grad[ok]) < 1e-3
    assert np.percentile(np.abs(div[ok]) / grad[ok], 95) < 2e-2


def test_trapped_orbits_have_the_prescribed_period(pair_flow):
    scene, flow = pair_flow
    T = flow.vortex_periods_s[0]
    assert T == pytest.approx(period_law_estimate(6.0, 3.64), rel=1e-9)
    pair = flow._pairs[0]
    rng = np.random.default_rng(3)
    cand = rng.uniform([pair.x_lo, -6, -5], [pair.x_hi, 6, 5], (300, 3))
    seeds = cand[flow.trapped(cand)][:8]
    assert len(seeds) == 8
    n = 300
    dt = 1.3 * T / n
    traj = follow_comoving(flow, seeds, dt, n)
    # Tracers keep theta (u_theta = 0): measure the return time to the seed in the
    # meridional half-plane (x, r).
    r = np.hypot(traj[..., 1], traj[..., 2])
    d2 = (traj[..., 0] - traj[0, :, 0]) ** 2 + (r - r[0]) ** 2
    periods = []
    for j in range(len(seeds)):
        k = int(np.argmin(d2[n // 3:, j])) + n // 3  # past the first third: the tracer has left
        assert 0 < k < n
        a_, b_, c_ = d2[k - 1, j], d2[k, j], d2[k + 1, j]
        shift = 0.5 * (a_ - c_) / (a_ - 2 * b_ + c_)  # parabolic refinement of the minimum
        periods.append((k + shift) * dt)
        # The orbit closes: the interpolated closest return is within 0.02 um (steps are
        # ~0.05 um long, so the sampled minimum alone could be 0.03 um off a closed loop).
        d2_min = b_ - (a_ - c_) ** 2 / (8 * (a_ - 2 * b_ + c_))
        assert np.sqrt(max(d2_min, 0.0)) < 0.02
        assert np.ptp(traj[:, j, 0]) < 10.0
    # The trapped loops are level sets of psi = -(enclosed (x, r^2/2) area) / T: their period
    # is T exactly; RK4 with 230 steps per orbit and the parabolic refinement of the
    # closest return (sampled every ~0.05 um) leave ~1e-4.  Allow 2e-3.
    np.testing.assert_allclose(np.array(periods) / T, 1.0, atol=2e-3)


def test_no_tracer_enters_a_cell(pair_flow):
    scene, flow = pair_flow
    rng = np.random.default_rng(4)
    c0, c1 = scene.cells[0].x_um, scene.cells[1].x_um
    # Seeds all around and between the cells, started close to the bodies.
    p = rng.uniform([c0 - 8, -5.8, -4.8], [c1 + 8, 5.8, 4.8], (600, 3))
    p = p[~flow.inside_cell(p)]
    dist = np.min([cell_sdf(c, p) for c in scene.cells], axis=0)
    p = p[dist < 1.5][:120]
    traj = follow_comoving(flow, p, 2e-5, 250)  # 5 ms, 0.02 ms steps
    inside = np.zeros(traj.shape[:2], bool)
    for c in scene.cells:
        inside |= cell_sdf(c, traj) < 0
    assert not inside.any()


def _psi_maxima(flow, x0, x1, th):
    """Interior local maxima of psi in the half-plane theta (co-moving x, r)."""
    from scipy import ndimage

    R = flow._far.ray_length(np.arctan2(abs(np.sin(th)), abs(np.cos(th))))
    xs, rs = np.linspace(x0, x1, 121), np.linspace(0, R, 81)
    X, Rr = np.meshgrid(xs, rs, indexing="ij")
    psi = flow.stream_function(np.stack([X, Rr * np.cos(th), Rr * np.sin(th)], -1))
    peak = (psi == ndimage.maximum_filter(psi, size=7)) & (psi > 0)
    peak[[0, -1], :] = peak[:, [0, -1]] = False
    return [(xs[i], rs[j]) for i, j in zip(*np.nonzero(peak))]


def test_slipper_has_a_rear_recirculation():
    scene = make_scene("slipper", cell_x_um=0.0)
    cell = scene.cells[0]
    (x0, x1), _, _ = cell_bounds(cell)
    flow = _build_flow(scene)
    plain = KinematicFlow(scene.cells, v_rbc_mm_s=scene.v_rbc_mm_s, rear_vortex=0.0)
    # Closed streamlines need an interior maximum of psi: behind the slipper with the
    # rear vortex, none without it.
    peaks = _psi_maxima(flow, x0 - 10, x0, 0.0)
    assert len(peaks) == 1 and not _psi_maxima(plain, x0 - 10, x0, 0.0)
    xc, rc = peaks[0]
    assert x0 - 6 < xc < x0  # just behind the tail
    # Tracers seeded near the centre circulate: their co-moving x velocity changes sign
    # (twice per turn) and they stay near the centre; without the vortex they do not.
    seeds = np.array([[xc + 0.25, rc, 0.0], [xc, rc + 0.2, 0.0]])
    traj = follow_comoving(flow, seeds, 2e-5, 400)
    for j in range(len(seeds)):
        vx = np.diff(traj[:, j, 0])
        assert np.count_nonzero(np.diff(np.sign(vx)) != 0) >= 2
        assert np.max(np.hypot(traj[:, j, 0] - xc, traj[:, j, 1] - rc)) < 1.5
    traj = follow_comoving(plain, seeds, 2e-5, 400)
    assert np.all(np.hypot(traj[-1, :, 0] - xc, traj[-1, :, 1] - rc) > 1.5)


def test_cluster_gap_is_d_rbc_nose_to_rear():
    for d in (5.0, 7.5, 10.0):
        scene = make_scene("cluster", d_rbc_um=d)
        trail, lead = scene.cells
        # DESIGN: on the axis, from the nose of the trailing cell to the rear surface of
        # the leading cell (bisection to 1e-6 um).
        assert cell_axis_extent(lead)[0] - cell_axis_extent(trail)[1] == pytest.approx(d, abs=1e-5)
        assert scene.gaps_um()[0] == pytest.approx(d, abs=1e-5)


def test_period_law_estimate_matches_eq1():
    # Eq. (1) with theta = (a - b)/(a + b) (supplement), a = 3, b = d/2, v_t at 4.7 mm/s = 0.664.
    d, a = 8.0, 3.0
    b = d / 2
    th = (a - b) / (a + b)
    expected = np.pi * (a + b) * (1 + th**2 / 4) / 0.664e3
    assert period_law_estimate(d, 4.7) == pytest.approx(expected, rel=1e-12)


def test_bad_scene_input_raises_input_error():
    with pytest.raises(InputError):
        make_scene("tumbler")
    with pytest.raises(InputError):
        make_scene("croissant", no_such_option=1)
    with pytest.raises(InputError):
        make_scene("cluster", d_rbc_um=-1.0)
    with pytest.raises(InputError):
        _ = CellSpec("croissant", y_um=4.0)  # constructing is fine ...
        KinematicFlow([CellSpec("croissant", y_um=4.0)], v_rbc_mm_s=1.0)  # ... touching a wall is not
    with pytest.raises(InputError):
        CellSpec("discocyte")


def test_frozen_flow_carries_a_snapshot_with_the_cells(single_flow):
    from ptv.synth import FrozenFlow

    cell, flow = single_flow
    frozen = FrozenFlow(lambda p: flow.velocity(p, 0.0), 2.83)
    rng = np.random.default_rng(5)
    p = rng.uniform([-10, -5, -4], [30, 5, 4], (50, 3))
    t = 3e-3
    # The kinematic flow is steady in the cells' frame, so its t = 0 snapshot carried at
    # v_RBC is the same field at any time (to rounding).
    np.testing.assert_allclose(frozen.velocity(p, t), flow.velocity(p, t), rtol=1e-12, atol=1e-12)
    assert frozen.frame_velocity_mm_s() == 2.83


@pytest.mark.parametrize("exact", [False, True])
def test_camera_noise_model_and_clipping(exact):
    from ptv.synth import Camera
    from ptv.synth._optics import digitize

    cam = Camera(bit_depth=16, background_e=2000.0, gain_adu_per_e=1.0, read_noise_e=8.0, exact_poisson=exact)
    rng = np.random.default_rng(6)
    for mu in (30.0, 2000.0):  # the Poisson branch and (exact=False) the Gaussian branch
        img = digitize(np.full((200, 200), mu), cam, rng).astype(float)
        n = img.size
        # Mean mu (rounding adds no bias); variance mu + read^2 + 1/12 (rounding).  Standard
        # errors: sqrt(var / n) for the mean, var sqrt(2 / n) for the variance; allow 5.
        var = mu + 64.0 + 1 / 12
        assert img.mean() == pytest.approx(mu, abs=5 * np.sqrt(var / n))
        assert img.var() == pytest.approx(var, abs=5 * var * np.sqrt(2 / n))
    # 8-bit output clips at 255 and at 0.
    cam8 = Camera(bit_depth=8, background_e=2000.0, exact_poisson=exact)
    out = digitize(np.array([[0.0, 1e6]]), cam8, rng)
    assert out.dtype == np.uint8 and out[0, 1] == 255 and out[0, 0] <= 2
