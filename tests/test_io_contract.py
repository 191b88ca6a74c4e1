"""One reader contract, run against every backend (after pims' tests/test_common.py).

Each backend fixture returns (video, expected) where expected is the stack of frames
the file must give, or None where the codec is lossy (then only self-consistency is
checked: random access, slicing and iteration must agree with each other).
"""

import cv2
import numpy as np
import pytest

import ptv
from ptv.io import write_avi, write_tiff

N_FRAMES, SHAPE = 23, (37, 61)  # odd sizes: AVI rows are padded to 4 bytes, check we strip it


def _frames(dtype, seed=0, shape=SHAPE):
    rng = np.random.default_rng(seed)
    top = np.iinfo(dtype).max
    frames = rng.integers(0, top, size=(N_FRAMES, *shape), endpoint=True).astype(dtype)
    frames[:, 0, 0] = np.arange(N_FRAMES)  # each frame carries its own index
    return frames


EVEN = (SHAPE[0] + 1, SHAPE[1] + 1)  # OpenCV's FFmpeg writer crops odd sizes to even ones


def _cv2_writer(path, fourcc, frames, colour, rate=30.0):
    w = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, fourcc, rate, frames.shape[1:][::-1], colour)
    assert w.isOpened(), f"OpenCV cannot write {path.suffix} with this fourcc"
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if colour else f)
    w.release()


def make_raw_avi(tmp):
    frames = _frames(np.uint8)
    write_avi(tmp / "raw.avi", frames, fps=9000.0)
    return tmp / "raw.avi", frames


def make_opencv_raw_avi(tmp):
    # OpenCV's own uncompressed writer (8-bit palettised DIB) at a playback rate
    frames = _frames(np.uint8, 1, EVEN)
    _cv2_writer(tmp / "cvraw.avi", 0, frames, False)
    return tmp / "cvraw.avi", frames


def make_ffv1_mkv(tmp):
    frames = _frames(np.uint8, 2, EVEN)
    _cv2_writer(tmp / "ffv1.mkv", cv2.VideoWriter_fourcc(*"FFV1"), frames, False)
    return tmp / "ffv1.mkv", frames


def make_mjpeg_avi(tmp):
    frames = _frames(np.uint8, 3, EVEN)
    _cv2_writer(tmp / "mjpeg.avi", cv2.VideoWriter_fourcc(*"MJPG"), frames, True)
    return tmp / "mjpeg.avi", None  # lossy


def make_tiff16(tmp):
    frames = _frames(np.uint16, 4)
    write_tiff(tmp / "stack16.tif", frames)
    return tmp / "stack16.tif", frames


def make_tiff8(tmp):
    frames = _frames(np.uint8, 5)
    write_tiff(tmp / "stack8.tif", frames)
    return tmp / "stack8.tif", frames


def make_png_folder(tmp):
    frames = _frames(np.uint16, 6)
    folder = tmp / "png16"
    folder.mkdir()
    for i, f in enumerate(frames):  # natural order: frame_2 before frame_10
        cv2.imwrite(str(folder / f"frame_{i}.png"), f)
    return folder, frames


def make_tif_folder(tmp):
    import tifffile

    frames = _frames(np.uint8, 7)
    folder = tmp / "tifs"
    folder.mkdir()
    for i, f in enumerate(frames):
        tifffile.imwrite(folder / f"img{i:03d}.tif", f)
    return folder, frames


def make_h264_real(tmp):
    from conftest import DATA

    return DATA / "bulk-water.mov", None


def make_tiff16_real(tmp):
    from conftest import DATA

    return DATA / "stuck.tif", None


BACKENDS = {
    "raw-avi": (make_raw_avi, "RawAviVideo"),
    "opencv-raw-avi": (make_opencv_raw_avi, "RawAviVideo"),
    "ffv1-mkv": (make_ffv1_mkv, "OpenCVVideo"),
    "mjpeg-avi": (make_mjpeg_avi, "OpenCVVideo"),
    "tiff-uint16": (make_tiff16, "TiffVideo"),
    "tiff-uint8": (make_tiff8, "TiffVideo"),
    "png-folder-uint16": (make_png_folder, "FolderVideo"),
    "tif-folder": (make_tif_folder, "FolderVideo"),
    "h264-mov-real": (make_h264_real, "OpenCVVideo"),
    "tiff-real-stuck": (make_tiff16_real, "TiffVideo"),
}


@pytest.fixture(scope="module", params=sorted(BACKENDS))
def backend(request, tmp_path_factory):
    make, kind = BACKENDS[request.param]
    path, expected = make(tmp_path_factory.mktemp(request.param))
    if not path.exists():
        pytest.skip(f"{path.name} not present")
    video = ptv.open_video(path, fps=9000, um_per_px=0.23)
    yield video, expected, kind
    video.close()


def test_backend_kind(backend):
    video, _, kind = backend
    assert type(video).__name__ == kind


def test_length_shape_dtype(backend):
    video, expected, _ = backend
    if expected is not None:
        assert len(video) == len(expected)
        assert video.frame_shape == expected.shape[1:]
        assert video.dtype == expected.dtype
    frame = video[0]
    assert frame.ndim == 2 and frame.shape == video.frame_shape and frame.dtype == video.dtype


def test_metadata(backend):
    video, _, _ = backend
    assert video.fps == 9000 and video.um_per_px == 0.23
    assert video.acquisition.sources["fps"] == "argument"


def test_frames_exact(backend):
    video, expected, _ = backend
    if expected is None:
        pytest.skip("lossy codec: no exact frames to compare")
    np.testing.assert_array_equal(np.stack(list(video)), expected)


def test_random_access_equals_iteration(backend):
    video, _, _ = backend
    sequential = np.stack(list(video))
    n = len(video)
    rng = np.random.default_rng(0)
    order = list(rng.permutation(n)[:12]) + [n - 1, 0, n // 2, n // 2 + 1]
    for i in order:
        np.testing.assert_array_equal(video[int(i)], sequential[i], err_msg=f"frame {i}")


def test_strided_views_equal_iteration(backend):
    # sparse views read frame by frame: forward skips of up to 16 frames decode through
    # (OpenCV containers), longer ones seek; both must land on the very frame asked for
    video, _, _ = backend
    sequential = np.stack(list(video))
    for step in (5, 17):
        for start in (0, 3):
            np.testing.assert_array_equal(np.stack(list(video[start::step])), sequential[start::step],
                                          err_msg=f"step {step} from {start}")


def test_negative_indices(backend):
    video, _, _ = backend
    n = len(video)
    np.testing.assert_array_equal(video[-1], video[n - 1])
    np.testing.assert_array_equal(video[-n], video[0])
    with pytest.raises(IndexError):
        video[n]
    with pytest.raises(IndexError):
        video[-n - 1]


def test_slices_are_lazy_and_compose(backend):
    video, _, _ = backend
    sequential = np.stack(list(video))
    view = video[1::2]
    assert isinstance(view, ptv.Video) and len(view) == len(sequential[1::2])
    sub = view[::-1][1:4]
    np.testing.assert_array_equal(np.stack(list(sub)), sequential[1::2][::-1][1:4])
    np.testing.assert_array_equal(sub[-1], sequential[1::2][::-1][1:4][-1])
    picked = video[[2, 0, 2]]
    np.testing.assert_array_equal(np.stack(list(picked)), sequential[[2, 0, 2]])
    assert view.fps == video.fps and view.um_per_px == video.um_per_px


def test_chunks_equal_iteration(backend):
    video, _, _ = backend
    sequential = np.stack(list(video))
    starts, blocks = zip(*video.iter_chunks(size=4))
    assert list(starts) == list(range(0, len(video), 4))
    assert all(len(b) <= 4 for b in blocks)
    np.testing.assert_array_equal(np.concatenate(blocks), sequential)
