"""The noise model of a compressed video's frames (ptv.detect._frame_noise).

H.264 smooths a camera's pixel noise away: most neighbours become equal and the
trimmed neighbour-difference estimate of the pixel variance fell to 0 (the model's
floor of 1e-12 ADU^2), so that every fit's chi-square was ~1e7 times its degrees of
freedom (no window was ever split) and every ep ~1e3-1e6 times too small.  Such frames
now get the variance their matched filter sees.  Known truth: tests/_foreign.py's
duct (no cells), 24 frames, raw and through H.264 at crf 20.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from _foreign import ForeignScene, render
from ptv.detect import locate_block
from ptv.detect._frame_noise import _noise_model_of
from ptv.synth import h264_encoder

pytestmark = pytest.mark.skipif(h264_encoder() is None, reason="no H.264 encoder (PyAV)")


@pytest.fixture(scope="module")
def videos(tmp_path_factory):
    import ptv
    from ptv.synth._encode import write_compressed

    scene = ForeignScene(cells=0, n_frames=24, cols=320, n_free=30)
    frames, truth = render(scene)
    path = tmp_path_factory.mktemp("h264") / "v.mp4"
    write_compressed(path, iter(frames), codec="h264", fps=scene.fps, crf=20)
    video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
    decoded = np.array([np.asarray(video[k]) for k in range(len(video))])
    top, bottom = scene.walls_px
    mask = np.zeros(frames.shape[1:], bool)
    mask[int(np.ceil(top)) + 1:int(bottom), :] = True
    return scene, truth, frames, decoded, mask


def _scores(scene, truth, frames, mask):
    """In-focus recall (|z| < 1 um, 4 px inside the walls), the fractions of detections
    within 1 px of a visible tracer and farther than 4 px from every one, and (x -
    x_true) / ep_x of the lone in-focus ones."""
    df, _, _ = locate_block(frames, 5, polarity="dark", mask=mask)
    top, bottom = scene.walls_px
    tt = truth["tracers"]
    hit = n_want = n_true = n_far = 0
    z = []
    for t in range(len(frames)):
        g, q = df[df.frame == t], tt[tt.frame == t]
        xy, vis = q[["x", "y"]].to_numpy(), q["visible"].to_numpy()
        want = vis & (np.abs(q["z_um"].to_numpy()) < 1.0) & (xy[:, 1] > top + 4) & (xy[:, 1] < bottom - 4)
        want &= (xy[:, 0] > 3) & (xy[:, 0] < scene.cols - 4)
        found = g[["x", "y"]].to_numpy()
        d, i = cKDTree(found).query(xy[want], distance_upper_bound=1.0)
        hit += int(np.isfinite(d).sum())
        n_want += int(want.sum())
        near = cKDTree(xy[vis]).query(found)[0]
        n_true += int((near <= 1.0).sum())
        n_far += int((near > 4.0).sum())
        lone = cKDTree(xy[vis]).query(xy[want], k=2)[0][:, 1] > 4
        sel = np.isfinite(d) & lone
        z.extend((g["x"].to_numpy()[i[sel]] - xy[want][sel, 0]) / g["ep_x"].to_numpy()[i[sel]])
    return hit / n_want, n_true / len(df), n_far / len(df), np.asarray(z)


def test_raw_frames_keep_the_camera_noise(videos):
    scene, truth, frames, _, mask = videos
    var = _noise_model_of([frames[k] for k in (0, 8, 16, 23)], [mask] * 4, "auto", None, None, None, 5)[2]
    # the camera: 1800 e/px at the plasma's level 0.6 of 255 ADU, read noise 6 e
    gain = 0.6 * 255 / 1800
    truth_var = gain * gain * (1800 + 6.0**2)
    # the trimmed neighbour estimate (8000 pairs: 1.6 % precision; the channel's texture a few %)
    assert truth_var / 1.1 < var < truth_var * 1.1
    recall, precision, _, z = _scores(scene, truth, frames, mask)
    assert recall >= 0.95 and precision >= 0.95
    # ep calibrated on the raw camera: ~140 lone tracers, the spread known to ~6 %
    assert 0.8 < np.std(z) < 1.2, np.std(z)


def test_h264_frames_get_the_noise_their_filter_sees(videos):
    scene, truth, frames, decoded, mask = videos
    zeros = np.mean(np.diff(decoded[5][mask[:, 0]].astype(int), axis=1) == 0)
    assert zeros > 0.6  # the codec's smoothing: a camera with a noise above 0.5 ADU gives under 0.52
    var = _noise_model_of([decoded[k] for k in (0, 8, 16, 23)], [mask] * 4, "auto", None, None, None, 5)[2]
    # not the floor of 1e-12 (before); not above the camera's own (the codec removes noise)
    assert 1.0 < var < 13.0, var
    recall, precision, far, z = _scores(scene, truth, decoded, mask)
    # the split now runs (the chi-square means something): bench_recall_loss's h264-crf20
    # in-focus recall 0.784 -> 0.847 (crowded pairs); here (sparse) 0.972 both.  It fits more
    # of the defocused tracers (|z| ~2.4 um), which the codec blurs, 1-4 px off (53 of 382
    # detections, 17 of 324 before: precision within 1 px 0.79, 0.88 before), but
    # invents nothing: detections beyond 4 px of every tracer 6.8 %, 7.1 % before
    assert recall >= 0.95, recall
    assert far < 0.1 and precision > 0.7, (far, precision)
    # ep: ~7000 x too small before; the codec's errors are correlated over a spot, so a
    # white-noise ep stays 3-6 x too small (measured 4.6): a known limit, not calibrated
    assert np.std(z) < 10.0, np.std(z)
