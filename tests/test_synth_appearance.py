"""The appearance matrix of ptv.synth: every option does what it claims, on the rendered numbers,
and none changes the ground truth."""

import dataclasses

import numpy as np
import pytest
from scipy import stats

import ptv
from ptv.errors import InputError
from ptv.io import read_sidecar
from ptv.synth import (Camera, CellSpec, Optics, Scene, h264_encoder, iter_render_looks, make_scene, render,
                       write_synthetic)
from ptv.synth._optics import add_rings, add_spots, background_rows, ring_spots, spot_sigma_px, vignetting_map
from ptv.synth._sprites import CellSprite

UM = 13.7 / 60.0  # default um/px


def _flat(rows=16, cols=64, optics=None, camera=None, **kw):
    """A scene with nothing in it: a uniform background (no walls drawn), no tracers."""
    optics = optics or Optics(wall_style="none")
    return Scene(kind="custom", frame_shape=(rows, cols), tracers_in_view=0, optics=optics,
                 camera=camera or Camera(), **kw)


def _cell_scene(**optics):
    cell = CellSpec("croissant", x_um=20.0)
    return Scene(kind="custom", cells=(cell,), v_rbc_mm_s=2.0, frame_shape=(64, 192), tracers_in_view=12,
                 optics=Optics(**optics))


# -- ground truth ---------------------------------------------------------------------------
LOOKS = [dict(wall_style="halo"), dict(wall_style="step", outside_level=1.3), dict(cell_style="rim"),
         dict(cell_style="halo"), dict(cell_style="section"), dict(cell_style="low"), dict(tracer_style="rings"),
         dict(vignetting=0.2, flicker=0.05, flicker_jitter=0.02, gradient_x=0.3, drift=0.2),
         dict(mode="fluorescence", tracer_style="rings")]


def test_appearance_options_leave_the_truth_unchanged_and_looks_render_as_alone():
    base = _cell_scene()
    frames0, truth0 = render(base, 5, seed=4)
    looks = [dataclasses.replace(base, optics=Optics(**kw)) for kw in LOOKS]
    looks.append(dataclasses.replace(base, camera=Camera.preset("scmos")))
    looks.append(dataclasses.replace(base, camera=Camera(full_scale_fraction=0.97)))
    together = [[] for _ in range(len(looks) + 1)]
    for chunks, _, _ in iter_render_looks(base, [base] + looks, 5, seed=4, chunk_frames=2):
        for acc, c in zip(together, chunks):
            acc.append(c)
    assert np.array_equal(np.concatenate(together[0]), frames0)
    for look, acc in zip(looks, together[1:]):
        frames, truth = render(look, 5, seed=4)
        # same seed: the very same truth tables (positions, in_focus, nose/rear/tail)
        assert truth.tracers.equals(truth0.tracers), look.optics
        assert truth.cells.equals(truth0.cells), look.optics
        assert truth.params["walls_px"] == truth0.params["walls_px"]
        # rendered together with other looks: bit for bit the look rendered alone
        assert np.array_equal(np.concatenate(acc), frames)
        if look.camera == base.camera and look.optics.mode == base.optics.mode:
            assert not np.array_equal(frames, frames0)  # the option does change the picture
    with pytest.raises(InputError):  # a look may not move things
        next(iter_render_looks(base, [dataclasses.replace(base, optics=Optics(focus_z_um=1.0))], 2, seed=1))


def test_walls_truth_is_the_rendered_wall():
    scene = make_scene("poiseuille", frame_shape=(80, 64))
    top, bottom = scene.walls_px
    assert bottom - top == pytest.approx(12.0 / scene.um_per_px)
    assert (top + bottom) / 2 == pytest.approx(39.5)
    # the dark line's minimum, sampled at a tenth of a pixel, lies on the truth wall
    fine = background_rows(800, y_axis_px=399.5, um_per_px=UM / 10, width_um=12.0, optics=Optics())
    assert abs(np.argmin(fine[:400]) - (399.5 - 6.0 / (UM / 10))) <= 1.0
    # and so does the half-way point of a step
    step = background_rows(800, y_axis_px=399.5, um_per_px=UM / 10, width_um=12.0,
                           optics=Optics(wall_style="step", outside_level=0.5))
    assert abs(np.argmin(np.abs(step[:400] - 0.75)) - (399.5 - 6.0 / (UM / 10))) <= 1.0


# -- walls ----------------------------------------------------------------------------------
def _row_means(optics, n_frames=4, rows=80):
    scene = Scene(kind="custom", frame_shape=(rows, 64), tracers_in_view=0, optics=optics)
    frames, truth = render(scene, n_frames, seed=1)
    return frames.astype(float).mean(axis=(0, 2)), scene, truth


@pytest.mark.parametrize("level", [0.7, 1.3])
def test_step_walls_reach_the_outside_level_without_a_line(level):
    prof, scene, _ = _row_means(Optics(wall_style="step", outside_level=level))
    top, bottom = scene.walls_px
    inside = prof[int(top) + 4:int(bottom) - 3].mean()
    outside = np.concatenate([prof[:int(top) - 3], prof[int(bottom) + 5:]]).mean()
    # 4 frames x 64 columns x ~10 rows of ~2 % shot noise and 8-bit rounding: 0.5 %
    assert outside / inside == pytest.approx(level, rel=0.01)
    # no line: the profile is monotonic from the channel to the PDMS (within the noise)
    edge = prof[int(top) - 3:int(top) + 4]
    steps = np.diff(edge) * (1 if level < 1 else -1)
    assert np.all(steps >= -1.0), edge
    # the step is half-way at the truth wall row (interpolated)
    half = 0.5 * (inside + outside)
    rows = np.arange(len(prof))
    seg = slice(int(top) - 3, int(top) + 4)
    order = np.argsort(prof[seg])
    y_half = np.interp(half, prof[seg][order], rows[seg][order])
    assert y_half == pytest.approx(top, abs=0.3)


def test_halo_walls_are_a_bright_band_at_the_wall():
    prof, scene, _ = _row_means(Optics(wall_style="halo"))
    top, bottom = scene.walls_px
    inside = prof[int(top) + 6:int(bottom) - 5].mean()
    outside = prof[:int(top) - 5].mean()
    for wall in (top, bottom):
        k = int(round(wall))
        band = prof[k - 1:k + 2].max()
        # the peak: (1 + 0.85) / 2 (the step's middle) x (1 + 0.55 / 2) = 1.18, a little less
        # averaged over the 0.23 um pixel: > 1.12 x the channel, > 1.3 x the PDMS (0.85)
        assert band > 1.12 * inside and band > 1.3 * outside
        assert abs(k - 1 + np.argmax(prof[k - 1:k + 2]) - wall) <= 1.0
    assert outside / inside == pytest.approx(0.85, rel=0.01)


def test_line_on_a_step_and_walls_out_of_view():
    prof, scene, _ = _row_means(Optics(outside_level=0.6))
    top = scene.walls_px[0]
    inside = prof[int(top) + 5:40].mean()
    assert prof[:int(top) - 3].mean() / inside == pytest.approx(0.6, rel=0.01)
    assert prof[int(round(top))] < 0.6 * inside  # the dark line on top of the step
    # "none": a uniform background; the frame may lie inside the channel (44 rows = 10 um)
    with pytest.raises(InputError):
        Scene(kind="custom", frame_shape=(44, 64), tracers_in_view=0)
    scene = Scene(kind="custom", frame_shape=(44, 128), tracers_in_view=20, optics=Optics(wall_style="none"))
    frames, truth = render(scene, 3, seed=2)
    prof = np.median(frames.astype(float), axis=(0, 2))
    assert prof.std() / prof.mean() < 0.01
    top, bottom = scene.walls_px
    assert top < -0.5 and bottom > 43.5 and truth.params["walls_in_view"] is False
    assert truth.params["walls_px"] == [top, bottom]
    # the truth holds only the tracers in the frame
    assert len(truth.tracers) and truth.tracers["y"].between(-0.5, 43.5).all()


# -- illumination ---------------------------------------------------------------------------
def test_vignetting_corner_to_centre_ratio():
    frames, _ = render(_flat(48, 96, optics=Optics(wall_style="none", vignetting=0.2)), 8, seed=3)
    m = frames.astype(float).mean(axis=0)
    def ratio(img):
        corners = np.mean([img[:3, :3].mean(), img[:3, -3:].mean(), img[-3:, :3].mean(), img[-3:, -3:].mean()])
        return corners / img[22:26, 46:50].mean()

    # 1 - 0.2 r^2 with r = 1 at the corners: the 3 x 3 corner patches average r^2 = 0.907,
    # so 0.8186 against the centre's 0.9998: 0.8126; 8 frames x 36 px of 2.2 % noise
    # and 8-bit rounding of ~125 counts: 0.2 %
    assert ratio(m) == pytest.approx(0.8126, abs=0.006)
    assert ratio(vignetting_map((48, 96), 0.2)) == pytest.approx(0.8126, abs=1e-4)


def test_flicker_is_a_global_sinusoid_of_the_stated_amplitude():
    n = 90  # one 100 Hz period at 9000 frames/s
    frames, _ = render(_flat(optics=Optics(wall_style="none", flicker=0.05)), n, seed=5)
    f = frames.astype(float)
    means = f.mean(axis=(1, 2))
    t = np.arange(n) / 9000.0
    A = np.column_stack([np.ones(n), np.sin(2 * np.pi * 100 * t), np.cos(2 * np.pi * 100 * t)])
    c, *_ = np.linalg.lstsq(A, means, rcond=None)
    # per-frame means of 1024 px with 2.2 % noise: 0.07 % each; 90 of them fit the amplitude to 0.02 %
    assert np.hypot(c[1], c[2]) / c[0] == pytest.approx(0.05, abs=0.002)
    resid = means - A @ c
    assert resid.std() / c[0] < 0.002
    # global: each frame is the mean frame times one factor (left and right halves agree)
    left, right = f[:, :, :32].mean(axis=(1, 2)), f[:, :, 32:].mean(axis=(1, 2))
    assert np.corrcoef(left, right)[0, 1] > 0.99


def test_jitter_drift_and_gradient():
    n = 60
    frames, _ = render(_flat(optics=Optics(wall_style="none", flicker_jitter=0.02)), n, seed=6)
    rel = frames.astype(float).mean(axis=(1, 2))
    # relative rms of the per-frame means: 2 % jitter (+0.07 % noise); 60 frames give +-18 % on it
    assert rel.std() / rel.mean() == pytest.approx(0.02, rel=0.3)
    frames, _ = render(_flat(optics=Optics(wall_style="none", drift=0.2)), 11, seed=6)
    means = frames.astype(float).mean(axis=(1, 2))
    assert means[-1] / means[0] == pytest.approx(1.2, abs=0.01)
    assert np.all(np.diff(means) > 0)  # a steady ramp: 2 % per frame against 0.07 % noise
    frames, _ = render(_flat(optics=Optics(wall_style="none", gradient_x=0.3)), 4, seed=6)
    cols = frames.astype(float).mean(axis=(0, 1))
    # (1 + 0.15) / (1 - 0.15) between the last and the first column; 64 px per column: 0.3 %
    assert cols[-4:].mean() / cols[:4].mean() == pytest.approx((1 + 0.15 * 61 / 63) / (1 - 0.15 * 61 / 63), rel=0.01)
    with pytest.raises(InputError):
        Optics(gradient_x=1.0)
    with pytest.raises(InputError):
        Optics(drift=0.8)


# -- camera ---------------------------------------------------------------------------------
def test_scmos_photon_transfer_offset_and_gain():
    means, variances = [], []
    for level in (500.0, 2000.0, 8000.0):
        cam = Camera.preset("scmos", background_e=level)
        frames, _ = render(_flat(32, 64, camera=cam), 2, seed=7)
        assert frames.dtype == np.uint16
        f = frames.astype(float)
        means.append(f.mean())
        variances.append(np.var(f[1] - f[0]) / 2)  # temporal: no fixed pattern in it
        # the offset: mean = 100 + 2.17 ADU/e x electrons (4096 px: 0.05 % at 500 e-)
        assert f.mean() == pytest.approx(100 + 2.17 * level, rel=0.003)
    slope, intercept = np.polyfit(np.array(means) - 100, variances, 1)
    # photon transfer: var = g (mean - offset) + (g r)^2, g = 2.17, r = 1.6 e-;
    # the variance of 2048 differences has 3 % (1 sigma) error: slope to 4 %
    assert slope == pytest.approx(2.17, rel=0.06)
    dark, _ = render(_flat(32, 64, camera=Camera.preset("scmos", background_e=1e-9)), 2, seed=8)
    # no light: the offset and the read noise 2.17 x 1.6 = 3.5 ADU (rounding adds 1/12)
    assert dark.mean() == pytest.approx(100, abs=0.2)
    assert dark.astype(float).std() == pytest.approx(np.sqrt((2.17 * 1.6) ** 2 + 1 / 12), rel=0.05)


def test_twelve_bits_in_sixteen_and_saturation():
    frames, _ = render(_flat(32, 64, camera=Camera.preset("highspeed12", full_scale_fraction=0.97)), 3, seed=9)
    assert frames.dtype == np.uint16 and frames.max() == 4095  # clipped at the 12-bit full scale
    frames, _ = render(_flat(32, 64, camera=Camera(full_scale_fraction=0.97, read_noise_e=0.0)), 4, seed=9)
    clipped = np.mean(frames == 255)
    # background 0.97 x 255 = 247.35 counts, noise 255 x 0.97 / 2000 x sqrt(2000) = 5.53 counts:
    # P(N > 254.5) = P(Z > 1.29) = 0.098; 8192 px: +-0.01
    g = 0.97 * 255 / 2000
    expect = stats.norm.sf((254.5 - 247.35) / (g * np.sqrt(2000)))
    assert clipped == pytest.approx(expect, abs=0.015)
    frames, _ = render(_flat(32, 64), 4, seed=9)
    assert np.mean(frames == 255) == 0  # the default leaves head-room
    for bad in (dict(adc_bits=12), dict(bit_depth=16, adc_bits=17), dict(full_scale_fraction=0.0),
                dict(offset_adu=300.0)):
        with pytest.raises(InputError):
            Camera(**bad)
    with pytest.raises(InputError):
        Camera.preset("phantom")


# -- compression ----------------------------------------------------------------------------
CODECS = ["mjpeg", pytest.param("h264", marks=pytest.mark.skipif(h264_encoder() is None,
                                                                  reason="no H.264 encoder (pip install av)"))]


@pytest.mark.parametrize("codec", CODECS)
def test_compressed_round_trip(tmp_path, codec):
    scene = make_scene("poiseuille", frame_shape=(64, 128), tracers_in_view=10)
    raw, _ = render(scene, 12, seed=10)
    path = tmp_path / ("v.avi" if codec == "mjpeg" else "v.mp4")
    paths = write_synthetic(path, scene, 12, seed=10, fmt=codec)
    video = ptv.open_video(paths["video"])
    assert len(video) == 12 and video.frame_shape == (64, 128) and video.dtype == np.uint8
    assert video.fps == 9000.0  # from the sidecar
    back = np.stack([video[i] for i in range(12)]).astype(float)
    err = np.abs(back - raw)
    # lossy but faithful: the mean error a few counts against a 2 % (3 count) noise
    assert 0 < err.mean() < 4.0
    assert abs(back.mean() - raw.mean()) < 1.5
    side = read_sidecar(paths["video"])["synthetic"]["compression"]
    assert side["codec"] == codec
    with pytest.raises(InputError):
        write_synthetic(tmp_path / "w.avi", scene, 2, seed=1, fmt=codec, quality=50, crf=20)
    with pytest.raises(InputError):
        write_synthetic(tmp_path / "w.tif", make_scene("poiseuille", frame_shape=(64, 64), bit_depth=16), 2,
                        seed=1, fmt=codec)


def test_mjpeg_quality_changes_the_error(tmp_path):
    scene = make_scene("poiseuille", frame_shape=(64, 128), tracers_in_view=10)
    raw, _ = render(scene, 4, seed=11)
    errs = []
    for q in (30, 95):
        p = write_synthetic(tmp_path / f"q{q}.avi", scene, 4, seed=11, fmt="mjpeg", quality=q)["video"]
        v = ptv.open_video(p)
        errs.append(np.abs(np.stack([v[i] for i in range(4)]).astype(float) - raw).mean())
    assert errs[1] < errs[0]


# -- cells ----------------------------------------------------------------------------------
def _axis_contrast(style, **kw):
    """The cell's contrast along the channel axis row, on the fine grid of the default style."""
    scene = _cell_scene(cell_style=style, **kw)
    sp = CellSprite(scene, scene.cells[0], 0)
    ref = CellSprite(_cell_scene(), scene.cells[0], 0)
    n = int(round((ref.x_start - sp.x_start) / sp.fine))  # halo, section: a wider grid around it
    row = int(round(scene.y_axis_px)) - sp.rows[0]
    return sp.contrast[row, n:n + ref.contrast.shape[1]], sp


def test_cell_styles_profiles_across_the_cell():
    filled, _ = _axis_contrast("filled")
    rim, _ = _axis_contrast("rim")
    halo, _ = _axis_contrast("halo")
    low, _ = _axis_contrast("low")
    section, _ = _axis_contrast("section")
    body = filled > 0.5 * filled.max()
    assert filled.max() > 0.4
    # rim: the dark outline kept, the body at the background level between the rims
    inner = np.nonzero(filled > 0.1)[0]
    mid = (inner[0] + inner[-1]) // 2
    assert rim.max() > 0.3 and rim[mid - 2:mid + 3].max() < 0.5 * filled[mid - 2:mid + 3].min()
    # halo: brighter than the background just outside the outline, the body darker
    assert halo.min() < -0.2 and halo[mid] > 0.1
    bright = np.nonzero(halo < -0.1)[0]
    assert bright.min() < inner[0] and bright.max() > inner[-1]  # on both ends of the cell
    # low: a third of the contrast
    assert low.max() == pytest.approx(filled.max() / 3, rel=0.05)
    # section: the in-focus section dark, the rest of the body faint
    assert section.max() > 0.6
    faint = (filled > 0.2) & (section < 0.12)
    assert faint.sum() >= 5, "no faint out-of-focus part on the axis"
    assert body.any()


def test_halo_cells_render_brighter_than_the_background():
    scene = _cell_scene(cell_style="halo")
    frames, truth = render(scene, 1, seed=12)
    f = frames[0].astype(float)
    bg = np.median(f[20:44, 150:])  # the channel away from the cell
    nose = truth.cells["nose_x"].iloc[0]
    ahead = f[28:36, int(nose) + 2:int(nose) + 5]  # 0.5-1 um in front of the nose
    assert ahead.mean() > 1.15 * bg


# -- tracers --------------------------------------------------------------------------------
def _radial(dz, optics):
    img = np.zeros((61, 61))
    core, R, w, peak = ring_spots(np.array([dz]), optics, UM)
    sig = spot_sigma_px(np.array([dz]), optics, UM)
    mass = optics.tracer_contrast * 2 * np.pi * (optics.sigma0_um / UM) ** 2
    add_spots(img, np.array([30.0]), np.array([30.0]), sig, core * mass)
    add_rings(img, np.array([30.0]), np.array([30.0]), R, w, peak)
    yy, xx = np.mgrid[:61, :61]
    r = np.hypot(xx - 30, yy - 30)
    prof = np.array([img[(r >= a - 0.5) & (r < a + 0.5)].mean() for a in range(25)])
    return prof, float(R[0])


def test_rings_dark_centre_bright_ring_above_focus_and_inverted_below():
    opt = Optics(tracer_style="rings")
    prof, R = _radial(3.0, opt)  # above focus
    assert R == pytest.approx(0.5 * 3.0 / UM)  # ring radius grows as ring_slope |dz|: 6.6 px
    assert prof[0] > 0.03  # dark centre (the spot image darkens: positive)
    k = int(np.argmin(prof))
    assert abs(k - R) <= 1 and prof[k] < -0.05  # bright ring (negative) at the radius
    assert abs(prof[int(2 * R) + 3]) < 0.005  # nothing far out
    prof, R = _radial(-3.0, opt)  # below focus: bright centre, dark ring (the recording's look)
    assert prof[0] < -0.01 and abs(int(np.argmax(prof[3:])) + 3 - R) <= 1 and prof[3:].max() > 0.05
    # the ring grows with defocus
    assert _radial(4.0, opt)[1] > _radial(2.0, opt)[1]
    # in focus the rings style is the Gaussian
    core, _, _, peak = ring_spots(np.array([0.0]), opt, UM)
    assert core[0] == 1.0 and peak[0] == 0.0
    # fluorescence: the ring is bright (adds light) on both sides of focus
    fl = Optics(tracer_style="rings", mode="fluorescence")
    for dz in (-3.0, 3.0):
        prof, R = _radial(dz, fl)
        assert prof[0] > 0 and prof[int(round(R))] > 0.02


def test_rings_show_in_rendered_frames():
    kw = dict(frame_shape=(64, 256), tracers_in_view=40)
    g, _ = render(make_scene("poiseuille", **kw), 2, seed=13)
    r, _ = render(make_scene("poiseuille", tracer_style="rings", **kw), 2, seed=13)
    inside = slice(12, 52)
    bg = np.median(g[:, inside])
    # rings bring pixels well above the background (bright rings and centres); the Gaussian style does not
    assert np.mean(r[:, inside] > bg + 15) > 5 * max(np.mean(g[:, inside] > bg + 15), 1e-4)


# -- make_scene and the CLI -----------------------------------------------------------------
def test_make_scene_flat_options_and_presets():
    sc = make_scene("poiseuille", wall_style="step", outside_level=1.2, cell_style="rim", tracer_style="rings",
                    gradient_x=0.1, drift=-0.1, camera="scmos", full_scale_fraction=0.8)
    assert (sc.optics.wall_style, sc.optics.outside_level, sc.optics.cell_style, sc.optics.tracer_style) == \
        ("step", 1.2, "rim", "rings")
    assert (sc.optics.gradient_x, sc.optics.drift) == (0.1, -0.1)
    assert sc.camera.bit_depth == 16 and sc.camera.offset_adu == 100.0 and sc.camera.full_scale_fraction == 0.8
    assert make_scene("poiseuille") == make_scene("poiseuille", wall_style=None, camera=None)
    for bad in (dict(wall_style="dotted"), dict(cell_style="ghost"), dict(tracer_style="airy"),
                dict(flicker_jitter=0.5)):
        with pytest.raises(InputError):
            make_scene("poiseuille", **bad)


def test_cli_appearance_options(tmp_path):
    out = tmp_path / "p.tif"
    assert ptv.cli.main(["-q", "synth", "poiseuille", "-o", str(out), "-n", "3", "--size", "64", "64",
                         "--wall-style", "step", "--outside-level", "1.2", "--cell-style", "rim",
                         "--tracer-style", "rings",
                         "--camera", "scmos", "--flicker", "0.03", "--gradient", "0.1", "--drift", "0.05"]) == 0
    side = read_sidecar(out)
    assert side["optics"]["wall_style"] == "step" and side["optics"]["outside_level"] == 1.2
    assert side["optics"]["tracer_style"] == "rings" and side["camera"]["bit_depth"] == 16
    assert side["synthetic"]["walls_px"][1] - side["synthetic"]["walls_px"][0] == pytest.approx(12.0 / UM)
    assert ptv.open_video(out)[0].dtype == np.uint16
    mj = tmp_path / "m.avi"
    assert ptv.cli.main(["-q", "synth", "poiseuille", "-o", str(mj), "-n", "3", "--size", "64", "64",
                         "--codec", "mjpeg", "--quality", "60"]) == 0
    assert len(ptv.open_video(mj)) == 3 and read_sidecar(mj)["synthetic"]["compression"]["quality"] == 60
    # 16 bit into a compressed file: one clear error, exit 2
    assert ptv.cli.main(["synth", "poiseuille", "-o", str(tmp_path / "x.avi"), "--size", "64", "64",
                         "--camera", "scmos", "--codec", "mjpeg"]) == 2
