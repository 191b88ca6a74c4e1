"""Video backends: uncompressed AVI (direct reads), OpenCV/FFmpeg containers,
multi-page TIFF (tifffile), folders of PNG/TIFF/JPEG frames."""

import re
import struct
import warnings
from pathlib import Path

import numpy as np

from ptv.errors import VideoError
from ptv.io._avi import RawAvi
from ptv.io._video import Video, check_frames, to_grey

__all__ = ["RawAviVideo", "OpenCVVideo", "TiffVideo", "FolderVideo", "TruncatedVideoWarning"]


class TruncatedVideoWarning(UserWarning):
    """The file holds fewer readable frames than its header promises."""


def _truncated(path, found, promised):
    warnings.warn(
        f"{path.name}: the header promises {promised} frames but only {found} can be read "
        "(a truncated file?); using those", TruncatedVideoWarning, stacklevel=4,
    )


def _zero_frames(path):
    return VideoError(f"{path}: the video has no readable frames")


class RawAviVideo(Video):
    """Uncompressed AVI read straight from the file: the fastest backend, exact frame count."""

    def __init__(self, path, info, channel=None):
        self.path = Path(path)
        self._avi = RawAvi(info)
        self._channel = channel
        self.container_fps = info.get("rate")
        n = len(self._avi)
        if n == 0:
            raise _zero_frames(self.path)
        if self._avi.promised and self._avi.promised != n:
            _truncated(self.path, n, self._avi.promised)

    def _length(self):
        return len(self._avi)

    @property
    def frame_shape(self):
        return (self._avi.height, self._avi.width)

    @property
    def dtype(self):
        return np.dtype(np.uint8)

    def _read_block(self, start, stop):
        if self._avi._fd is None:
            raise VideoError(f"{self.path.name} is closed")
        block = self._avi._raw(start, stop)
        if block.ndim == 4:
            block = to_grey(block, order="bgr", channel=self._channel)
        return block

    def close(self):
        if getattr(self, "_avi", None) is not None:
            self._avi.close()


_GRAB_AHEAD = 16  # frames: skip forward by decoding up to this many, seek beyond


class OpenCVVideo(Video):
    """Any container OpenCV's FFmpeg backend decodes (MJPEG, FFV1, H.264, ...).

    Frames are converted to greyscale once per frame with ``cv2.cvtColor``.  The
    container's frame count is verified by reading its last frame; where that fails
    (a truncated file), the last readable frame is found by bisection.
    Sequential reads are fast; random access seeks.
    """

    def __init__(self, path, channel=None):
        import cv2

        self._cv2 = cv2
        self.path = Path(path)
        self._channel = channel
        self._cap = cv2.VideoCapture(str(self.path), cv2.CAP_FFMPEG)
        if not self._cap.isOpened():
            raise VideoError(f"{self.path}: cannot be decoded as a video (unknown format or corrupt file)")
        rate = self._cap.get(cv2.CAP_PROP_FPS)
        self.container_fps = float(rate) if np.isfinite(rate) and rate > 0 else None
        self._pos = 0
        first = self._grab_frame()
        if first is None:
            raise _zero_frames(self.path)
        self._pos = 1
        self._shape = first.shape
        self._dtype = first.dtype
        claimed = int(self._cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self._n = self._count(claimed)
        if claimed > 0 and self._n < claimed:
            _truncated(self.path, self._n, claimed)

    def _grab_frame(self):
        ok, frame = self._cap.read()
        if not ok or frame is None:
            return None
        if frame.ndim == 3:
            if self._channel is None:
                code = self._cv2.COLOR_BGRA2GRAY if frame.shape[2] == 4 else self._cv2.COLOR_BGR2GRAY
                frame = self._cv2.cvtColor(frame, code)
            else:
                frame = np.ascontiguousarray(frame[..., 2 - self._channel])
        return frame

    def _readable(self, i):
        self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, i)
        self._pos = i
        ok = self._cap.grab()
        self._pos = i + 1 if ok else -1
        return ok

    def _count(self, claimed):
        if claimed > 1 and self._readable(claimed - 1):
            # the claim holds unless the file has even more frames (rare): check one past
            if not self._cap.grab():
                return claimed
            n = claimed + 1
            while self._cap.grab():
                n += 1
            return n
        if claimed <= 1:  # no usable claim: count by reading through
            self._readable(0)
            n = 0
            while self._cap.grab():
                n += 1
            return max(n, 1)
        lo, hi = 0, claimed - 1  # lo readable, hi not
        while hi - lo > 1:
            mid = (lo + hi) // 2
            if self._readable(mid):
                lo = mid
            else:
                hi = mid
        return lo + 1

    def _length(self):
        return self._n

    @property
    def frame_shape(self):
        return self._shape

    @property
    def dtype(self):
        return self._dtype

    def _read_block(self, start, stop):
        if self._cap is None:
            raise VideoError(f"{self.path.name} is closed")
        if 0 < start - self._pos <= _GRAB_AHEAD:
            # a short skip forward (a subsample spread over a short video, e.g. the
            # background model's): decoding the frames in between is cheaper than a
            # seek, which costs ~20 frames' decoding (FFV1 31 ms against 1.4 ms a frame,
            # MJPEG 2.9 against 0.17 ms on bench_pipeline's 80 x 1024 video)
            while self._pos < start:
                if not self._cap.grab():
                    bad, self._pos = self._pos, -1
                    raise VideoError(f"{self.path.name}: frame {bad} cannot be decoded")
                self._pos += 1
        elif start != self._pos:
            self._cap.set(self._cv2.CAP_PROP_POS_FRAMES, start)
            self._pos = start
        out = np.empty((stop - start, *self._shape), self._dtype)
        for k in range(stop - start):
            frame = self._grab_frame()
            if frame is None:
                self._pos = -1
                raise VideoError(f"{self.path.name}: frame {start + k} cannot be decoded")
            out[k] = frame
            self._pos += 1
        return check_frames(out, self._shape, self._dtype, self.path.name)

    def close(self):
        if getattr(self, "_cap", None) is not None:
            self._cap.release()
            self._cap = None


class TiffVideo(Video):
    """Multi-page TIFF (one frame per page, or a contiguous ImageJ stack), via tifffile."""

    def __init__(self, path, channel=None):
        import tifffile

        self.path = Path(path)
        self._channel = channel
        try:
            self._tif = tifffile.TiffFile(self.path)
            series = self._tif.series[0]
            shape, axes = tuple(series.shape), series.axes
        except Exception as exc:  # tifffile raises many types on corrupt files
            raise VideoError(f"{self.path}: not a readable TIFF ({exc})") from None
        colour = axes.endswith("S") and shape[-1] in (3, 4)
        frame_nd = 3 if colour else 2
        if len(shape) < frame_nd:
            raise VideoError(f"{self.path}: TIFF of shape {shape} is not a stack of 2-D frames")
        self._colour = colour
        self._raw_shape = shape[-frame_nd:]
        n = int(np.prod(shape[:-frame_nd], dtype=np.int64)) if len(shape) > frame_nd else 1
        self._dtype = np.dtype(series.dtype)
        if self._dtype.kind not in "uif":
            raise VideoError(f"{self.path}: unsupported pixel type {self._dtype}")
        size = self.path.stat().st_size
        pages = series.pages
        self._pages = None
        self._memmap = None
        if len(pages) == n and n > 0:
            complete = 0
            for page in pages:
                if page is None:
                    break
                offs, counts = page.dataoffsets, page.databytecounts
                if not offs or max(o + c for o, c in zip(offs, counts)) > size:
                    break
                complete += 1
            self._pages = pages
            if complete < n:
                _truncated(self.path, complete, n)
            n = complete
        elif series.dataoffset is not None:
            frame_bytes = int(np.prod(self._raw_shape)) * self._dtype.itemsize
            complete = max(0, min(n, (size - series.dataoffset) // frame_bytes))
            if complete < n:
                _truncated(self.path, complete, n)
            n = complete
            if n:
                self._memmap = np.memmap(self.path, self._dtype.newbyteorder(series.byteorder), "r",
                                         offset=series.dataoffset, shape=(n, *self._raw_shape))
        else:
            raise VideoError(f"{self.path}: TIFF layout not supported (compressed multi-frame pages)")
        if n == 0:
            raise _zero_frames(self.path)
        self._n = n

    def _length(self):
        return self._n

    @property
    def frame_shape(self):
        return tuple(self._raw_shape[:2])

    @property
    def dtype(self):
        return np.dtype(self._dtype.newbyteorder("="))

    def _read_block(self, start, stop):
        if self._memmap is not None:
            block = np.array(self._memmap[start:stop], dtype=self.dtype)
        else:
            try:
                block = np.stack([self._pages[i].asarray() for i in range(start, stop)]).astype(self.dtype, copy=False)
            except Exception as exc:
                raise VideoError(f"{self.path.name}: frames {start}-{stop - 1} cannot be read ({exc})") from None
        if self._colour:
            block = to_grey(block, order="rgb", channel=self._channel)
        return check_frames(block, self.frame_shape, self.dtype, self.path.name)

    def close(self):
        self._memmap = None
        tif = getattr(self, "_tif", None)
        if tif is not None:
            tif.close()


_IMAGE_SUFFIXES = {".png", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp"}


def _natural_key(path):
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def _header_shape(path):
    """(rows, cols, dtype, channels) from the file header, or None if not cheap to get."""
    suffix = path.suffix.lower()
    if suffix == ".png":
        with open(path, "rb") as fh:
            head = fh.read(33)
        if len(head) < 26 or head[:8] != b"\x89PNG\r\n\x1a\n" or head[12:16] != b"IHDR":
            raise VideoError(f"{path}: not a PNG file")
        width, height, depth, colour = struct.unpack(">IIBB", head[16:26])
        channels = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}.get(colour, 1)
        return height, width, np.dtype(np.uint16 if depth == 16 else np.uint8), channels
    if suffix in (".tif", ".tiff"):
        import tifffile

        try:
            with tifffile.TiffFile(path) as tif:
                page = tif.pages[0]
                shape = page.shape
                return shape[0], shape[1], np.dtype(page.dtype), (shape[2] if len(shape) == 3 else 1)
        except Exception as exc:
            raise VideoError(f"{path}: not a readable TIFF ({exc})") from None
    return None


class FolderVideo(Video):
    """A folder of image files, one frame each, in natural name order (img2 after img1, before img10)."""

    def __init__(self, path, channel=None):
        self.path = Path(path)
        self._channel = channel
        files = sorted((p for p in self.path.iterdir() if p.suffix.lower() in _IMAGE_SUFFIXES and p.is_file()),
                       key=_natural_key)
        if not files:
            raise VideoError(f"{self.path}: the folder holds no PNG, TIFF, JPEG or BMP frames")
        self._files = files
        first = _header_shape(files[0])
        if first is None:
            frame = self._read_one(files[0])
            first = (*frame.shape, frame.dtype, 1)
        for f in files[1:]:
            other = _header_shape(f)
            if other is not None and other[:3] != first[:3]:
                raise VideoError(
                    f"{self.path}: images of mixed sizes or types ({files[0].name} is {first[0]} x {first[1]} "
                    f"{first[2]}, {f.name} is {other[0]} x {other[1]} {other[2]})"
                )
        self._shape = (int(first[0]), int(first[1]))
        self._dtype = np.dtype(first[2])

    def _read_one(self, f):
        if f.suffix.lower() in (".tif", ".tiff"):
            import tifffile

            try:
                img = tifffile.imread(f)
            except Exception as exc:
                raise VideoError(f"{f}: cannot be read ({exc})") from None
            order = "rgb"
        else:
            import cv2

            img = cv2.imread(str(f), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise VideoError(f"{f}: cannot be decoded")
            order = "bgr"
        if img.ndim == 3:
            if img.shape[2] == 2:  # grey + alpha
                img = np.ascontiguousarray(img[..., 0])
            else:
                img = to_grey(img, order=order, channel=self._channel)
        return img

    def _length(self):
        return len(self._files)

    @property
    def frame_shape(self):
        return self._shape

    @property
    def dtype(self):
        return self._dtype

    def _read_block(self, start, stop):
        out = np.empty((stop - start, *self._shape), self._dtype)
        for k, f in enumerate(self._files[start:stop]):
            img = self._read_one(f)
            if img.shape != self._shape or img.dtype != self._dtype:
                raise VideoError(
                    f"{self.path}: images of mixed sizes or types ({f.name} is {img.shape[0]} x {img.shape[1]} "
                    f"{img.dtype}, the first is {self._shape[0]} x {self._shape[1]} {self._dtype})"
                )
            out[k] = img
        return out
