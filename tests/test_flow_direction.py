"""The flow direction seen in the frames (ptv.detect._direction) and the pipeline's use of it."""

import json
from pathlib import Path

import numpy as np
import pytest

from _foreign import FPS, UM_PER_PX, ForeignScene, render
from ptv.detect._direction import flow_direction
from ptv.io import open_video, write_avi

SAMPLE = Path(__file__).resolve().parents[1] / "sample_videos" / "cluster.avi"


@pytest.fixture(scope="module")
def foreign():
    # slow cells (1 mm/s: half a pixel per frame) and tracers, 60 frames
    frames, _ = render(ForeignScene(n_frames=60, n_trapped=4, n_free=20))
    return frames


def test_either_way_from_the_frames(foreign):
    right = flow_direction(foreign)
    left = flow_direction(np.ascontiguousarray(foreign[:, :, ::-1]))
    # every pair of the block shifts (cells and tracers move 0.5-1.6 px per frame)
    assert right.direction == "+x" and right.n_minus == 0 and right.n_plus >= 0.9 * right.n_pairs
    assert left.direction == "-x" and left.n_plus == 0 and left.n_minus >= 0.9 * left.n_pairs


def test_undecided_without_flow():
    rng = np.random.default_rng(3)
    # noise only, and the same scene each frame: nothing moves, nothing is decided
    assert not flow_direction(rng.poisson(100.0, (40, 64, 256)).astype(np.uint8))
    frame = rng.poisson(100.0, (64, 256)).astype(np.uint8)
    assert not flow_direction(np.repeat(frame[None], 40, axis=0))
    assert not flow_direction(np.zeros((1, 64, 256), np.uint8))


@pytest.fixture(scope="module")
def both_ways(tmp_path_factory):
    """The sample pair analysed as stored and mirrored (flow right to left), no sidecar."""
    from ptv import analyze_video

    folder = tmp_path_factory.mktemp("direction")
    with open_video(SAMPLE) as video:
        frames = np.stack([video[i] for i in range(len(video))])
    out = {}
    for name, stack in (("right", frames), ("left", frames[:, :, ::-1])):
        path = folder / f"{name}.avi"
        write_avi(path, list(np.ascontiguousarray(stack)), fps=FPS)
        res = analyze_video(path, fps=FPS, um_per_px=0.22833333333333333, polarity="dark", processes=1)
        out[name] = json.loads(json.dumps(res.summary, default=str))
    return out


def test_a_mirrored_video_is_analysed_as_its_original(both_ways):
    right, left = both_ways["right"], both_ways["left"]
    assert right["flow_direction"] == "+x" and left["flow_direction"] == "-x"
    assert left["acquisition"]["sources"]["flow_direction"] == "video"
    assert any(n.startswith("flow_direction -x (right to left) seen in the video") for n in left["notes"])
    assert not any("flow_direction" in n for n in right["notes"])
    # the mirrored frames are the original ones column for column: the same cells, speed
    # (positive: the speed along the flow), gap and period, to the pixel's rounding
    assert len(left["cells"]) == len(right["cells"]) == 2
    assert left["v_rbc_mm_s"] == pytest.approx(right["v_rbc_mm_s"], rel=1e-3) and left["v_rbc_mm_s"] > 0
    assert left["d_rbc_um"] == pytest.approx(right["d_rbc_um"], abs=0.05)
    assert left["period_s"] == pytest.approx(right["period_s"], rel=0.01)


def test_a_given_direction_is_not_second_guessed(tmp_path):
    from ptv.pipeline import _seen_direction

    frames, _ = render(ForeignScene(n_frames=40, n_trapped=4, n_free=20))
    path = tmp_path / "left.avi"
    write_avi(path, list(np.ascontiguousarray(frames[:, :, ::-1])), fps=FPS)
    with open_video(path, fps=FPS, um_per_px=UM_PER_PX) as video:
        acq, note = _seen_direction(video, video.acquisition)
        assert acq.flow_direction == "-x" and note
        given = video.acquisition.replace(flow_direction="+x")
        acq, note = _seen_direction(video, given)
        assert acq.flow_direction == "+x" and note is None


def test_a_channel_running_down_the_image(foreign):
    """Filmed upright: the rows' profiles shift, the columns' do not (beyond noise)."""
    down = np.ascontiguousarray(foreign.transpose(0, 2, 1))
    up = np.ascontiguousarray(down[:, ::-1])
    seen_down, seen_up = flow_direction(down), flow_direction(up)
    assert seen_down.direction == "+y" and seen_down.n_plus >= 0.9 * seen_down.n_pairs
    assert seen_up.direction == "-y" and seen_up.n_minus >= 0.9 * seen_up.n_pairs
    # a channel tilted by 3 degrees still runs along x: its cells also move across, by
    # tan(3 deg) = 0.05 of their shift along it, far under the factor 2 that decides
    from scipy.ndimage import rotate

    tilted = rotate(foreign.astype(np.float32), 3.0, axes=(2, 1), reshape=False, order=1, mode="nearest")
    assert flow_direction(tilted).direction == "+x"


@pytest.fixture(scope="module")
def upright(tmp_path_factory):
    """The sample pair filmed upright (transposed, flow down; and flipped, flow up), no sidecar."""
    from ptv import analyze_video

    folder = tmp_path_factory.mktemp("upright")
    with open_video(SAMPLE) as video:
        frames = np.stack([video[i] for i in range(len(video))])
    down = frames.transpose(0, 2, 1)
    out = {}
    for name, stack in (("down", down), ("up", down[:, ::-1])):
        path = folder / f"{name}.avi"
        write_avi(path, list(np.ascontiguousarray(stack)), fps=FPS)
        res = analyze_video(path, fps=FPS, um_per_px=0.22833333333333333, polarity="dark", processes=1)
        out[name] = json.loads(json.dumps(res.summary, default=str))
    return out


def test_an_upright_video_is_analysed_as_its_original(both_ways, upright):
    right = both_ways["right"]
    for name, direction, how in (("down", "+y", "transposed"), ("up", "-y", "transposed and mirrored")):
        s = upright[name]
        assert s["flow_direction"] == direction and s["acquisition"]["sources"]["flow_direction"] == "video"
        assert any(n.startswith(f"flow_direction {direction} (a channel running down the image") and
                   f"analysed {how};" in n for n in s["notes"])
        # the frame as stored, and the walls as its columns at row 0
        assert s["frame_shape"] == [640, 64]
        assert s["walls_px"]["top"] == pytest.approx(right["walls_px"]["top"], abs=0.05)
        # transposed frames are the original ones pixel for pixel: the same cells, speed,
        # gap and period (mirrored along the channel, to the pixel's rounding)
        assert len(s["cells"]) == len(right["cells"]) == 2
        assert s["v_rbc_mm_s"] == pytest.approx(right["v_rbc_mm_s"], rel=1e-3)
        assert s["d_rbc_um"] == pytest.approx(right["d_rbc_um"], abs=0.05)
        assert s["period_s"] == pytest.approx(right["period_s"], rel=0.01)


def test_walls_given_for_an_upright_video(tmp_path):
    """``walls_px`` of an upright video are its columns at row 0; checked against its width."""
    from ptv.errors import InputError
    from ptv.pipeline import _given_walls

    with open_video(SAMPLE) as video:
        acq = video.acquisition.replace(flow_direction="+y")
    stored = (640, 64)  # rows, columns of the upright video as stored
    walls = _given_walls([5.0, 58.0], acq, stored)
    assert walls.width_px == pytest.approx(53.0)
    with pytest.raises(InputError):
        _given_walls([5.0, 70.0], acq, stored)  # beyond the 64 columns
