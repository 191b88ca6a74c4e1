"""The pipeline's tracer detection over chunks of frames: the work of one chunk, its processes,
the polarity and spot width decided on the first chunks, and memory given back (moved from
ptv/pipeline.py)."""

import multiprocessing

import numpy as np

from ptv._pool import available_cores
from ptv.errors import InputError


class _ChunkWork:
    """The per-chunk detection: the cells' segmentation, then the tracers (picklable).

    Called with the tracers' polarity and spot width known so far; returns the chunk's
    cell detections (a DataFrame, or None without a cell stage), its tracer features
    and the polarity and width carried to the next chunk.
    """

    def __init__(self, cell_stage, diameter, opts):
        self.cell_stage, self.diameter, self.opts = cell_stage, diameter, opts

    def __call__(self, start, block, polarity, sigma, previous=None):
        from ptv.detect import locate_block

        stage, diameter, opts = self.cell_stage, self.diameter, self.opts
        one = {k: v for k, v in opts.items() if k != "weak_threshold"}  # (locate_block's alone)
        unexposed = None
        if stage is not None:  # blank frames and the like: analysed as the empty background
            block, unexposed = stage.exposed_only(block)
        cells_found, masks, near = stage.segment(start, block) if stage else (None, None, None)
        if unexposed is not None and unexposed.any():  # ... with no tracer looked for
            none = np.zeros(block.shape[1:], bool)
            masks = [none if unexposed[k] else m for k, m in enumerate(masks)]
        if polarity == "auto" and near is not None:
            polarity = _decide_polarity(block, diameter, stage.core(diameter), near, one) or polarity
        if sigma is None and near is not None and polarity != "auto":
            sigma = _decide_sigma(block, diameter, stage.core(diameter), near, polarity, one)
        exclude = stage.exclusion(near, masks) if near is not None else None
        if stage is not None:
            # the tracers are found with the walls' static scene out of the band along them
            # (polarity and width are decided above on the frames as they are, in the
            # channel's core: flattened, an H.264 video's vote turned to "bright")
            block, previous = stage.flatten(block), stage.flatten(previous)
        f, polarity, sigma = locate_block(block, diameter, polarity=polarity, mask=masks, start=start,
                                          sigma=sigma, near=near, exclude=exclude, previous=previous, **opts)
        f.attrs["n_unexposed"] = 0 if unexposed is None else int(unexposed.sum())
        _release_free_memory()
        return cells_found, f, polarity, sigma


_WORK = None  # a worker process's _ChunkWork


def _install_work(work):
    global _WORK
    _WORK = work


def _run_chunk(start, block, polarity, sigma, previous=None):
    cells_found, f, _, _ = _WORK(start, block, polarity, sigma, previous)
    return cells_found, f, len(block)


def _with_previous(chunks):
    """``(start, block, previous)``: each chunk with the frame before it (None for the
    first), for ``locate_block(previous=)`` (copies of the previous frame dropped)."""
    previous = None
    for start, block in chunks:
        yield start, block, previous
        previous = block[-1].copy() if len(block) else previous


_MAX_AUTO_PROCESSES = 4


def _n_processes(processes, frames_left, chunk_size):
    """Worker processes for the rest of the pass (1: none, all in this process).

    In a daemonic process (a worker of multiprocessing.Pool or of a process-based
    batch runner, analysing one video of a campaign) no worker processes can be
    started: everything runs in it.
    """
    if processes is not None and (isinstance(processes, bool) or not isinstance(processes, (int, np.integer))
                                  or processes < 1):
        raise InputError(f"processes must be a whole number >= 1, not {processes!r}")
    if multiprocessing.current_process().daemon:
        return 1
    if processes is None:
        if frames_left < 4 * chunk_size:  # forking and feeding workers would not pay
            return 1
        return max(1, min(available_cores(), _MAX_AUTO_PROCESSES))
    return int(processes)


def _free_mask(near, core):
    """Pixels away from every blob (``near == 0``) and, with walls, in the channel's core."""
    mask = near == 0
    return mask & core if core is not None else mask


def _decide_polarity(block, diameter, core, near, opts, *, n_votes=20):
    """Tracer polarity from isolated compact blobs in the channel's core, or None.

    An "auto" decision on whole frames sees the walls' dark lines and bright halos (they
    reach ~5 px into the channel) and the cells' rims, and picks bright for dark tracers
    in bright field; so it is made away from both (every blob masked), and not from the
    frame's extremes but by a vote of the tracers themselves: the detections of each
    sign that are isolated (no detection of either sign within two diameters: a cell's
    out-of-focus fringes and a dark rim with its bright halo come in mixed clusters,
    a tracer alone) count for their sign, over the block's frames until ``n_votes``;
    the majority wins (dark on a tie). A ring (a bead in bright field) is one
    detection at its centre in either polarity and votes for both.
    """
    from ptv.detect import locate_tracers

    votes = {"bright": 0, "dark": 0}
    for k, frame in enumerate(block):
        mask = _free_mask(near[k], core)
        found = {pol: locate_tracers(frame, diameter, polarity=pol, mask=mask, **opts)[["x", "y"]].to_numpy()
                 for pol in ("bright", "dark")}
        pts = np.concatenate([found["bright"], found["dark"]])
        if len(pts) == 0:
            continue
        d = np.hypot(pts[:, None, 0] - pts[None, :, 0], pts[:, None, 1] - pts[None, :, 1])
        np.fill_diagonal(d, np.inf)
        # the same point found in both polarities (a ring) is not a neighbour of itself
        d[d < 1.0] = np.inf
        alone = d.min(axis=1) > 2.0 * float(diameter) if len(pts) > 1 else np.ones(1, bool)
        nb = len(found["bright"])
        votes["bright"] += int(alone[:nb].sum())
        votes["dark"] += int(alone[nb:].sum())
        if votes["bright"] + votes["dark"] >= n_votes:
            break
    if votes["bright"] + votes["dark"] == 0:
        return None
    return "bright" if votes["bright"] > votes["dark"] else "dark"


def _decide_sigma(block, diameter, core, near, polarity, opts, *, n_spots=30):
    """Spot width (px) of the tracers, from spots away from the cells and walls, or None.

    Left to the detector, the width is decided on the first frame's most significant
    candidates, which in a pair video are the cells' dark rims: on ptv.synth cluster
    videos it came out at 1.8-2.6 px for 0.5 px spots and the detector then found 230
    of ~4300 tracer positions. Here it is the median of per-spot fits in the channel's
    core with every blob masked, over the block's first frames (at least 5 spots): of the
    most significant, the in-focus ones' (``ptv.detect._fits._SIGMA_TOP``).
    """
    from ptv.detect import locate_tracers

    widths, signif = [], []
    for k, frame in enumerate(block):
        f = locate_tracers(frame, diameter, polarity=polarity, mask=_free_mask(near[k], core), fit_sigma=True,
                           **opts)
        if "sigma" in f:
            f = f[f["sigma"].notna()]
            widths.extend(f["sigma"].tolist())
            signif.extend(f["significance"].tolist() if "significance" in f else [np.nan] * len(f))
        if len(widths) >= n_spots:
            break
    from ptv.detect._fits import _in_focus_sigma  # (the in-focus spots' width, not the median of all)

    return _in_focus_sigma(np.asarray(widths, float), np.asarray(signif, float)) if len(widths) >= 5 else None


def _libc_trim():
    """glibc's ``malloc_trim`` (None elsewhere)."""
    import ctypes

    try:
        # the symbols already loaded into the process (libc among them): no library
        # search (ctypes.util.find_library runs ldconfig or a compiler)
        trim = ctypes.CDLL(None).malloc_trim
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


_TRIM = _libc_trim()


def _release_free_memory():
    """Hand the memory freed by the last chunk back to the system (glibc only).

    Each chunk allocates and frees some tens of MB (frames, label images, filtered
    frames); glibc keeps freed blocks of that size in its heaps instead of unmapping
    them, and the resident size crept up with the video's length while the Python
    heap did not (6,000 frames: 650 MB resident without, 560 MB with; tracemalloc's
    peak 200-250 MB either way).  ``malloc_trim(0)`` returns the free pages; it takes
    well under a millisecond per chunk.
    """
    if _TRIM is not None:
        _TRIM(0)


class _Oriented:
    """A video seen with the channel along x and the flow towards +x, read lazily.

    ``flow_direction`` (DESIGN: x along the channel, positive downstream) says how the
    frames as stored are turned: "-x" mirrored left-right; "+y" (a channel running
    down the image) transposed, so that the rows become the columns; "-y" transposed,
    then mirrored.  x columns then count from the video's right edge ("-x"), along
    its rows from the top ("+y") or from the bottom ("-y").
    """

    def __init__(self, video, flow_direction):
        self._video = video
        self.flow_direction = flow_direction
        self._transpose = flow_direction in ("+y", "-y")
        self._mirror = flow_direction in ("-x", "-y")

    def __getattr__(self, name):
        return getattr(self._video, name)

    def __len__(self):
        return len(self._video)

    @property
    def frame_shape(self):
        shape = tuple(self._video.frame_shape)
        return shape[1::-1] + shape[2:] if self._transpose else shape

    def _turn(self, a):
        a = np.asarray(a)
        if self._transpose:
            a = np.swapaxes(a, -1, -2)
        if self._mirror:
            a = a[..., ::-1]
        return np.ascontiguousarray(a)

    def __getitem__(self, key):
        out = self._video[key]
        return _Oriented(out, self.flow_direction) if hasattr(out, "iter_chunks") else self._turn(out)

    def iter_chunks(self, size=64, start=0, stop=None):
        for first, block in self._video.iter_chunks(size, start, stop):
            yield first, self._turn(block)
