"""Channel walls (issue 15): every appearance, the motion cue, the user's walls, no walls.

The footage is drawn here (``_walls_scenes``: numpy only, independent of ptv.synth's
look), and for the appearances ptv.synth has options for, through
``ptv.synth._optics.background_rows`` as well.  The truth is the row of the physical
wall, y = +-width/2 about the axis.  The goal is 1 px on every appearance.
"""

import dataclasses
import json
import warnings

import numpy as np
import pytest
from _walls_scenes import CASES, WallScene, frames, wall_error

import ptv
from ptv.cli import main
from ptv.detect import (ChannelWalls, estimate_background, find_walls, motion_map, user_walls,
                        walls_from_motion)
from ptv.errors import InputError, MetadataError
from ptv.io import write_avi, write_sidecar, write_tiff


def _background(scene, n=40, seed=1):
    fr = frames(scene, n, seed=seed)
    return fr, estimate_background(fr, n_frames=n, warn=False)


# -- every appearance ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", list(CASES))
def test_walls_of_every_appearance_within_a_pixel(name):
    s = CASES[name]
    _, bg = _background(s)
    walls = find_walls(bg, um_per_px=s.um_per_px, channel_width_um=s.width_um, warn=False)
    assert walls and walls.source == "detected", walls.reason
    # The goal: 1 px on every appearance (measured 0.00-0.61 px on this matrix:
    # benchmarks/bench_walls.py; the largest, a Lorentzian halo on a tanh step, is the
    # step+line model's shape mismatch).
    assert wall_error(walls, s) <= 1.0
    assert walls.width_px == pytest.approx(s.width_px / np.sqrt(1 + s.tilt**2), abs=1.0)
    assert walls.tilt == pytest.approx(s.tilt, abs=2.0 / s.cols)  # 1 px over the image, either wall


@pytest.mark.parametrize("scene, words", [
    (WallScene(line=0.5), ["dark line"]),
    (WallScene(line=-0.3), ["bright line"]),
    (WallScene(outside=0.7), ["step, darker outside"]),
    (WallScene(outside=1.3), ["step, brighter outside"]),
    (WallScene(line=-0.3, outside=0.75), ["bright line", "darker outside"]),
])
def test_the_appearance_is_named(scene, words):
    _, bg = _background(scene)
    walls = find_walls(bg, um_per_px=scene.um_per_px, warn=False)
    assert all(w in walls.appearance for w in words), walls.appearance


@pytest.mark.parametrize("optics", [
    dict(),  # ptv.synth's default: dark lines on a slightly darker outside, a faint halo inside
    dict(wall_contrast=0.0, outside_level=0.7),  # a step to a darker PDMS, no line
    dict(wall_contrast=0.0, outside_level=1.3),  # a step to a brighter PDMS
    dict(wall_contrast=0.3, outside_level=1.2, vignetting=0.2),
])
def test_walls_drawn_by_ptv_synth(optics):
    from ptv.synth import Optics
    from ptv.synth._optics import background_rows, vignetting_map

    rows, cols, um, axis = 72, 256, 0.228, 36.7
    opt = Optics(**{k: v for k, v in optics.items() if k != "vignetting"})
    b = background_rows(rows, y_axis_px=axis, um_per_px=um, width_um=12.0, optics=opt)
    img = 150.0 * b[:, None] * vignetting_map((rows, cols), optics.get("vignetting", 0.0))
    rng = np.random.default_rng(3)
    stack = np.clip(np.rint(img + rng.normal(0, 2.0, (30, rows, cols))), 0, 255).astype(np.uint8)
    walls = find_walls(estimate_background(stack, warn=False), um_per_px=um, warn=False)
    assert walls
    # ptv.synth puts the walls at y = +-width/2 about the axis: the same 1 px goal
    assert walls.top[0] == pytest.approx(axis - 6.0 / um, abs=1.0)
    assert walls.bottom[0] == pytest.approx(axis + 6.0 / um, abs=1.0)


def test_sixteen_bit_tiff(tmp_path):
    s = dataclasses.replace(CASES["step, 16-bit"], cols=192)
    path = tmp_path / "step16.tif"
    write_tiff(path, frames(s, 30, seed=2))
    write_sidecar(path, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px))
    with ptv.open_video(path) as video:
        assert video.dtype == np.uint16
        walls = find_walls(estimate_background(video, warn=False), um_per_px=video.um_per_px, warn=False)
    assert walls and wall_error(walls, s) <= 1.0  # the 1 px goal


def test_scale_warning_and_noiseless_images_still_work():
    from ptv.detect import ChannelScaleWarning

    s = WallScene(outside=0.7, read_noise_e=0.0)
    fr = frames(s, 20)
    bg = estimate_background(fr, warn=False)
    with pytest.warns(ChannelScaleWarning, match="pixel size would be"):
        walls = find_walls(bg, um_per_px=s.um_per_px * 1.2)  # 20 % off: still found, and said
    assert wall_error(walls, s) <= 1.0


# -- no walls ------------------------------------------------------------------------------------
@pytest.mark.parametrize("scene, why", [
    (WallScene(walls=False, tracers_everywhere=True, n_tracers=30), "no pair"),  # beads on a slide
    (WallScene(walls=False, tracers_everywhere=True, n_tracers=30, vignetting=0.2), "no pair"),
    (WallScene(rows=40, outside=0.7, axis_offset_px=0.0), "not in view"),  # the channel is wider
    (WallScene(rows=48, outside=0.7, axis_offset_px=0.0, vignetting=0.2), "no pair"),  # walls just outside
    (WallScene(rows=60, outside=0.7, axis_offset_px=12.0), "no pair"),  # one wall in view
])
def test_no_walls_in_view_is_falsy_with_a_reason(scene, why):
    fr, bg = _background(scene, n=60, seed=2)
    for walls in (find_walls(bg, um_per_px=scene.um_per_px, warn=False),
                  find_walls(bg, um_per_px=scene.um_per_px, warn=False, frames=fr)):
        assert not walls and why in walls.reason, walls
        assert walls.summary()["source"] is None


def test_flat_image_has_no_walls():
    walls = find_walls(np.full((64, 128), 100.0), um_per_px=0.23)
    assert not walls and "no pair" in walls.reason


# -- the motion cue ------------------------------------------------------------------------------
def _many_tracers(**kw):
    return WallScene(n_tracers=40, **kw)


def test_walls_from_motion_alone():
    s = _many_tracers(walls=False)  # nothing in the background: the tracers' band only
    fr, bg = _background(s, n=120, seed=4)
    assert not find_walls(bg, um_per_px=s.um_per_px, warn=False)
    walls = find_walls(bg, um_per_px=s.um_per_px, warn=False, frames=fr)
    assert walls and walls.source == "motion", walls.reason
    # the band's edges: the outermost tracers' images (1-px spots, 40 in view, 120
    # frames); the uncertainty said is at least 2 px, and the error stays within it
    assert walls.uncertainty_px >= 2.0
    assert wall_error(walls, s) <= walls.uncertainty_px


def test_motion_band_reaching_both_edges_is_no_channel():
    s = WallScene(walls=False, tracers_everywhere=True, n_tracers=60)
    fr, bg = _background(s, n=80, seed=5)
    walls = walls_from_motion(motion_map(fr, bg), um_per_px=s.um_per_px)
    assert not walls


def _two_pairs(scene):
    """The scene's background with a second pair of dark lines 9 px lower, as strong."""
    decoy = dataclasses.replace(scene, axis_offset_px=scene.axis_offset_px + 9.0, n_tracers=0)
    from _walls_scenes import background_image

    extra = background_image(decoy)
    return extra


def test_motion_chooses_between_two_alike_pairs():
    s = _many_tracers(rows=96, line=0.45, axis_offset_px=-4.0, tilt=0.0)
    fr = frames(s, 120, seed=6).astype(float)
    fr = np.clip(np.rint(fr * _two_pairs(s)[None]), 0, 255).astype(np.uint8)
    bg = estimate_background(fr, warn=False)
    alone = find_walls(bg, um_per_px=s.um_per_px, warn=False)
    assert "alike" in alone.reason  # the background cannot tell: said so
    walls = find_walls(bg, um_per_px=s.um_per_px, warn=False, frames=fr)
    assert walls.source == "detected" and "motion" in walls.reason
    assert wall_error(walls, s) <= 1.0  # the pair where things move, located on the edges (1 px goal)


# -- the user's walls ----------------------------------------------------------------------------
def test_user_walls_are_checked():
    w = user_walls([10.0, 62.0, 0.01], (80, 256), um_per_px=0.23)
    assert w.source == "user" and w.top[1] == w.bottom[1] == 0.01 and w.uncertainty_px == 0.0
    assert w.width_px == pytest.approx(52.0 / np.sqrt(1 + 1e-4))
    for bad, msg in [([62.0, 10.0], "must lie above"), ([-3.0, 50.0], "outside"), ([10.0, 85.0], "outside"),
                     ([10.0, 62.0, 0.1], "outside"),  # tilted out of the frame by its far end
                     ([10.0, 30.0], "px apart"), ([10.0, 10.0 + 52.17 * 1.3], "px apart"),
                     ([10.0], "top, bottom"), (["a", 3], "top, bottom"), ([1.0, float("nan")], "finite")]:
        with pytest.raises(InputError, match=msg):
            user_walls(bad, (80, 256), um_per_px=0.23)
    # 25 %: a hand-measured width 20 % off is accepted (the pipeline's own check is 15 %)
    assert user_walls([10.0, 10.0 + 52.17 * 1.2], (80, 256), um_per_px=0.23)


def test_acquisition_walls_px():
    assert ptv.Acquisition(walls_px=[3, 50]).walls_px == (3.0, 50.0)
    assert ptv.Acquisition(walls_px=(3, 50, -0.01)).walls_px == (3.0, 50.0, -0.01)
    for bad in ([50, 3], [1, 2, 3, 4], "3 50", [True, 5]):
        with pytest.raises(MetadataError):
            ptv.Acquisition(walls_px=bad)


@pytest.fixture(scope="module")
def step_video(tmp_path_factory):
    """A short tracer video with step walls (no cells), 8-bit AVI, sidecar with pixel size."""
    s = WallScene(rows=64, cols=192, outside=0.7, axis_offset_px=0.0, tilt=0.0)
    path = tmp_path_factory.mktemp("walls") / "step.avi"
    write_avi(path, iter(frames(s, 40, seed=7)), fps=9000.0)
    write_sidecar(path, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, tracer_polarity="dark"))
    return path, s


def test_pipeline_finds_step_walls_and_reports_them(step_video, tmp_path):
    path, s = step_video
    a = ptv.analyze_video(path, processes=1)
    w = a.summary["walls_px"]
    assert w["source"] == "detected" and "step" in w["appearance"]
    assert w["top"] == pytest.approx(s.top, abs=1.0) and w["bottom"] == pytest.approx(s.bottom, abs=1.0)
    a.save(tmp_path / "out")
    assert (tmp_path / "out" / "figures" / "background.png").stat().st_size > 1000


def test_walls_given_on_the_command_line_and_in_the_sidecar(step_video, tmp_path, capsys):
    path, s = step_video
    out = tmp_path / "cli"
    top, bottom = round(s.top, 1), round(s.bottom, 1)
    assert main(["--quiet", "analyze", str(path), "--walls", str(top), str(bottom), "--processes", "1",
                 "--no-figures", "-o", str(out)]) == 0
    w = json.loads((out / "summary.json").read_text())["walls_px"]
    assert (w["top"], w["bottom"], w["tilt"], w["source"]) == (top, bottom, 0.0, "user")
    # the sidecar's walls_px, used when no --walls is given
    side = tmp_path / "side.avi"
    side.write_bytes(path.read_bytes())
    write_sidecar(side, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, walls_px=[top, bottom, 0.0]))
    a = ptv.analyze_video(side, processes=1)
    assert a.summary["walls_px"]["source"] == "user" and a.summary["walls_px"]["top"] == top


@pytest.mark.parametrize("walls, fragment", [
    (["70", "10"], "must lie above"),
    (["-5", "50"], "outside the 64-row frame"),
    (["5", "25"], "px apart"),
])
def test_bad_walls_are_exit_2_with_one_line(step_video, tmp_path, capsys, walls, fragment):
    path, _ = step_video
    code = main(["analyze", str(path), "--walls", *walls, "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and fragment in err, err
    assert not (tmp_path / "o").exists()


def test_bad_sidecar_walls_are_exit_2(step_video, tmp_path, capsys):
    path, s = step_video
    side = tmp_path / "bad.avi"
    side.write_bytes(path.read_bytes())
    (tmp_path / "bad.toml").write_text(f"[acquisition]\nfps = 9000.0\num_per_px = {s.um_per_px}\n"
                                       "walls_px = [40.0, 10.0]\n")
    code = main(["analyze", str(side), "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "walls_px" in err, err


def test_no_walls_with_moving_blobs_is_said_on_stderr(tmp_path, capsys):
    # a cell-sized dark blob moving over a slide with beads: no channel, and the user is
    # told how to give one
    s = WallScene(rows=64, cols=192, walls=False, tracers_everywhere=True, n_tracers=20, cells=1)
    path = tmp_path / "blob.avi"
    write_avi(path, iter(frames(s, 40, seed=8)), fps=9000.0)
    write_sidecar(path, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, tracer_polarity="dark"))
    code = main(["--quiet", "analyze", str(path), "--processes", "1", "--no-figures", "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 0
    assert "warning: no channel walls found" in err and "pass --walls TOP BOTTOM" in err, err
    summary = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert summary["walls_px"]["source"] is None and summary["warnings"]


def test_background_figure_function():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    import pandas as pd

    from ptv import plot

    s = WallScene(outside=0.7)
    _, bg = _background(s, n=10)
    walls = find_walls(bg, um_per_px=s.um_per_px, warn=False)
    labels = np.zeros(bg.shape, int)
    labels[30:50, 100:130] = 1
    ax = plot.background(bg.image, walls=walls, labels=labels,
                         detections=pd.DataFrame({"x": [20.0, 60.0], "y": [40.0, 30.0]}), frame=3)
    assert ax.get_aspect() == 1.0 and "walls (detected" in ax.get_title()
    plt.close(ax.figure)
    ax = plot.background(bg.image, walls=ChannelWalls(False, np.zeros(2), np.zeros(2), 0.0, reason="x"))
    assert "no channel walls" in ax.get_title()
    plt.close(ax.figure)


def test_old_import_paths():
    from ptv.detect import find_walls as a
    from ptv.detect._background import ChannelWalls as c
    from ptv.detect._background import find_walls as b

    assert a is b and c is ChannelWalls
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        import ptv.detect._background as mod

        with pytest.raises(AttributeError):
            mod.no_such_name  # noqa: B018


@pytest.mark.slow
def test_pair_video_with_step_walls_finds_both_cells(tmp_path):
    # The case: a ptv.synth pair whose walls are a step to a darker PDMS (no
    # dark line).  Before: no walls found, so no cell detection ("0 cells"); now the
    # pair and its gap.  90 frames of 64 x 480 px.
    from ptv.synth import Optics, cell_axis_extent, make_scene, write_synthetic

    frame = (64, 480)
    probe = make_scene("cluster", d_rbc_um=8.0, frame_shape=frame)
    trail, lead = probe.cells
    cell_x = cell_axis_extent(lead)[1] - cell_axis_extent(trail)[0] + 1.0  # the pair starts in view
    scene = make_scene("cluster", d_rbc_um=8.0, frame_shape=frame, cell_x_um=cell_x, trapped_tracers=4,
                       trapped_clearance_um=1.5, optics=Optics(wall_contrast=0.0, outside_level=0.7))
    paths = write_synthetic(tmp_path / "pair_step.avi", scene, 90, seed=5)
    s = ptv.analyze_video(paths["video"], processes=1).summary
    w = s["walls_px"]
    half = 0.5 * scene.channel_width_um / scene.um_per_px
    assert w["source"] == "detected" and w["appearance"] == "step, darker outside"
    # the 1 px goal (measured 0.08 and 0.09 px)
    assert w["top"] == pytest.approx(scene.y_axis_px - half, abs=1.0)
    assert w["bottom"] == pytest.approx(scene.y_axis_px + half, abs=1.0)
    assert s["scene"] == "pair" and len(s["cells"]) == 2 and not s["warnings"]
    assert s["d_rbc_um"] == pytest.approx(8.0, abs=0.3)  # the goal, 0.3 um (measured 7.92)


def test_walls_of_a_mirrored_video_are_in_its_own_columns(step_video, tmp_path):
    # flow towards -x: the pipeline mirrors the frames; the user's walls (and the
    # reported ones) are in the video's own columns
    path, s = step_video
    side = tmp_path / "left.avi"
    side.write_bytes(path.read_bytes())
    write_sidecar(side, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, flow_direction="-x",
                                        walls_px=[s.top, s.bottom + 1.0, 0.005]))
    w = ptv.analyze_video(side, processes=1).summary["walls_px"]
    assert (w["top"], w["bottom"], w["tilt"]) == pytest.approx((s.top, s.bottom + 1.0, 0.005), abs=1e-9)
    m = user_walls([10.0, 60.0, 0.01], (80, 256)).mirrored(256)
    assert m.top[0] == pytest.approx(10.0 + 0.01 * 255) and m.top[1] == pytest.approx(-0.01)
    assert m.mirrored(256).top == pytest.approx([10.0, 0.01])


def test_blobs_too_small_for_cells_are_said_on_stderr(tmp_path, capsys):
    # walls found, a dark blob of 86 px (4.6 um^2 drawn; it segments a little larger)
    # moving through: tracked, but below the 10 um^2 of a red cell, so no cell; the
    # one-line output says so
    s = WallScene(rows=64, cols=192, outside=0.7, axis_offset_px=0.0, tilt=0.0, cells=1, cell_axes_px=(5.0, 5.5))
    path = tmp_path / "small.avi"
    write_avi(path, iter(frames(s, 40, seed=9)), fps=9000.0)
    write_sidecar(path, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, tracer_polarity="dark"))
    assert main(["--quiet", "analyze", str(path), "--processes", "1", "--no-figures", "-o", str(tmp_path / "o")]) == 0
    err = capsys.readouterr().err
    assert "warning: no cells found" in err, err


def test_pipeline_falls_back_on_the_motion_band(tmp_path):
    # no walls drawn, tracers streaming in a 52 px band: the walls from the motion,
    # said to be rough (summary and warnings)
    s = _many_tracers(rows=72, cols=192, walls=False, axis_offset_px=0.0, tilt=0.0)
    path = tmp_path / "band.avi"
    write_avi(path, iter(frames(s, 120, seed=10)), fps=9000.0)
    write_sidecar(path, ptv.Acquisition(fps=9000.0, um_per_px=s.um_per_px, tracer_polarity="dark"))
    summary = ptv.analyze_video(path, processes=1).summary
    w = summary["walls_px"]
    assert w["source"] == "motion" and w["uncertainty_px"] >= 2.0
    # within the uncertainty it states
    assert abs(w["top"] - s.top) <= w["uncertainty_px"] and abs(w["bottom"] - s.bottom) <= w["uncertainty_px"]
    assert any("band where things move" in m for m in summary["warnings"])


@pytest.mark.parametrize("outside", [0.85, 1.0])
def test_a_line_wall_with_darker_pdms_beyond_is_centred_on_the_wall(outside, monkeypatch):
    """ptv.synth's "line" walls: a dark line (sigma 0.3 um) on a step to the PDMS level
    ``outside`` beyond it.  A line alone fitted to a line on a step is pulled to the
    darker side (0.24-0.27 px outwards on each wall at 0.85, over four sub-pixel phases:
    the channel 12.11-12.12 um for 12.00, what ptv compare's scene took); the line with
    the step beside it is centred on the wall (``ptv.detect._walls._LINE_STEP``, an
    option off by default: see there)."""
    import ptv.detect._walls as walls_module
    from ptv.detect._background import Background
    from ptv.synth._optics import Optics, background_rows

    monkeypatch.setattr(walls_module, "_LINE_STEP", 0.1)

    um, width = 0.228, 12.0
    errs, widths = [], []
    for axis in (39.5, 39.73, 40.0, 40.25):
        b = background_rows(80, y_axis_px=axis, um_per_px=um, width_um=width, optics=Optics(outside_level=outside))
        img = np.repeat(150.0 * b[:, None], 256, axis=1).astype(np.float32)
        img += np.random.default_rng(0).normal(0, 0.3, img.shape).astype(np.float32)
        bg = Background(image=img, sigma=np.full(img.shape, 0.3, np.float32), frames_used=np.arange(1))
        w = find_walls(bg, um_per_px=um, channel_width_um=width, warn=False)
        half = width / 2 / um
        errs += [float(w.top[0]) - (axis - half), float(w.bottom[0]) - (axis + half)]
        widths.append((float(w.bottom[0]) - float(w.top[0])) * um)
        assert ("step" in w.appearance) == (outside != 1.0), w.appearance
    # with the step: within 0.2 px on each wall (measured 0.06-0.15 px, either way: the
    # line's depth is scaled by the PDMS level beyond the wall, a shape the additive
    # model does not have, and the inner halo; a line alone: 0.24-0.27 px, all
    # outwards), the width within 0.07 um (0.6 %) on each phase and 0.03 um on their
    # mean; without the step (a line alone fits) as before: 0.035 px outwards (the faint
    # bright halo inside the line)
    assert np.max(np.abs(errs)) <= (0.2 if outside != 1.0 else 0.04), errs
    assert np.max(np.abs(np.array(widths) - width)) <= 0.07, widths
    assert abs(np.mean(widths) - width) <= 0.03, widths
