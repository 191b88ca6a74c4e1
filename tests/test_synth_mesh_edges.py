"""Where ptv.synth draws a cell made from a ptv.bim mesh, against the surface its flow was
solved for (issue 12: pair6's gap frame 0.11 um off).

The solver integrates over the curved (quadratic) elements; ``Shape.axis_extent`` intersects
the vertices' flat triangles, which put ptv.bim's default croissant's rear surface on the
axis 0.094 um behind the curved one.  The video's truth (nose, rear, tail) and its drawn
thickness now come from the curved elements (each split into 16 flat triangles), and the
exposure's motion blur is a centred box of the exact length (a whole number of samples had
shifted the cells 0.023 um downstream at 3.64 mm/s; the parametric cells keep that box:
the bundled sample videos are drawn with it).
"""

import dataclasses

import numpy as np
import pytest

from ptv import bim
from ptv.bim import _shapes
from ptv.synth import make_scene
from ptv.synth import _sprites
from ptv.synth._cells import cell_axis_extent
from ptv.synth._mesh_cells import _fine_triangles, mesh_cell
from ptv.synth._optics import cell_contrast_template, motion_box


def _exact_poles():
    """Rear and nose of ptv.bim's default croissant on its axis, from its smooth map (the
    axis is the image of the sphere's poles +-x, by the shape's mirror symmetry)."""
    thick, scale = _shapes._matched_map_params(2.6, 1.1, 0.0, 0.0)
    fmap = _shapes._centred(_shapes._frozen_map(thick, scale, 2.6, 1.1, 0.0, 0.0))
    p = fmap(np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]))
    assert np.allclose(p[:, 1:], 0.0, atol=1e-9)
    return float(p[0, 0]), float(p[1, 0])


@pytest.fixture(scope="module")
def body():
    return bim.croissant()


def test_the_truth_is_the_curved_surface_not_the_flat_vertices(body):
    rear, nose = _exact_poles()
    cell = mesh_cell(body)
    r, n = cell_axis_extent(cell, y_um=0.0, z_um=0.0)
    # the curved elements' nodes lie on the map: on the axis the split is exact to 1e-6 um
    assert abs(r - rear) < 1e-5 and abs(n - nose) < 1e-5
    # what the flat triangles of the vertices say (ptv.bim's axis_extent): 0.094 um behind
    fr, fn = body.axis_extent()
    assert 0.08 < rear - fr < 0.11 and 0.0 < nose - fn < 0.01
    # moved cells move their truth
    r2, n2 = cell_axis_extent(cell.moved(12.5), y_um=0.0, z_um=0.0)
    assert r2 - r == pytest.approx(12.5, abs=1e-9) and n2 - n == pytest.approx(12.5, abs=1e-9)
    # off the body: NaN
    assert np.isnan(cell_axis_extent(cell, y_um=6.0, z_um=0.0)[0])


def test_the_drawn_thickness_is_the_mesh_s(body):
    cell = mesh_cell(body)
    step = 0.05
    xs = np.arange(-2.0, 2.0, step)  # the body: x -1.45 to 1.61 um
    ys = np.arange(-5.5, 5.5, step)
    t = cell.thickness(xs, ys, -5.0, 5.0)
    # its integral is the split's volume (divergence theorem on its flat triangles, 93.81
    # um^3) to the 0.05 um sampling of the columns (0.08 %), and the split's is the curved
    # elements' (94.07) less its chords' sag (0.28 %; the 4-way split of the old signed
    # distance 1.1 %, at a mean depth of 0.002 um over the 134 um^2)
    tri = _fine_triangles(cell)
    split = float(np.einsum("md,md->m", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
    assert t.sum() * step * step == pytest.approx(split, rel=1.5e-3)
    assert split == pytest.approx(body.volume(), rel=4e-3)
    # a slab through the depth holds its share, and the two halves add up to the whole
    lo = cell.thickness(xs, ys, -5.0, 0.0)
    hi = cell.thickness(xs, ys, 0.0, 5.0)
    assert np.allclose(lo + hi, t, atol=1e-9)
    assert np.allclose(lo, hi, atol=0.02)  # the croissant is mirror symmetric in z
    # on the axis row the thickness peaks where the dimple's hole closes: at the rear
    # surface, within one sample (64 slices through the depth had it 0.03 um behind, flat
    # over 0.14 um)
    rear, _ = _exact_poles()
    row = cell.thickness(np.arange(-1.0, 1.6, 0.01), np.array([-0.005, 0.005]), -5.0, 5.0)[0]
    assert abs(np.arange(-1.0, 1.6, 0.01)[int(np.argmax(row))] - rear) <= 0.011


@pytest.mark.parametrize("length", [0.5, 1.0, 3.0, 4.0, 4.43, 5.2])
def test_the_motion_box_is_centred_and_as_long_as_the_path(length):
    w = motion_box(length)
    assert w.size % 2 == 1 and w.sum() == pytest.approx(1.0)
    k = np.arange(w.size) - w.size // 2
    assert abs((w * k).sum()) < 1e-12  # centred on the mid-exposure position
    if length > 1:
        # a box of the path's length: its variance is L^2 / 12 up to the end samples' share
        # (sampled at whole samples, the box's variance is (L^2 - 1) / 12 .. (L^2 + 2) / 12)
        var = (w * k * k).sum()
        assert (length**2 - 1) / 12 - 1e-9 <= var <= (length**2 + 2) / 12 + 1e-9


def test_the_rendered_cell_is_where_the_frame_s_time_has_it(body, monkeypatch):
    # at 3.64 mm/s (the pair's speed) the exposure's path is 4.43 samples of the sprite's
    # grid: the first moment of the rendered contrast equals the unblurred template's
    # (the blurs are centred); before, a 4-sample box put it 0.023 um downstream
    seen = {}

    def spy(thickness, **kw):
        seen["t"], seen["kw"] = thickness, kw
        return cell_contrast_template(thickness, **kw)

    monkeypatch.setattr(_sprites, "cell_contrast_template", spy)
    sc = make_scene("croissant", tracers_in_view=0, passing_tracers=0, hairpin_tracers=0, v_rbc_mm_s=3.64,
                    frame_shape=(80, 400))
    cell = mesh_cell(body).moved(40.0)
    sc = dataclasses.replace(sc, cells=(cell,))
    sp = _sprites.CellSprite(sc, cell, 0)
    kw = dict(seen["kw"], blur_um=0.0, motion_um=0.0)
    c0 = cell_contrast_template(seen["t"], **kw)
    xs = sp.x_start + sp.fine * np.arange(c0.shape[1])
    m0 = float((c0.sum(0) * xs).sum() / c0.sum())
    s = sc.um_per_px
    for shift in (0.0, 0.37, 1.234):
        tr = np.ones(sc.frame_shape)
        sp.apply(tr, shift, s)
        c = 1.0 - tr
        m = float((c.sum(0) * np.arange(sc.frame_shape[1]) * s).sum() / c.sum())
        assert abs(m - shift - m0) < 2e-4  # um (the pixels' linear interpolation of the grid)
    # the ground truth's nose and rear are the curved surface's
    rear, nose = _exact_poles()
    assert sp.nose_um - 40.0 == pytest.approx(nose, abs=1e-5)
    assert sp.rear_um - 40.0 == pytest.approx(rear, abs=1e-5)


def test_compare_places_the_simulated_cells_by_their_curved_surfaces(body):
    from ptv.compare import _axis_extent, _tail_on_axis_row
    from ptv.synth._mesh_cells import curved_tail_on_row

    rear, nose = _exact_poles()
    r, n = _axis_extent(body)
    assert abs(r - rear) < 1e-5 and abs(n - nose) < 1e-5
    # a stretched shape (compare's fit to the measured outline) keeps its curved elements
    from ptv.compare import _stretched

    r2, n2 = _axis_extent(_stretched(body, (1.1, 1.0, 1.0)))
    c = body.centroid()[0]
    assert r2 == pytest.approx(c + 1.1 * (rear - c), abs=1e-5) and n2 == pytest.approx(c + 1.1 * (nose - c), abs=1e-5)
    # the outline's rear end on the axis row: the rim's, 2.3 um behind the rear surface, at
    # the body's rearmost x (the curved elements bulge 0.0006 um beyond the vertices there)
    tail = _tail_on_axis_row(body)
    assert tail == pytest.approx(curved_tail_on_row(body, 0.0))
    assert abs(tail - body.extent()[0][0]) < 0.005 and tail < rear - 2.0
