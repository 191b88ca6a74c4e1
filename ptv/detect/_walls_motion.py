"""Channel walls from the motion in the frames: tracers and cells move only inside the channel.

Pure numerics on a frame sample (read from a lazy :class:`ptv.io.Video` or a stack).
The share of the sampled frames in which a pixel differs from the background by more
than 5 times its own temporal noise (after per-frame flicker normalisation) is high
between the walls and ~0 beyond them (:func:`motion_map`).  The band's edges (where
the share falls to half its local level) are the walls to about a tracer's image
(:func:`walls_from_motion`): the cue that confirms, or chooses among, the
background's candidate pairs in :func:`ptv.detect.find_walls`, and its fallback
(``source == "motion"``, a larger ``uncertainty_px``) when the background shows no
walls.
"""

import dataclasses
import math

import numpy as np
from scipy import ndimage

from ptv.detect._background import Background
from ptv.detect._walls import _EDGE_ROWS, _MAD_TO_SIGMA, _block_edges, _fallback, _line_fit, _walls
from ptv.errors import InputError

__all__ = ["MotionMap", "motion_map", "walls_from_motion"]


@dataclasses.dataclass(frozen=True)
class MotionMap:
    """Where things move: per pixel, the share of sampled frames that differ from the background.

    Attributes
    ----------
    occupancy : (M, N) float ndarray
        Share (0-1) of the sampled frames in which the pixel differs from the
        background by more than ``k`` sigma, each frame first scaled by its median
        ratio to the background (flicker).
    n_frames : int
        Frames sampled.
    blob_frames : int
        Sampled frames holding a dark blob of at least ``min_blob_px`` (a cell-sized
        moving object: what the pipeline reports when it finds no walls).
    """

    occupancy: np.ndarray
    n_frames: int
    blob_frames: int = 0


_MOTION_BYTES = 64 * 2**20  # the frame sample held at once for the motion map (float32)


def motion_map(frames, background, *, k=5.0, n_frames=100, min_blob_px=None):
    """The share of frames in which each pixel differs from the background (see :class:`MotionMap`).

    Parameters
    ----------
    frames : Video or (T, M, N) array_like
    background : Background
        Its ``frames_used`` are sampled (at most ``n_frames`` of them, evenly, and at
        most 64 MiB of them).
    k : float
        Threshold: ``k`` times each pixel's own temporal noise (1.4826 times the median
        absolute deviation of its samples about their median, after the per-frame
        flicker normalisation; at least the background's ``sigma``), either sign (dark
        tracers in bright field, bright ones in fluorescence).  Per pixel, because
        compression and edges make the noise uneven (MJPEG's blocks flicker where the
        image has edges); 5 sigma, as the MAD of ~100 samples is itself uncertain by 7 %.
    min_blob_px : float, optional
        Count the frames with a dark 8-connected blob of at least this many pixels
        (None: no counting).
    """
    if not isinstance(background, Background):
        raise InputError("motion_map needs a Background (estimate_background) for its noise")
    n = len(frames)
    idx = np.asarray(background.frames_used, int)
    idx = idx[idx < n]
    if len(idx) == 0:
        idx = np.arange(n)
    bg = background.image.astype(np.float32)
    cap = max(10, _MOTION_BYTES // max(1, bg.size * 4))
    n_frames = int(min(n_frames, cap))
    if len(idx) > n_frames:
        idx = idx[np.unique(np.round(np.linspace(0, len(idx) - 1, n_frames)).astype(int))]
    if hasattr(frames, "iter_chunks"):
        sample = np.concatenate([blk for _, blk in frames[idx].iter_chunks(32)], axis=0).astype(np.float32)
    else:
        sample = np.asarray(frames)[idx].astype(np.float32)
    safe = np.maximum(np.abs(bg[::4, ::4]), 1e-3)
    for f in sample:  # flicker: each frame scaled to the background
        f /= np.float32(np.median(f[::4, ::4] / safe) or 1.0)
    med = np.median(sample, axis=0)
    mad = _MAD_TO_SIGMA * np.median(np.abs(sample - med), axis=0)
    sig = np.maximum(mad, background.sigma.astype(np.float32))
    count = np.zeros(bg.shape, np.int32)
    blobs = 0
    for f in sample:
        dev = (f - med) / sig
        count += np.abs(dev) > k
        if min_blob_px:
            lab, m = ndimage.label(dev < -k, structure=np.ones((3, 3)))
            if m and np.bincount(lab.ravel())[1:].max() >= min_blob_px:
                blobs += 1
    return MotionMap(count / float(len(sample)), int(len(sample)), int(blobs))


def walls_from_motion(motion, *, um_per_px=None, channel_width_um=12.0, n_blocks=2, n_frames=None):
    """Walls from the band where things move (``source == "motion"``), or a falsy result.

    Parameters
    ----------
    motion : MotionMap or (M, N) array_like
        Occupancy (share of frames a pixel differs from the background).
    um_per_px, channel_width_um : float, optional
        With them, a band further than 25 % from the expected width is no channel.
    n_blocks : int
        Column blocks (few: each needs many moving things; the tilt comes from them).
    n_frames : int, optional
        Frames behind a plain occupancy array (for its counting noise; default 100).

    Returns
    -------
    ChannelWalls
        A row is "moving" where the block's occupancy exceeds the level of the rows
        outside by 6 times its counting noise and a tenth of the band's level; each wall
        lies at the outer edge of the outermost moving row (a tracer's image reaches
        ~2 px beyond its centre, and the tracers nearest a wall are a pixel or more
        from it).  ``uncertainty_px`` is the larger of 2 px and width / (n + 1), n the
        distinct moving streamlines seen (the profile's peaks, at least 6 per block):
        with 30 tracers in view over 100 frames the error is 1-2.5 px and the stated
        uncertainty 4-7 px; with a dozen tracers over 60 frames the error can exceed
        it (benchmarks/bench_walls.py).  Falsy when nothing moves, when the moving
        rows reach both edges of the image (the walls are out of view, or there is no
        channel), when the motion does not streak along x (the
        moving rows covered over less than a fifth of their length: beads diffusing on
        a slide), or the band has the wrong width.
    """
    if isinstance(motion, MotionMap):
        occ, n_frames = motion.occupancy, motion.n_frames
    else:
        occ, n_frames = np.asarray(motion, float), (n_frames or 100)
    rows, cols = occ.shape
    found = _bands(occ, _block_edges(cols, n_blocks), n_frames)
    if found[0] and n_blocks > 1 and len(found[0]) > 1:
        xs, tops, bots = (np.array(v) for v in found[:3])
        # a tilt only when both walls show about the same one (within 3 px over the
        # image): with tens of tracers each block's edges scatter by a px or two, and a
        # wrong tilt doubles that at the image's ends
        slope = lambda y: np.polyfit(xs, y, 1)[0]  # noqa: E731
        if abs(slope(tops) - slope(bots)) * (cols - 1) > 3.0:
            found = _bands(occ, np.array([0, cols]), n_frames)
    xs, tops, bots, lines, touching = found
    if not xs:
        if touching:
            return _fallback(occ.shape, "things move over the whole height of the image: the walls are out of "
                             "view, or there is no channel")
        return _fallback(occ.shape, "too little motion in the frames (fewer than 6 distinct moving streamlines) "
                         "to see where the channel is")
    top, bottom, keep, res = _line_fit(np.array(xs), np.array(tops), np.array(bots), max_off=3.0)
    # things that flow along a channel leave streaks: each moving row is covered over
    # much of its length; beads diffusing on a slide (or dirt) move in patches
    band = np.arange(int(math.ceil(top[0] + 2)), int(bottom[0] - 2) + 1)
    band = band[(band >= 0) & (band < rows)]
    coverage = float(np.median(np.mean(occ[band] > 0, axis=1))) if len(band) else 0.0
    if coverage < 0.2:
        return _fallback(occ.shape, f"things move, but in patches (a moving row is covered over "
                         f"{coverage:.0%} of its length), not in streaks along a channel")
    width = float(bottom[0] - top[0])
    # the nearest of n streamlines is ~width / (n + 1) from a wall (n counted as the
    # occupancy profile's peaks)
    unc = max(2.0, float(np.sqrt(np.mean(res**2))), width / (float(np.median(lines)) + 1.0))
    walls = _walls(top, bottom, channel_width_um=channel_width_um, source="motion",
                   uncertainty_px=round(unc, 2), appearance="motion band")
    if um_per_px:
        expected = channel_width_um / um_per_px
        if abs(walls.width_px / expected - 1.0) > 0.25:
            return _fallback(occ.shape, f"the band where things move is {walls.width_px:.0f} px wide, not the "
                             f"{expected:.0f} px of a {channel_width_um:g} um channel")
    return walls


def _bands(occ, edges, n_frames):
    """Per column block: the band's outer edges, ``(xs, tops, bots, n_lines, touching)``."""
    rows = occ.shape[0]
    xs, tops, bots, lines, touching = [], [], [], [], 0
    for a, b in zip(edges[:-1], edges[1:]):
        q = occ[:, a:b].mean(axis=1)
        out = float(np.quantile(q, 0.1))
        sd = math.sqrt(max(out, 1e-4) * (1 - out) / (n_frames * (b - a)))
        peak = float(np.max(q))
        # the band's typical level (not its peak: one slow tracer near a wall can hold a
        # pixel for many frames)
        above = q[q > out + 6 * sd]
        level = float(np.median(above)) if len(above) else peak
        moving = np.flatnonzero(q > out + max(6 * sd, 0.1 * (level - out)))
        if len(moving) < 3 or peak - out < 12 * sd:
            continue
        i0, i1 = int(moving[0]), int(moving[-1])
        # within a tracer image's reach (3 px) of the border, the band may go on beyond
        if i0 <= _EDGE_ROWS or i1 >= rows - 1 - _EDGE_ROWS:
            touching += 1
            continue
        # distinct streamlines seen: the nearest of n to a wall is ~width / (n + 1) from it
        from scipy import signal  # here: scipy.signal (with scipy.stats) took 0.6-0.9 s to import

        n_lines = len(signal.find_peaks(q[i0:i1 + 1], prominence=max(6 * sd, 0.05 * (peak - out)))[0])
        if n_lines < 6:
            continue
        lines.append(n_lines)
        xs.append(0.5 * (a + b - 1))
        # the outer edges of the outermost moving rows: the outermost tracers' images
        # reach ~2 px beyond their centres, which lie ~width / (n + 1) inside the walls
        tops.append(i0 - 0.5)
        bots.append(i1 + 0.5)
    return xs, tops, bots, lines, touching
