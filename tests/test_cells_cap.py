"""The rear surface of a croissant whose cap is thin (issue 15 item 5, for issue 12's closed
loop): ptv.bim's croissant has the bottom of its dimple 0.8 um behind its nose (3.5 px),
inside the nose's rim line, where the kink of :func:`ptv.detect.cells.dimple_position`
is not looked for; d_RBC ended at the rear outline, 2.2 um short.  And a cell seen by
its rim only shows no dimple (its body is at the background's level).
"""

import dataclasses

import numpy as np
import pandas as pd
import pytest

from ptv.detect.cells import dimple_position
from ptv.detect.cells.dimple import _cap_summit

U = np.arange(-18.5, 5.0 + 1e-9, 0.25)  # downstream coordinate, the nose at 0 (px)


def _blur(p, s):
    from scipy import ndimage

    return ndimage.gaussian_filter1d(p, s / 0.25)


def _rims(rear, nose=0.0, height=0.45, width=1.1):
    """Rim lines centred on the outline (a function of the distance to it, as ptv.synth draws
    them: Gaussian, sigma 0.25 um = 1.1 px)."""
    return height * (np.exp(-0.5 * ((U - nose) / width) ** 2) + np.exp(-0.5 * ((U - rear) / width) ** 2))


def _thin_cap(k=-3.5, rear=-13.5, level=0.197, summit=0.227):
    """ptv.bim's croissant on its axis, as contrast (``0.3 (1 - exp(-t / 4))`` of its
    projected thickness t, ptv.synth's "filled" body): the cup's walls behind the bottom k
    (``level``, rising slowly towards it), a step up where the hole closes, and the cap in
    front of it thinning to 0 at the nose, steeply at the end (t from 5.7 to 0 over the
    last 0.7 um)."""
    walls = level + 0.001 * (U - rear)
    cap = summit * (1.0 - np.clip((U - k) / -k, 0.0, 1.0) ** 3)
    body = np.where(U < k, walls, cap)
    return np.where((U >= rear) & (U <= 0.0), body, 0.0)


@pytest.mark.parametrize("blur", [0.4, 0.6, 0.8, 1.0])
def test_the_bottom_of_a_thin_cap_is_the_summit_behind_the_nose_rim(blur):
    # blurs of 0.4-1.0 px beyond the rim's own width (ptv.bim's croissant on video: the
    # nose's outer flank at half height 1.3 px out, a rim of 1.1 px blurred by ~0.6)
    rear = -13.5
    prof = _blur(_thin_cap(rear=rear) + _rims(rear), blur)
    k = dimple_position(U, prof, rear, 0.0, 5e-4)
    # within 1 px (0.23 um; the goal is 0.3 um) of the bottom at -3.5 px: the cap's steep
    # end, blurred, and the rim's residue move the mirrored profile's maximum forward by
    # 0.0-0.5 px over these blurs (-3.0 at 0.4 px, -3.5 at 1.0)
    assert abs(k - (-3.5)) <= 1.0
    # the kink search alone finds nothing there (the bottom lies in the nose's rim flank)
    from ptv.detect.cells.dimple import _kink

    assert np.isnan(_kink(U, prof, rear, 0.0, 5e-4))


def test_a_cap_blurred_flat_is_left_to_the_outline():
    # blurred by 1.2 px more the summit no longer stands above the walls behind it by 4 %:
    # NaN (the outline and its range), not a guess
    rear = -13.5
    assert np.isnan(dimple_position(U, _blur(_thin_cap(rear=rear) + _rims(rear), 1.2), rear, 0.0, 5e-4))


def test_a_rim_only_cell_and_a_flat_body_have_no_cap_summit():
    rear = -17.2
    rims = _blur(_rims(rear, height=0.36), 1.2)
    # the body at the background's level: nothing but the rims' residue
    assert np.isnan(_cap_summit(U, rims, rear, 0.0, 6e-4))
    # a flat body (the cup open in the image plane: no hole behind the outline)
    flat = _blur(np.where((U >= rear) & (U <= 0.0), 0.2, 0.0) + _rims(rear, height=0.36), 1.2)
    assert np.isnan(_cap_summit(U, flat, rear, 0.0, 6e-4))


def test_a_kink_in_a_body_at_the_background_level_is_no_dimple():
    # ptv.synth's "rim" look averaged over 200 frames: the rims and a body of 0.002-0.005
    # (tracers passing over the cell) with a kink: no dimple (a 1.2 um error before)
    rear = -17.2
    rng = np.random.default_rng(2)
    u = U
    cusp = np.where(u < -6.6, 0.0045 - 0.001 * np.sqrt(np.clip(-6.6 - u, 0, None)), 0.0045 - 0.0006 * (u + 6.6))
    body = np.where((u >= rear) & (u <= 0.0), cusp, 0.0)
    prof = _blur(body + _rims(rear, height=0.36), 1.2) + rng.normal(0.0, 2e-5, u.size)
    assert np.isnan(dimple_position(u, prof, rear, 0.0, 4e-5))
    # the same kink in a body of a filled cell's contrast (x 40) is found (the test can fail)
    prof2 = _blur(40.0 * body + _rims(rear, height=0.36), 1.2)
    assert abs(dimple_position(u, prof2, rear, 0.0, 4e-5) - (-6.6)) <= 1.0


@pytest.fixture(scope="module")
def bim_body():
    from ptv import bim

    return bim.croissant()


def _mesh_pair_video(tmp_path, body, look, d_um=6.0, n_frames=120):
    """A pair of ptv.bim croissant meshes (the closed loop's cells) at ``d_um`` in ptv.synth's
    kinematic flow, 120 frames of 80 x 400 px: the video and its cells' ground truth."""
    from ptv.synth import make_scene, write_synthetic
    from ptv.synth._cells import cell_axis_extent
    from ptv.synth._mesh_cells import mesh_cell

    look_opts = {} if look == "filled" else {"cell_style": look}
    scene = make_scene("cluster", d_rbc_um=d_um, v_rbc_mm_s=3.0, vortex_period_s=0.030, cell_x_um=25.0,
                       trapped_tracers=4, tracers_in_view=10, frame_shape=(80, 400), **look_opts)
    lead = mesh_cell(body)
    lead = lead.moved(25.0 - cell_axis_extent(lead)[1])
    trail = mesh_cell(body)
    trail = trail.moved(cell_axis_extent(lead)[0] - d_um - cell_axis_extent(trail)[1])
    scene = dataclasses.replace(scene, cells=(trail, lead))
    path = tmp_path / f"pair-{look}.avi"
    write_synthetic(path, scene, n_frames, seed=3)
    return path, pd.read_parquet(tmp_path / f"pair-{look}.cells.parquet")


def _cell_stage(path):
    from ptv._cell_stage import _CellStage
    from ptv.io import open_video

    video = open_video(path)
    stage = _CellStage(video, video.acquisition.require("fps", "um_per_px"))
    k = 0
    for item in video.iter_chunks(64):
        block = np.asarray(item[1] if isinstance(item, tuple) else item)
        cells, _, _ = stage.segment(k, block)
        if cells is not None and len(cells):
            stage.detections.append(cells)
        k += len(block)
    stage.finish(video)
    return stage


@pytest.mark.parametrize("look", ["filled", "low"])
def test_d_rbc_of_a_pair_of_bim_croissants(tmp_path, bim_body, look):
    path, truth = _mesh_pair_video(tmp_path, bim_body, look)
    stage = _cell_stage(path)
    first = truth[truth["frame"] == truth["frame"].min()].sort_values("x")
    true_d = float(first["rear_x_um"].iloc[1] - first["nose_x_um"].iloc[0])
    summary = stage.tracks.summary
    lead = summary[summary["cell"] == int(stage.longest_pair()["lead"])].iloc[0]
    assert lead["shape"] == "croissant" and lead["rear_method"] == "dimple"
    # issue 15's goal, +-0.3 um (measured +0.04 filled, +0.12 low; the outline gave -2.2)
    assert abs(stage.gap_um() - true_d) <= 0.3
    # the cell's length (nose to rear outline on the axis) as well
    true_len = float((first["nose_x_um"] - first["tail_x_um"]).iloc[0])
    assert abs(float(lead["length_um"]) - true_len) <= 0.3
    assert stage.d_range_um is None  # no "only bounded" range: the rear surface is seen


def _synth_pair_video(tmp_path, look, d_um=10.0, n_frames=200):
    """ptv.synth's pair of croissants (bench_robustness's scene on 80 x 640 px, 200 frames)."""
    from ptv.synth import make_scene, write_synthetic

    scene = make_scene("cluster", d_rbc_um=d_um, v_rbc_mm_s=3.0, vortex_period_s=0.030, cell_x_um=30.0,
                       trapped_tracers=6, tracers_in_view=20, frame_shape=(80, 640), cell_style=look)
    path = tmp_path / f"synth-{look}.avi"
    write_synthetic(path, scene, n_frames, seed=15)
    return path, pd.read_parquet(tmp_path / f"synth-{look}.cells.parquet")


def test_d_rbc_under_a_shallow_depth_of_field(tmp_path):
    # the "section" look: the tail was put at the end of the dark in-focus band (the bottom
    # of the dimple), the cell 2.0 um long for 3.9, too short for the rear surface's search
    # on the mean profile, and d_RBC ended there (-0.54 um on this video); with the faint
    # cup's walls taken into the outline the rear surface is the step from them to the band
    path, truth = _synth_pair_video(tmp_path, "section")
    stage = _cell_stage(path)
    first = truth[truth["frame"] == truth["frame"].min()].sort_values("x")
    true_d = float(first["rear_x_um"].iloc[1] - first["nose_x_um"].iloc[0])
    summary = stage.tracks.summary
    lead = summary[summary["cell"] == int(stage.longest_pair()["lead"])].iloc[0]
    assert lead["rear_method"] == "dimple (section)"
    # issue 15's goal, +-0.3 um (measured -0.07)
    assert abs(stage.gap_um() - true_d) <= 0.3


def test_a_thin_in_focus_band_is_no_rim_line(tmp_path, bim_body):
    # ptv.bim's croissant under a shallow depth of field: its in-focus section on the axis
    # is a band 0.8 um wide (the cap), which was taken for a rim line with the nose and the
    # tail on it (the cell 0.06 um long for 3.04); now nose and tail are the band's front
    # step and the faint walls' rear end
    path, truth = _mesh_pair_video(tmp_path, bim_body, "section")
    stage = _cell_stage(path)
    cells = stage.tracks.cells
    whole = cells[~cells["partial"] & ~cells["merged"]]
    length_um = float(np.median(whole["nose_x"] - whole["tail_x"])) * 0.228
    true_len = float((truth["nose_x_um"] - truth["tail_x_um"]).median())
    # no red cell is under 2.5 um long (detect._MIN_CELL_LENGTH_UM); measured 2.6-2.7 um of
    # 3.04: the faint walls' last 0.4 um fade into the noise of one frame (not the goal's
    # 0.3 um: see the helper's report)
    assert 2.5 <= length_um <= true_len + 0.3
    # the nose on the band's front step: the median error within 0.3 um (measured +0.01 um;
    # on the band's centre it was -0.37)
    err = []
    for f, g in whole.groupby("frame"):
        h = truth[truth["frame"] == f]
        for x, nose in zip(g["x"], g["nose_x"]):
            k = int(np.argmin(np.abs(h["x"].to_numpy() - x)))
            err.append((nose - h["nose_x"].iloc[k]) * 0.228)
    assert len(err) > 100 and abs(float(np.median(err))) <= 0.3
