"""The closed loop at video level (issue 12, item 5): a video of a simulated flow,
analysed, then compared with its own simulation.

``make_scene("cluster", flow="bim")`` draws both croissants from the ``ptv.bim`` mesh
the flow is solved for and carries the tracers in the solved, tabulated field;
``ptv analyze`` measures the video; ``ptv compare`` rebuilds the scene from the
measurement and simulates it.  Coarse everywhere for speed (element size 1.5 um on
both sides, the synthetic flow's table at 0.8 um, a 640-column video of one orbit);
``benchmarks/bench_closed_loop.py`` runs the loop at the default resolution for
d = 6, 10, 14 um and a single croissant.
"""

import numpy as np
import pytest

from ptv import bim
from ptv.cli import main
from ptv.compare import compare
from ptv.errors import InputError
from ptv.pipeline import analyze_video
from ptv.synth import make_scene, write_synthetic
from ptv.synth._cells import cell_sdf

H = 1.5      # element size (um), synth and compare alike: the same mesh on both sides
STEP = 0.8   # grid step of the synthetic flow's table (um)
D = 10.0
V = 3.64


@pytest.fixture(scope="module")
def loop(tmp_path_factory):
    import pandas as pd

    tmp = tmp_path_factory.mktemp("loop")
    scene = make_scene("cluster", flow="bim", bim_element_size_um=H, bim_table_step_um=STEP, d_rbc_um=D,
                       v_rbc_mm_s=V, frame_shape=(80, 640), cell_x_um=25.0, trapped_tracers=3, fps=4500.0)
    view = scene.frame_shape[1] * scene.um_per_px
    in_view = (view - 25.0 - 2.0) / (V * 1e3)  # s until the leading cell leaves the frame
    n = int(min(1.1 * max(scene.flow.orbit_periods_s), in_view) * scene.fps)
    paths = write_synthetic(tmp / "pair.avi", scene, n, seed=3)
    truth = pd.read_parquet(paths["tracers"])
    analysis = analyze_video(paths["video"], processes=1)
    comp = compare(analysis, element_size_um=H, max_seeds=4)
    return scene, truth, analysis, comp


def test_the_cells_are_the_bim_mesh(loop):
    scene, _, _, _ = loop
    spec = scene.cells[0]
    shape = bim.croissant(element_size_um=H)
    pts = np.random.default_rng(0).uniform(shape.extent()[0] - 0.5, shape.extent()[1] + 0.5, (3000, 3))
    from ptv.bim._solver import _inside

    inside = _inside(pts, shape.nodes6())
    d = cell_sdf(spec, pts + [spec.x_um, spec.y_um, spec.z_um])
    # the drawn body is the solver's: inside/outside agree off a 0.25 um shell (the sdf
    # grid's half step 0.025 um plus the bulge of the curved 1.5 um elements over bim's
    # flat-triangle test, h^2 / 8R = 0.11 um at the rim's 2.6 um curvature radius)
    far = np.abs(d) > 0.25
    assert far.sum() > 2000 and np.array_equal(d[far] < 0, inside[far])


def test_no_tracer_inside_a_cell(loop):
    scene, truth, _, _ = loop
    p = truth[["x_um", "y_um", "z_um"]].to_numpy().copy()
    p[:, 0] -= scene.v_rbc_mm_s * 1e3 * truth["t_s"].to_numpy()  # the cells at their t = 0 places
    for c in scene.cells:
        assert cell_sdf(c, p).min() > 0


def test_ground_truth_of_the_bim_flow(loop):
    scene, truth, _, _ = loop
    flow = scene.to_dict()["flow"]
    # the trailing cell moves at the requested speed exactly (the flow is scaled to it);
    # the free leading cell within 0.1 % (a frozen pair at d = 10 um)
    assert flow["cell_velocity_mm_s"][0] == pytest.approx(V, rel=1e-12)
    assert flow["cell_velocity_mm_s"][1] == pytest.approx(V, rel=1e-3)
    assert len(flow["trapped_orbit_periods_s"]) == 3
    assert truth.loc[truth["trapped"], "particle"].nunique() == 3
    # trapped tracers seeded in the central plane stay in it (v_z = 0 there by symmetry)
    assert truth.loc[truth["trapped"], "z_um"].abs().max() < 1e-9


def test_the_loop_closes(loop):
    scene, _, analysis, comp = loop
    s = analysis.summary
    # the cell speed: measured from the sub-pixel nose over the whole video (goal 1 %)
    assert s["v_rbc_mm_s"] == pytest.approx(V, rel=0.01)
    sim = comp.summary["simulation"]
    # the mean flow compare finds is the one that made the video: the same mesh, a scene
    # rebuilt from the measured d_RBC (to the leading cell's outline) and length, so
    # only the placement of the leading cell (the measured outline, ~0.1 um) differs
    assert sim["mean_velocity_mm_s"] == pytest.approx(scene.flow.scale, rel=0.01)
    # the analysis' own orbits (compare lists the loops it set aside as outliers too,
    # flagged: in a Stokes vortex each loop has its own period)
    ratios = [p["ratio"] for p in comp.summary["difference"]["period_ratio"]
              if p["fraction_observed"] >= 0.7 and p["ratio"] is not None and not p.get("rejected_by_analysis")]
    assert len(ratios) >= 1
    # measured over simulated period, orbits seen over >= 0.7 turn (the goal,
    # 1 +- 0.05, is for orbits seen over >= 0.8 turn, measured in benchmarks/
    # bench_closed_loop.py; this clip of 147 frames shows 0.9 of the outer orbits' period
    # and the merged detector follows them over 0.745 of it): the video's tracers are in
    # the central plane, where compare seeds
    assert np.allclose(ratios, 1.0, atol=0.05), comp.summary["difference"]["period_ratio"]
    # the co-moving field where both have data (goal <= 10 % of v_RBC)
    assert comp.summary["difference"]["velocity_rms_rel"] <= 0.10


def test_bim_flow_options_are_checked(tmp_path):
    with pytest.raises(InputError, match="croissant"):
        make_scene("slipper", flow="bim")
    with pytest.raises(InputError, match="mean flow"):
        make_scene("cluster", flow="bim", mean_velocity_mm_s=2.0)
    with pytest.raises(InputError, match="flow='bim' only"):
        make_scene("cluster", bim_element_size_um=1.0)
    out = str(tmp_path / "x.avi")
    assert main(["synth", "cluster", "-o", out, "--bim-element-size", "1.0"]) == 2
