"""Membrane mechanics (ptv.bim._membrane): Skalak / neo-Hookean tensions element by
element against the exact laws, forces against finite differences of the energy,
and the Juelicher-Voronoi bending on shapes of known curvature."""

import numpy as np
import pytest

from ptv.bim import Membrane, sphere, biconcave
from ptv.bim._membrane import MembraneMechanics, topology
from ptv.errors import InputError


def _patch(n=6, L=2.0):
    """Flat square patch [0, L]^2 in the plane z = 0, two triangles per grid square."""
    g = np.linspace(0, L, n + 1)
    xx, yy = np.meshgrid(g, g, indexing="ij")
    v = np.stack([xx.ravel(), yy.ravel(), np.zeros(xx.size)], 1)
    idx = np.arange(v.shape[0]).reshape(n + 1, n + 1)
    t = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = idx[i, j], idx[i + 1, j], idx[i + 1, j + 1], idx[i, j + 1]
            t += [(a, b, c), (a, c, d)]
    return v, np.array(t)


def _edge_forces(mm, v, l1, l2, L):
    x = v * np.array([l1, l2, 1.0])
    f = mm.elastic_forces(x)
    right = np.isclose(v[:, 0], L)
    top = np.isclose(v[:, 1], L)
    # The membrane pulls its boundary inwards: the force the rest of the patch exerts
    # on the right edge is -T1 x (current edge length) along x.
    return -f[right, 0].sum() / (l2 * L), -f[top, 1].sum() / (l1 * L), x


def skalak_T(l1, l2, G, C):
    """Principal Cauchy tension T1 of Skalak's law (module docstring)."""
    return G * l1 / l2 * (l1 ** 2 - 1 + C * l2 ** 2 * (l1 ** 2 * l2 ** 2 - 1))


@pytest.mark.parametrize("lam", [0.8, 1.1, 1.5])
def test_skalak_plane_strain_and_equibiaxial_tensions_exact(lam):
    v, t = _patch()
    G, K = 5.0, 55.0
    C = 0.5 * (K / G - 1)
    mm = MembraneMechanics(v, t, shear_modulus=G, area_modulus=K, closed=False)
    T1, T2, x = _edge_forces(mm, v, lam, 1.0, 2.0)
    # Plane strain: T1 = G lam (lam^2 - 1)(1 + C), T2 = G C lam (lam^2 - 1); a uniform
    # strain is represented exactly by linear triangles: round-off only.
    assert T1 == pytest.approx(G * lam * (lam ** 2 - 1) * (1 + C), rel=1e-10)
    assert T2 == pytest.approx(G * C * lam * (lam ** 2 - 1), rel=1e-10)
    assert T1 == pytest.approx(skalak_T(lam, 1.0, G, C), rel=1e-10)
    T1, T2, x = _edge_forces(mm, v, lam, lam, 2.0)
    T = G * (lam ** 2 - 1) * (1 + C * lam ** 2 * (lam ** 2 + 1))
    assert T1 == pytest.approx(T, rel=1e-10) and T2 == pytest.approx(T, rel=1e-10)
    # Energy: W L^2 with I1 = 2 lam^2 - 2, I2 = lam^4 - 1.
    I1, I2 = 2 * lam ** 2 - 2, lam ** 4 - 1
    W = G / 4 * (I1 ** 2 + 2 * I1 - 2 * I2 + C * I2 ** 2)
    assert mm.elastic_energy(x) == pytest.approx(4.0 * W, rel=1e-12)


def test_skalak_uniaxial_general_and_rotated_patch():
    v, t = _patch(n=4, L=1.0)
    G, K = 3.0, 9.0
    C = 0.5 * (K / G - 1)
    mm = MembraneMechanics(v, t, shear_modulus=G, area_modulus=K, closed=False)
    T1, T2, _ = _edge_forces(mm, v, 1.3, 0.9, 1.0)
    assert T1 == pytest.approx(skalak_T(1.3, 0.9, G, C), rel=1e-10)
    assert T2 == pytest.approx(skalak_T(0.9, 1.3, G, C), rel=1e-10)
    # Rotating the deformed patch in 3-D rotates the forces (frame indifference).
    x = v * np.array([1.3, 0.9, 1.0])
    th = 0.7
    R = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]]) @ \
        np.array([[np.cos(1.1), 0, np.sin(1.1)], [0, 1, 0], [-np.sin(1.1), 0, np.cos(1.1)]])
    np.testing.assert_allclose(mm.elastic_forces(x @ R.T), mm.elastic_forces(x) @ R.T, atol=1e-11)


def test_neo_hookean_tension():
    v, t = _patch(n=3, L=1.0)
    G = 2.0
    mm = MembraneMechanics(v, t, shear_modulus=G, law="neo-hookean", closed=False)
    l1, l2 = 1.4, 1.1
    T1, T2, _ = _edge_forces(mm, v, l1, l2, 1.0)
    J = l1 * l2
    # T1 = G / J (l1^2 - 1 / J^2)  (Barthes-Biesel et al. 2002).
    assert T1 == pytest.approx(G / J * (l1 ** 2 - 1 / J ** 2), rel=1e-10)
    assert T2 == pytest.approx(G / J * (l2 ** 2 - 1 / J ** 2), rel=1e-10)


@pytest.mark.parametrize("law", ["skalak", "neo-hookean"])
def test_forces_are_minus_energy_gradient(law):
    s = biconcave(element_size_um=1.5)
    X = s.vertices
    mm = MembraneMechanics(X, s.triangles, shear_modulus=5, area_modulus=50, bending_modulus=0.3,
                           spontaneous_curvature=0.2, law=law)
    rng = np.random.default_rng(0)
    x = X * 1.05 + 0.05 * rng.standard_normal(X.shape)
    sel = np.arange(0, len(x), 9)
    for E, F in ((mm.elastic_energy, mm.elastic_forces), (mm.bending_energy, mm.bending_forces)):
        f = F(x)
        fd = np.zeros((len(sel), 3))
        h = 1e-6
        for k, i in enumerate(sel):
            for d in range(3):
                xp = x.copy(); xp[i, d] += h
                xm = x.copy(); xm[i, d] -= h
                fd[k, d] = -(E(xp) - E(xm)) / (2 * h)
        # Central differences with h = 1e-6 um: truncation ~h^2 f''' and round-off
        # ~1e-16 E / h; both well below 1e-6 of the largest force.
        assert np.abs(f[sel] - fd).max() < 1e-6 * np.abs(fd).max()
        # Internal forces: no net force, no net torque.
        assert np.abs(f.sum(0)).max() < 1e-10 * np.abs(f).max() * len(f)
        assert np.abs(np.cross(x, f).sum(0)).max() < 1e-9 * np.abs(f).max() * len(f)


@pytest.mark.parametrize("lam", [0.8, 1.5])
def test_vertex_area_law_same_tensions_exact_gradient(lam):
    """Skalak's area term on the vertex rings (Membrane(area_law="vertex")): every
    uniform strain gives every ring the triangles' dilatation, so the tensions and the
    energy are the per-triangle law's to round-off; the forces are the exact gradient."""
    v, t = _patch()
    G, K = 5.0, 55.0
    C = 0.5 * (K / G - 1)
    mm = MembraneMechanics(v, t, shear_modulus=G, area_modulus=K, closed=False, area_law="vertex")
    mt = MembraneMechanics(v, t, shear_modulus=G, area_modulus=K, closed=False)
    T1, T2, x = _edge_forces(mm, v, lam, 1.0, 2.0)
    assert T1 == pytest.approx(G * lam * (lam ** 2 - 1) * (1 + C), rel=1e-10)
    assert T2 == pytest.approx(G * C * lam * (lam ** 2 - 1), rel=1e-10)
    T1, T2, x = _edge_forces(mm, v, lam, 0.9, 2.0)
    assert T1 == pytest.approx(skalak_T(lam, 0.9, G, C), rel=1e-10)
    assert T2 == pytest.approx(skalak_T(0.9, lam, G, C), rel=1e-10)
    assert mm.elastic_energy(x) == pytest.approx(mt.elastic_energy(x), rel=1e-12)
    # A non-uniform strain: the two laws differ (the area term is placed differently),
    # and the vertex law's forces are -dE/dx to central-difference accuracy.
    s = biconcave(element_size_um=1.5)
    X = s.vertices
    mv = MembraneMechanics(X, s.triangles, shear_modulus=5, area_modulus=500, area_law="vertex")
    mt = MembraneMechanics(X, s.triangles, shear_modulus=5, area_modulus=500)
    assert np.abs(mv.elastic_forces(X)).max() < 1e-10          # the rest shape is stress-free
    rng = np.random.default_rng(3)
    x = X * 1.02 + 0.04 * rng.standard_normal(X.shape)
    assert abs(mv.elastic_energy(x) / mt.elastic_energy(x) - 1) > 1e-3
    f = mv.elastic_forces(x)
    sel = np.arange(0, len(x), 7)
    fd = np.zeros((len(sel), 3))
    h = 1e-6
    for k, i in enumerate(sel):
        for d in range(3):
            xp = x.copy(); xp[i, d] += h
            xm = x.copy(); xm[i, d] -= h
            fd[k, d] = -(mv.elastic_energy(xp) - mv.elastic_energy(xm)) / (2 * h)
    # Central differences, h = 1e-6 um: as in test_forces_are_minus_energy_gradient.
    assert np.abs(f[sel] - fd).max() < 1e-6 * np.abs(fd).max()
    assert np.abs(f.sum(0)).max() < 1e-10 * np.abs(f).max() * len(f)
    assert np.abs(np.cross(x, f).sum(0)).max() < 1e-9 * np.abs(f).max() * len(f)
    with pytest.raises(InputError, match="area_law"):
        Membrane(area_law="edge")


def _stiff_modes(law, X, t, G, K, threshold):
    """Eigenvalues above ``threshold`` of the stress-free membrane's elastic Hessian
    (central differences of the exact forces; the vertex law's own, not
    ``elastic_hessian``'s triangle-law approximation)."""
    mm = MembraneMechanics(X, t, shear_modulus=G, area_modulus=K, area_law=law)
    n, eps = len(X), 1e-6
    H = np.zeros((3 * n, 3 * n))
    for i in range(n):
        for d in range(3):
            xp = X.copy(); xp[i, d] += eps
            xm = X.copy(); xm[i, d] -= eps
            H[:, 3 * i + d] = -(mm.elastic_forces(xp) - mm.elastic_forces(xm)).ravel() / (2 * eps)
    return int((np.linalg.eigvalsh(0.5 * (H + H.T)) > threshold).sum())


def test_vertex_area_law_leaves_triangle_area_modes_to_the_shear_modulus():
    """Why area_law="vertex" does not remove the area checkerboard (docs/bim.md, "The
    vertex area law does not remove the folds"): the triangle law makes every one of
    the m triangle areas stiff (K_a), the vertex law only the n ring areas (n - 1
    independent ones on this mesh), so about n patterns of triangle areas more are
    held by G_s alone."""
    s = sphere(1.0, element_size_um=0.5)
    X, t = s.vertices, s.triangles
    n, m = len(X), len(t)
    # K_a / G_s = 1e6 separates the two families: measured on this 92-vertex mesh,
    # the stiff eigenvalues are >= 7.2e3 (triangle law) / 2.3e4 (vertex law), the
    # soft ones <= 8.9 (shear); 300 lies in the gap of both, a factor > 20 from each side.
    assert _stiff_modes("triangle", X, t, 1.0, 1e6, 300.0) == m
    assert _stiff_modes("vertex", X, t, 1.0, 1e6, 300.0) == n - 1


def test_reference_shape_is_stress_free_and_rigid_motion_costs_nothing():
    s = biconcave(element_size_um=1.2)
    mm = MembraneMechanics(s.vertices, s.triangles, shear_modulus=5, area_modulus=500)
    assert np.abs(mm.elastic_forces(s.vertices)).max() < 1e-10
    th = 0.4
    R = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    x = s.vertices @ R.T + [3.0, -1.0, 2.0]
    assert mm.elastic_energy(x) < 1e-20
    assert np.abs(mm.elastic_forces(x)).max() < 1e-10


def _vertex_areas(x, t):
    p = x[t]
    At = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    A = np.zeros(len(x))
    np.add.at(A, t.ravel(), np.repeat(At / 3, 3))
    return A


def test_sphere_curvature_energy_and_vanishing_bending_force():
    R, kappa = 2.0, 1.0
    prev = None
    for h in (0.8, 0.4, 0.2):
        s = sphere(R, element_size_um=h)
        mm = MembraneMechanics(s.vertices, s.triangles, shear_modulus=1, area_modulus=3, bending_modulus=kappa)
        H = mm.mean_curvature(s.vertices)
        # Measured largest errors 2.4 / 0.66 / 0.17 % (h^2): allow 3 %, 1 %, 0.25 %.
        assert np.abs(H * R - 1).max() < {0.8: 0.03, 0.4: 0.01, 0.2: 0.0025}[h]
        # Helfrich energy of any sphere at c0 = 0: 8 pi kappa (measured 1.1 / 0.28 / 0.07 %).
        assert mm.bending_energy(s.vertices) == pytest.approx(8 * np.pi * kappa, rel={0.8: 0.015, 0.4: 0.004,
                                                                                      0.2: 0.001}[h])
        f = np.linalg.norm(mm.bending_forces(s.vertices), axis=1) / _vertex_areas(s.vertices, s.triangles)
        fmax = f.max() * R ** 3 / kappa
        # The continuum force vanishes; the discrete residual (units kappa / R^3)
        # falls with refinement (measured largest 0.36 / 0.28 / 0.18).
        assert fmax < 0.4
        if prev is not None:
            assert fmax < 0.9 * prev
        prev = fmax
    # A sphere whose spontaneous curvature matches it (2H = c0 = 2/R) has no energy.
    mm = MembraneMechanics(s.vertices, s.triangles, shear_modulus=1, area_modulus=3, bending_modulus=kappa,
                           spontaneous_curvature=2 / R)
    assert mm.bending_energy(s.vertices) < 1e-3 * 8 * np.pi * kappa


def _torus(R, r, n_phi, n_theta):
    """Torus around z, major radius R, tube radius r; outward normals."""
    th = 2 * np.pi * np.arange(n_theta) / n_theta      # around the z axis
    ph = 2 * np.pi * np.arange(n_phi) / n_phi          # around the tube
    T, P = np.meshgrid(th, ph, indexing="ij")
    rho = R + r * np.cos(P)
    v = np.stack([rho * np.cos(T), rho * np.sin(T), r * np.sin(P)], -1).reshape(-1, 3)
    idx = np.arange(n_theta * n_phi).reshape(n_theta, n_phi)
    t = []
    for i in range(n_theta):
        for j in range(n_phi):
            a, b = idx[i, j], idx[(i + 1) % n_theta, j]
            c, d = idx[(i + 1) % n_theta, (j + 1) % n_phi], idx[i, (j + 1) % n_phi]
            t += [(a, b, c), (a, c, d)]
    t = np.array(t)
    p = v[t]
    nrm = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    cen = p.mean(1)
    axis_pt = np.stack([R * cen[:, 0] / np.hypot(cen[:, 0], cen[:, 1]),
                        R * cen[:, 1] / np.hypot(cen[:, 0], cen[:, 1]), 0 * cen[:, 0]], 1)
    if np.einsum("md,md->", nrm, cen - axis_pt) < 0:
        t = t[:, ::-1]
    return v, t, P.ravel()


def test_torus_mean_curvature_both_signs():
    # A torus has convex (outer) and saddle (inner) regions; with R = 1.6 r the inner
    # equator has H < 0 and with R >> r it is locally a cylinder, H -> 1 / (2 r).
    R, r = 1.6, 1.0
    v, t, ph = _torus(R, r, 64, 112)
    mm = MembraneMechanics(v, t, shear_modulus=1, area_modulus=3, bending_modulus=1)
    H = mm.mean_curvature(v)
    exact = (R + 2 * r * np.cos(ph)) / (2 * r * (R + r * np.cos(ph)))
    # Edges ~0.1 um: O(h^2) error, measured 0.24 % of max |H|.
    assert np.abs(H - exact).max() < 5e-3 * np.abs(exact).max()
    assert H.min() < 0 < H.max()
    v, t, ph = _torus(40.0, 1.0, 40, 1600)
    H = MembraneMechanics(v, t, shear_modulus=1, area_modulus=3, bending_modulus=1).mean_curvature(v)
    # Locally a cylinder of radius 1: H = 1/2 up to the r / R = 2.5 % curvature of the
    # axis; against the exact torus value measured 5.5e-4 (edges 0.16 um).
    assert np.abs(H - 0.5).max() < 0.5 * 0.05
    exact = (40 + 2 * np.cos(ph)) / (2 * (40 + np.cos(ph)))
    assert np.abs(H - exact).max() < 2e-3


def test_bad_membranes_and_meshes():
    with pytest.raises(InputError):
        Membrane(shear_modulus_uN_m=0)
    with pytest.raises(InputError):
        Membrane(area_modulus_uN_m=-1)
    with pytest.raises(InputError):
        Membrane(bending_modulus_J=-1e-19)
    with pytest.raises(InputError):
        Membrane(viscosity_ratio=0.0)
    s = sphere(1.0, element_size_um=0.6)
    t = np.array(s.triangles)
    with pytest.raises(InputError, match="closed"):
        topology(t[1:], len(s.vertices))
    bad = t.copy()
    bad[0] = bad[0][::-1]
    with pytest.raises(InputError, match="oriented"):
        topology(bad, len(s.vertices))
    with pytest.raises(InputError, match="outward"):
        MembraneMechanics(s.vertices, t[:, ::-1], shear_modulus=1, area_modulus=3)
    m = Membrane()
    # Defaults: a healthy red cell (docstring sources).
    assert m.shear_modulus_uN_m == 5.0 and m.bending_modulus_J == 3e-19 and m.viscosity_ratio == 1.0
