"""Virtual tracers and plane fields of ptv.bim against the Stokes flow past a sphere."""

import numpy as np
import pytest

from ptv import bim
from ptv.errors import InputError


@pytest.fixture(scope="module")
def moving_sphere():
    sc = bim.Scene([bim.Cell(bim.sphere(1.0), velocity_mm_s=(1.0, 0.0, 0.0))], viscosity_mpa_s=1.2)
    return bim.solve(sc, element_size_um=0.4)


def _stream_function(x, y, z, a=1.0):
    """Stokes stream function (up to a constant factor) of uniform flow past a sphere."""
    r = np.sqrt(x ** 2 + y ** 2 + z ** 2)
    return (y ** 2 + z ** 2) * (1 - 1.5 * a / r + 0.5 * a ** 3 / r ** 3)


def test_comoving_tracers_follow_stokes_streamlines(moving_sphere):
    seeds = np.array([[3.0, 0.8, 0.0], [3.0, 0.0, 1.0], [3.0, 1.0, 1.0]])
    tr = moving_sphere.trace(seeds, 0.012, n_samples=80)
    assert list(tr.columns) == ["seed", "t_s", "x_um", "y_um", "z_um"]
    for k, g in tr.groupby("seed"):
        psi = _stream_function(g.x_um.to_numpy(), g.y_um.to_numpy(), g.z_um.to_numpy())
        # The stream function is conserved along the exact paths; the mesh (0.3% in
        # velocity) and the integrator (rtol 1e-6) keep it to well within 2%.
        np.testing.assert_allclose(psi, psi[0], rtol=2e-2)
        # In the co-moving frame the fluid streams past the sphere towards -x and
        # its speed recovers towards 1 mm/s: it passes the sphere within 12 ms.
        assert g.x_um.iloc[-1] < -1.5
        assert np.all(np.diff(g.t_s.to_numpy()) > 0)
        # Planar symmetry: a seed in z = 0 stays there.
        if seeds[k, 2] == 0:
            np.testing.assert_allclose(g.z_um, 0.0, atol=1e-9)


def test_backward_trace_returns_to_the_seed(moving_sphere):
    seed = np.array([[2.5, 0.7, 0.3]])
    fwd = moving_sphere.trace(seed, 0.004, n_samples=20)
    end = fwd[["x_um", "y_um", "z_um"]].to_numpy()[-1:]
    back = moving_sphere.trace(end, 0.004, n_samples=20, backward=True)
    assert back.t_s.iloc[-1] == pytest.approx(-0.004)
    # Both legs integrated to rtol 1e-6 over ~4 um: 1e-3 um is a margin of ~100.
    np.testing.assert_allclose(back[["x_um", "y_um", "z_um"]].to_numpy()[-1], seed[0], atol=1e-3)


def test_lab_frame_is_the_comoving_frame_shifted(moving_sphere):
    seed = np.array([[2.0, 0.5, 0.0]])
    co = moving_sphere.trace(seed, 0.002, n_samples=5)
    lab = moving_sphere.trace(seed, 0.002, n_samples=5, frame="lab")
    shift = 1e3 * co.t_s.to_numpy()  # U = 1 mm/s = 1000 um/s along x
    np.testing.assert_allclose(lab.x_um.to_numpy() - shift, co.x_um.to_numpy(), atol=1e-3)
    np.testing.assert_allclose(lab.y_um, co.y_um, atol=1e-3)


def test_plane_field_and_zeroed_out_of_plane_component(moving_sphere):
    x = np.linspace(-3, 3, 7)
    y = np.linspace(1.5, 3, 4)
    f = moving_sphere.field(x, y, plane="xy")
    assert len(f) == 28 and {"x_um", "vx_mm_s", "vz_mm_s"} <= set(f.columns)
    # Far upstream in the co-moving frame the fluid approaches at -U (Stokeslet decay:
    # at r ~ 3.4 a the disturbance is 1 - 3a/4r ... ~ 0.2 U).
    assert f.vx_mm_s.max() < 0
    # Symmetry: no velocity through the plane z = 0 of a sphere moving in it (mesh is
    # mirror-symmetric, so only rounding remains).
    np.testing.assert_allclose(f.vz_mm_s, 0.0, atol=1e-9)
    g = moving_sphere.field(x, y, plane="xz", offset_um=0.3, zero_out_of_plane=True)
    assert np.all(g.vy_mm_s == 0.0)
    np.testing.assert_allclose(g.y_um, 0.3)
    with pytest.raises(InputError):
        moving_sphere.field(x, y, plane="ab")
    with pytest.raises(InputError):
        moving_sphere.trace([[3, 0, 0]], -1.0)


def test_lab_frame_backward_retraces_forward(moving_sphere):
    seed = np.array([[1.8, 0.6, 0.2]])
    fwd = moving_sphere.trace(seed, 0.002, n_samples=5, frame="lab")
    end = fwd[["x_um", "y_um", "z_um"]].to_numpy()[-1:]
    # Going back in time the sphere must also move back: start the backward leg from the
    # configuration at t = 0.002 s, i.e. shift the scene by -U t in the seed instead.
    back = moving_sphere.trace(end - [2.0, 0, 0], 0.002, n_samples=5, frame="lab", backward=True)
    # In the lab frame at t < 0 the sphere sits at -U|t|; the backward leg from the
    # shifted end point is the forward leg shifted by -2 um (U = 1 mm/s, 2 ms).
    np.testing.assert_allclose(back[["x_um", "y_um", "z_um"]].to_numpy()[-1], seed[0] - [2.0, 0, 0], atol=1e-3)


def test_tabulated_velocity_interpolates_with_second_order_error(moving_sphere):
    s = moving_sphere
    rng = np.random.default_rng(1)
    p = np.column_stack([rng.uniform(-2.9, 2.9, (3000, 2)), np.zeros(3000)])
    r = np.linalg.norm(p, axis=1)
    exact = s.velocity(p)
    errs = []
    for h in (0.2, 0.1):
        ax = np.arange(-3.0, 3.0 + h / 2, h)
        tab = s.tabulate(ax, ax, [0.0])  # a plane table: the central plane
        assert tab.values.shape == (ax.size, ax.size, 1, 3)
        d = np.linalg.norm(tab(p) - exact, axis=1)
        away = r > 1.3  # beyond 1.5 spacings: no grid cell reaches into the sphere
        errs.append(d[away].max())
        # Trilinear interpolation: error <= h^2 / 8 max|u''|, with |u''| up to ~3 U / a^2
        # near the sphere (measured 6.2e-3 and 1.5e-3, U = 1 mm/s); the bound with 3 U/a^2
        # is 1.5e-2 and 3.8e-3.
        assert errs[-1] < h ** 2 / 8 * 3
        # Where a grid cell straddles the surface the velocity gradient jumps; the error
        # stays below the velocity change over one spacing (~1.5 U h / a; measured
        # 5.2e-2 and 1.7e-2).
        assert d.max() < 1.5 * h
    # Second order: halving h divides the error by 4 (measured 4.2); 3 would catch a
    # first-order scheme (2).
    assert errs[0] / errs[1] > 3
    # Off the table (outside the box, or off the plane) the solution is evaluated exactly.
    off = np.array([[4.0, 0.0, 0.0], [0.5, 1.5, 0.3]])
    np.testing.assert_array_equal(tab(off), s.velocity(off))
    with pytest.raises(InputError):
        s.tabulate([0.0, -1.0], [0.0], [0.0])


def test_tracers_through_a_table_follow_the_direct_ones(moving_sphere):
    s = moving_sphere
    ax = np.arange(-3.5, 3.5001, 0.1)
    tab = s.tabulate(ax, ax, [0.0])
    seeds = np.array([[3.0, 0.8, 0.0], [3.0, 1.5, 0.0]])
    direct = s.trace(seeds, 0.01, n_samples=40, zero_out_of_plane="z")
    fast = s.trace(seeds, 0.01, n_samples=40, zero_out_of_plane="z", table=tab)
    for _k, g in fast.groupby("seed"):
        psi = _stream_function(g.x_um.to_numpy(), g.y_um.to_numpy(), g.z_um.to_numpy())
        # The exact paths conserve the Stokes stream function; the mesh (0.3% in
        # velocity) and the table (0.2% beyond one spacing) keep it within 2%.
        np.testing.assert_allclose(psi, psi[0], rtol=2e-2)
    # Same paths as the direct trace: velocity errors of ~1e-3 U over 10 um of path
    # move the tracers by about 1e-2 um; 0.05 um is 5x that.
    np.testing.assert_allclose(fast[["x_um", "y_um"]].to_numpy(), direct[["x_um", "y_um"]].to_numpy(), atol=5e-2)
    with pytest.raises(InputError):
        s.trace(seeds, 0.01, table=s.velocity)
    # The table is a ptv.synth.FrozenFlow snapshot: u(x, t) = table(x - v t e_x).
    from ptv.synth import FrozenFlow

    flow = FrozenFlow(tab, 1.0)
    x = np.array([[2.0, 1.0, 0.0]])
    np.testing.assert_array_equal(flow.velocity(x + [1.0, 0, 0], 1e-3), tab(x))  # 1 mm/s x 1 ms = 1 um
