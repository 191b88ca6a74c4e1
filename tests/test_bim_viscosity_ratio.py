"""Elastic cells at a viscosity ratio lambda != 1: the double layer of the velocity
jump (ptv/bim/_double_layer.py) against exact results (coarse meshes, fast)."""

import numpy as np
import pytest

from ptv import bim
from ptv.bim import _double_layer as DL
from ptv.bim import _elastic as E
from ptv.errors import InputError

E_SHEAR = np.array([[0, 0.5, 0], [0.5, 0, 0], [0, 0, 0]])    # rate of strain of u = (y, 0, 0)
W_SHEAR = np.array([[0, 0.5, 0], [-0.5, 0, 0], [0, 0, 0]])   # its rotation: u = (E + W) x


def _free_sphere(lam, h=0.35, shear=1000.0):
    s = bim.sphere(1.0, element_size_um=h)
    mem = bim.Membrane(shear_modulus_uN_m=1.0, area_modulus_uN_m=3.0, bending_modulus_J=0.0, viscosity_ratio=lam)
    cell = bim.Cell(s, membrane=mem, reference_shape=s)     # stress-free: no membrane load
    scene = bim.Scene([cell], viscosity_mpa_s=1.0, shear_rate_1_s=shear)
    return s, cell, scene, E.ElasticFlow(scene, [E.make_mechanics(s, s, mem)])


@pytest.mark.parametrize("lam", [0.2, 1.0, 5.0])
def test_spherical_drop_in_shear_moves_as_taylors_solution(lam):
    # A load-free sphere (a spherical drop) in u = (gamma y, 0, 0): the exact surface
    # velocity is W x + 5 / (2 lambda + 3) E x (rotation with the vorticity, the
    # strain reduced by the inner viscosity; Taylor 1932, derived again for these
    # tests by matching Lamb's interior and exterior solutions: the exterior
    # disturbance P phi x / r^5 + Q (E x / r^5 - 5/2 phi x / r^7), phi = x.E.x, with
    # P = 5 (1 - lambda)/(2 lambda + 3), Q = 2 (1 - lambda)/(2 lambda + 3)), whose
    # normal part is the initial deformation rate 5/(2 lambda + 3) of Taylor's drop.
    s, _, _, flow = _free_sphere(lam)
    V = np.array(s.vertices, float)
    u = flow.solve([V])[0][0]
    exact = V @ W_SHEAR.T + 5 / (2 * lam + 3) * V @ E_SHEAR.T
    # 162 vertices: measured 0.46 % (lambda 0.2) and 0.27 % (5) of the largest
    # velocity, the flat mesh's error (the single layer's is 1.2 % at this h,
    # docs/bim.md); lambda = 1 is exact (no load, the drop is transparent).
    tol = 1e-12 if lam == 1.0 else 8e-3
    assert np.abs(u - exact).max() < tol * np.abs(exact).max()


def test_strain_coefficient_converges_with_the_mesh():
    # The strain part alone (rotation is exact by construction: each cell's rigid
    # motion is taken analytically), lambda = 5: 5/13 of E x; the error falls with h
    # (measured 1.6 / 0.98 / 0.73 % at 92 / 162 / 252 vertices, about h^1.2).
    errs = []
    for h in (0.5, 0.35, 0.25):
        s = bim.sphere(1.0, element_size_um=h)
        V = np.ascontiguousarray(s.vertices, float)
        V = V / np.linalg.norm(V, axis=1, keepdims=True)
        A, _ = DL.surface_matrix([V], [np.asarray(s.triangles)], [5.0])
        u = np.linalg.solve(A, (V @ E_SHEAR.T).ravel()).reshape(-1, 3)
        ex = 5 / 13 * V @ E_SHEAR.T
        errs.append(np.abs(u - ex).max() / np.abs(ex).max())
    assert errs[0] > errs[1] > errs[2]
    assert errs[2] < 0.01


def test_rigid_motions_are_exact_at_every_ratio_with_a_wall(monkeypatch):
    # The identity behind "a steady croissant is the same at every viscosity ratio"
    # (docs/bim.md): if the ratio-1 velocity is a rigid motion, the double layer
    # returns it unchanged, on the membrane (PV D[U] = 4 pi U) and at the wall (0
    # outside the cell), here for a croissant in the duct with a translation and a
    # rotation: round-off.
    shape = bim.croissant(element_size_um=1.2)
    cell = bim.Cell(shape, membrane=bim.Membrane(viscosity_ratio=5.0))
    ch = bim.Channel.rectangular(12, 10)
    scene = bim.Scene([cell], channel=ch, mean_velocity_mm_s=1.0)
    x = np.array(shape.vertices, float)

    wall = ch.wall_nodes(x[:, 0].min(), x[:, 0].max(), 1.8, 2e-3)
    flow = E.ElasticFlow(scene, [E.make_mechanics(shape, shape, cell.membrane)], wall, float(x.mean(0)[0]))
    rigid = np.array([1.3, -0.2, 0.1]) + np.cross([0.05, 0.02, -0.1], x - x.mean(0))
    qw = np.zeros((flow.n_wall, 3))
    v, dq = flow._double_layer([x], rigid.copy(), wall, qw, np.array([0, len(x)]))
    assert np.abs(v - rigid).max() < 1e-12 * np.abs(rigid).max()
    assert np.abs(dq).max() < 1e-10
    # ... while a non-rigid velocity changes (the operator is not the identity).
    wavy = rigid + 0.1 * np.sin(x[:, [1, 2, 0]])
    v2, _ = flow._double_layer([x], wavy.copy(), wall, qw, np.array([0, len(x)]))
    assert np.abs(v2 - wavy).max() > 1e-3
    # An unconverged wall iteration says so.
    monkeypatch.setattr(E, "WALL_DL_MAX_ITER", 1)
    monkeypatch.setattr(E, "WALL_DL_TOL", 0.0)
    with pytest.warns(bim.ResolutionWarning, match="did not converge"):
        flow._double_layer([x], wavy.copy(), wall, qw, np.array([0, len(x)]))



def test_field_of_a_drop_inside_and_outside():
    # The settled state's field (ElasticSolution.velocity) of the spherical drop at
    # lambda = 5 against the exact solution above: outside Ex + Wx + the disturbance,
    # inside 5/13 E x + W x (a uniform strain); a run of one tiny step (the sphere
    # moves by 1e-6 of its radius).
    lam = 5.0
    _, cell, scene, _ = _free_sphere(lam, h=0.35)
    r = bim.settle(scene, duration_s=1e-9)
    assert r
    P, Q = 5 * (1 - lam) / (2 * lam + 3), 2 * (1 - lam) / (2 * lam + 3)
    pts = np.array([[1.6, 0.4, 0.3], [0.3, -2.0, 0.5], [0.2, 0.3, -0.1], [-0.35, 0.1, 0.25]])
    u = r.solution.velocity(pts)
    for p, up in zip(pts, u):
        rr = np.linalg.norm(p)
        phi = p @ E_SHEAR @ p
        if rr > 1:
            ex = E_SHEAR @ p + W_SHEAR @ p + P * phi * p / rr ** 5 + Q * (E_SHEAR @ p / rr ** 5 - 2.5 * phi * p / rr ** 7)
        else:
            ex = 5 / (2 * lam + 3) * E_SHEAR @ p + W_SHEAR @ p
        # Velocities in mm/s (gamma = 1000/s, um): 1 = gamma x 1 um.  The flat mesh's
        # error at 162 vertices: measured 0.4-3.2e-3 (outside at r = 1.6-2.1: 3.2e-3,
        # 1.4e-3; inside: 7e-4, 4e-4); bound 2.5 x the largest.
        assert np.abs(up - ex).max() < 8e-3


def test_settle_at_ratio_5_is_stable_and_slower_to_relax():
    # The stretched capsule of test_bim_settle relaxing at rest for 4 ms (4 steps of
    # 1 ms, the semi-implicit step): the inner viscosity slows the relaxation (for a
    # drop's ellipsoidal mode the rate falls 2.75-fold from lambda 1 to 5, Taylor's
    # 40 (lambda + 1) / ((2 lambda + 3)(19 lambda + 16)); here a mix of modes), the
    # volume is kept, the run is stable.  Measured spread of the radii: 0.0437 at the
    # start, 0.0181 (lambda 1) and 0.0266 (lambda 5): log-decrements 0.88 and 0.50.
    from tests.test_bim_settle import _perturbed_capsule

    out = {}
    for lam in (1.0, 5.0):
        cell, ref = _perturbed_capsule()
        m = cell.membrane
        cell = bim.Cell(cell.shape, membrane=bim.Membrane(m.shear_modulus_uN_m, m.area_modulus_uN_m,
                                                          m.bending_modulus_J, viscosity_ratio=lam),
                        reference_shape=ref)
        r = bim.settle(bim.Scene([cell], viscosity_mpa_s=1.0), duration_s=4e-3)
        assert r and np.all(np.isfinite(r.shapes[0].vertices))
        x = r.shapes[0].vertices
        out[lam] = np.linalg.norm(x - x.mean(0), axis=1).std()
        assert np.ptp(r.history.volume_um3) < 1e-6 * r.history.volume_um3.iloc[0]
    x0 = cell.shape.vertices
    s0 = np.linalg.norm(x0 - x0.mean(0), axis=1).std()
    # Both relax; lambda = 5 decays at least 1.3 x slower (measured 1.76 x).
    assert out[1.0] < out[5.0] < s0
    assert np.log(s0 / out[1.0]) > 1.3 * np.log(s0 / out[5.0])


def test_bad_viscosity_ratio():
    for bad in (0.0, -1.0, float("nan")):
        with pytest.raises(InputError):
            bim.Membrane(viscosity_ratio=bad)
    assert bim.Membrane(viscosity_ratio=5.0).viscosity_ratio == 5.0
