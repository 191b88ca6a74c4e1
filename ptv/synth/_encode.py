"""Lossy video encoders for synthetic videos: MJPEG and H.264, as cameras and users save them.

Orchestration (file IO).  Real footage often reaches the analysis compressed: MJPEG
from the camera software or a frame grabber (each frame a JPEG: 8 x 8 block artefacts,
ringing at edges, noise partly smoothed away) and H.264 from a re-encode for sharing
(inter-frame prediction: static background kept, fine moving detail such as tracers
smeared or dropped between key frames).  Both hold 8-bit frames.

* MJPEG: OpenCV's own MJPEG writer (``cv2.CAP_OPENCV_MJPEG``, in every OpenCV build),
  fed BGR frames (its greyscale path writes wrong levels in OpenCV 4.x: a grey 150
  reads back as 210), JPEG ``quality`` 1-100.
* H.264: PyAV's libx264 when PyAV is installed (``pip install av``: its wheels carry
  FFmpeg with x264), constant rate factor ``crf`` 0-51, yuv420p, else OpenCV's FFmpeg
  writer with the ``avc1`` tag where that build has an H.264 encoder (the PyPI
  opencv-python-headless wheels have none), else a clear :class:`InputError`.

Written to a temporary file in the target's folder (with the right suffix, which
the encoders need to pick the container) and renamed at the end.
"""

import contextlib
import os
import tempfile
from pathlib import Path

import numpy as np

from ptv.errors import InputError

__all__ = ["write_compressed", "h264_encoder", "CODECS"]

CODECS = ("mjpeg", "h264")
DEFAULT_QUALITY = 75  # JPEG quality of MJPEG files from camera software (typical 70-90)
DEFAULT_CRF = 23  # x264's own default


def h264_encoder():
    """The H.264 encoder this installation has: "pyav", "opencv" or None."""
    try:
        import av

        if "libx264" in av.codecs_available:
            return "pyav"
    except ImportError:
        pass
    import cv2

    with _quiet_cv2(cv2), tempfile.TemporaryDirectory() as tmp:
        w = cv2.VideoWriter(str(Path(tmp) / "probe.mp4"), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*"avc1"),
                            25.0, (16, 16), True)
        ok = w.isOpened()
        w.release()
    return "opencv" if ok else None


@contextlib.contextmanager
def _quiet_cv2(cv2):
    """Silence OpenCV's log while probing encoders (a missing one logs errors)."""
    try:
        old = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)
    except AttributeError:  # pragma: no cover - builds without the logging module
        yield
        return
    try:
        yield
    finally:
        cv2.utils.logging.setLogLevel(old)


@contextlib.contextmanager
def _temporary_sibling(path):
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _frames_8bit(frames):
    for frame in frames:
        frame = np.asarray(frame)
        if frame.ndim != 2 or frame.dtype != np.uint8:
            raise InputError(f"compressed video holds 2-D uint8 frames, got {frame.shape} {frame.dtype}")
        yield frame


def write_compressed(path, frames, *, codec, fps, quality=None, crf=None):
    """Write 8-bit greyscale frames as MJPEG (AVI) or H.264 (MP4/MKV/AVI); return the count.

    Parameters
    ----------
    path : path
        Output file; its suffix chooses the container (``.avi`` for MJPEG; ``.mp4``,
        ``.mkv`` or ``.avi`` for H.264).
    frames : iterable of (M, N) uint8 ndarray
    codec : {"mjpeg", "h264"}
    fps : float
        Rate stored in the container.
    quality : int, optional
        MJPEG: JPEG quality 1-100 (default 75).
    crf : int, optional
        H.264: constant rate factor 0-51 (default 23; 0 is lossless, 18 visually
        lossless, 28 and above visibly degraded).
    """
    import cv2

    path = Path(path)
    if codec not in CODECS:
        raise InputError(f"codec must be one of {CODECS}, not {codec!r}")
    if codec == "mjpeg":
        quality = DEFAULT_QUALITY if quality is None else int(quality)
        if not 1 <= quality <= 100:
            raise InputError(f"MJPEG quality must lie in 1-100, not {quality}")
        if crf is not None:
            raise InputError("crf applies to H.264; MJPEG takes quality")
    else:
        crf = DEFAULT_CRF if crf is None else int(crf)
        if not 0 <= crf <= 51:
            raise InputError(f"H.264 crf must lie in 0-51, not {crf}")
        if quality is not None:
            raise InputError("quality applies to MJPEG; H.264 takes crf")
    path.parent.mkdir(parents=True, exist_ok=True)
    if codec == "mjpeg":
        if path.suffix.lower() != ".avi":
            raise InputError(f"MJPEG is written to an .avi file, not {path.name}")
        return _write_cv2(path, frames, backend=cv2.CAP_OPENCV_MJPEG, fourcc="MJPG", fps=fps, quality=quality)
    if path.suffix.lower() not in (".mp4", ".mkv", ".avi"):
        raise InputError(f"H.264 is written to an .mp4, .mkv or .avi file, not {path.name}")
    encoder = h264_encoder()
    if encoder == "pyav":
        return _write_pyav(path, frames, fps=fps, crf=crf)
    if encoder == "opencv":
        return _write_cv2(path, frames, backend=cv2.CAP_FFMPEG, fourcc="avc1", fps=fps, quality=None)
    raise InputError("no H.264 encoder: this OpenCV build has none; install PyAV (pip install av) for libx264")


def _write_cv2(path, frames, *, backend, fourcc, fps, quality):
    import cv2

    n = 0
    writer = None
    with _temporary_sibling(path) as tmp:
        try:
            for frame in _frames_8bit(frames):
                if writer is None:
                    shape = frame.shape
                    writer = cv2.VideoWriter(str(tmp), backend, cv2.VideoWriter_fourcc(*fourcc), float(fps),
                                             (shape[1], shape[0]), True)
                    if not writer.isOpened():
                        raise InputError(f"OpenCV cannot open a {fourcc} writer for {path.name}")
                    if quality is not None:
                        writer.set(cv2.VIDEOWRITER_PROP_QUALITY, float(quality))
                elif frame.shape != shape:
                    raise InputError(f"frame {n} is {frame.shape}, the first was {shape}")
                writer.write(cv2.cvtColor(frame, cv2.COLOR_GRAY2BGR))
                n += 1
        finally:
            if writer is not None:
                writer.release()
        if n == 0:
            raise InputError("no frames to write")
    return n


def _write_pyav(path, frames, *, fps, crf):
    import fractions

    import av

    n = 0
    with _temporary_sibling(path) as tmp:
        container = av.open(str(tmp), "w")
        try:
            stream = None
            for frame in _frames_8bit(frames):
                if stream is None:
                    shape = frame.shape
                    if shape[0] % 2 or shape[1] % 2:
                        raise InputError(f"H.264 (yuv420p) needs even frame sizes, not {shape}")
                    stream = container.add_stream("libx264", rate=fractions.Fraction(fps).limit_denominator(1000))
                    stream.width, stream.height = shape[1], shape[0]
                    stream.pix_fmt = "yuv420p"  # grey in luma; "gray" reads back with a range shift
                    stream.options = {"crf": str(crf)}
                elif frame.shape != shape:
                    raise InputError(f"frame {n} is {frame.shape}, the first was {shape}")
                for packet in stream.encode(av.VideoFrame.from_ndarray(frame, format="gray")):
                    container.mux(packet)
                n += 1
            if stream is not None:
                for packet in stream.encode():
                    container.mux(packet)
        finally:
            container.close()
        if n == 0:
            raise InputError("no frames to write")
    return n
