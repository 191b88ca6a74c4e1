"""Which way things move along the channel: the flow direction from the frames themselves.

A video whose acquisition does not say ``flow_direction`` may show the flow either
way. Everything that moves in a microchannel (cells, and tracers in the lab frame:
the plasma's flow, the trapped ones carried at about the cells' speed) moves
downstream, so the sign of the shift between two frames a few apart tells the
direction: the columns' profile of each frame's deviation from the static scene
(a temporal median), correlated between the two frames, peaks at the displacement.
The rows' profile does the same for a channel that runs down the image (filmed
upright): the axis whose profiles shift the more is the channel's.
"""

import dataclasses

import numpy as np

__all__ = ["FlowDirection", "flow_direction"]


@dataclasses.dataclass(frozen=True)
class FlowDirection:
    """Result of :func:`flow_direction`; falsy (``direction`` None) when undecided.

    Attributes
    ----------
    direction : {"+x", "-x", "+y", "-y"} or None
        "+y"/"-y": the channel runs along the image's columns, things move towards
        higher/lower rows.
    n_plus, n_minus : int
        Frame pairs whose profiles shift towards + and towards - along that axis.
    n_pairs : int
        Frame pairs looked at (those with no shift, or nothing moving, count in neither).
    """

    direction: str | None
    n_plus: int = 0
    n_minus: int = 0
    n_pairs: int = 0

    def __bool__(self):
        return self.direction is not None


def _shifts(prof, lag, max_shift_px):
    """Per frame pair (``lag`` apart), the shift of the profiles (rows of ``prof``, px) at the
    peak of their correlation, to a fraction of a pixel, and whether both had anything."""
    cols = prof.shape[1]
    s_max = int(min(max_shift_px, cols // 4))
    if s_max < 1:
        return None, None
    p1, p2 = prof[:-lag], prof[lag:]
    live = np.any(p1, axis=1) & np.any(p2, axis=1)
    # c(s) = sum_x p1(x) p2(x + s) per overlapping column, all pairs at once through the
    # FFT (zero-padded: no wrap-around): the second profile is the first moved by s
    size = 1 << int(np.ceil(np.log2(2 * cols)))
    full = np.fft.irfft(np.conj(np.fft.rfft(p1, size)) * np.fft.rfft(p2, size), size)
    shifts = np.arange(-s_max, s_max + 1)
    c = full[:, shifts % size] / (cols - np.abs(shifts))
    i = np.argmax(c, axis=1)
    shift = (i - s_max).astype(float)
    inner = (i > 0) & (i < len(shifts) - 1)
    rows = np.flatnonzero(inner)
    cm, c0, cp = c[rows, i[rows] - 1], c[rows, i[rows]], c[rows, i[rows] + 1]
    den = cm - 2.0 * c0 + cp
    with np.errstate(invalid="ignore", divide="ignore"):
        # sub-pixel: the parabola through the peak and its neighbours
        shift[rows] += np.where(den < 0, 0.5 * (cm - cp) / den, 0.0)
    return shift, live


def flow_direction(frames, *, n_frames=48, lag=2, max_shift_px=24, min_shift_px=0.1, agreement=0.85,
                   min_votes=6):
    """The direction things move in ``frames`` (a Video or a (T, M, N) array).

    Parameters
    ----------
    n_frames : int
        A block of this many consecutive frames from the middle of the video is read
        (consecutive: random access in a compressed video costs a seek per frame, ~1 s
        each on tests/data/bulk-water.mov); the temporal median of every 4th is the
        static scene.
    lag : int
        Frames between the two of a pair; every frame of the block starts one.
    min_shift_px : float
        A pair votes when its profiles' shift (the correlation's peak, to a fraction
        of a pixel by the parabola through it and its neighbours) is at least this:
        slow cells move half a pixel per frame (1 mm/s at 0.23 um/px, 9000 frames/s).
    max_shift_px : int
        Largest displacement looked for (px per ``lag`` frames): 24 px per frame is
        5.5 um at 0.23 um/px, 50 mm/s at 9000 frames/s, beyond any plasma speed in
        the paper's channels.
    agreement, min_votes :
        Decided when at least ``min_votes`` pairs shift and at least ``agreement`` of
        them the same way; otherwise undecided (a video without flow, Brownian beads,
        a scene with too little in motion).

    Returns
    -------
    FlowDirection
    """
    n = len(frames)
    m = min(n, int(n_frames))
    if m < lag + 2:
        return FlowDirection(None)
    start = max(0, n // 2 - m // 2)
    block = np.stack([np.asarray(frames[start + i], np.float32) for i in range(m)])
    if block.ndim != 3:
        return FlowDirection(None)
    # the static scene: a moving thing covers a pixel in few frames (every 4th frame: a
    # median over axis 0 of the whole block cost 0.27 s on the 64 x 640 sample)
    reference = np.median(block[::4], axis=0)
    dev = np.abs(block - reference)
    seen = {}
    for sum_axis, name in ((1, "x"), (2, "y")):  # the columns' profile, then the rows'
        prof = dev.sum(axis=sum_axis).astype(np.float64)
        prof -= prof.mean(axis=1, keepdims=True)
        shift, live = _shifts(prof, lag, max_shift_px)
        if shift is None:
            continue
        plus = int(np.sum(live & (shift > min_shift_px)))
        minus = int(np.sum(live & (shift < -min_shift_px)))
        votes = plus + minus
        decided = votes >= min_votes and max(plus, minus) >= agreement * votes
        size = float(np.median(np.abs(shift[live]))) if live.any() else 0.0
        seen[name] = (decided, size, plus, minus)
    if "x" not in seen:
        return FlowDirection(None)
    name = "x"
    # along the channel things move by pixels per frame pair, across it (a channel
    # tilted by a few degrees, a cell drifting to the axis, noise) by a fraction of
    # that: the channel runs down the image only when the rows' profiles shift
    # consistently and at least twice as far as the columns'
    if "y" in seen and seen["y"][0] and seen["y"][1] > 2.0 * seen["x"][1]:
        name = "y"
    decided, _, plus, minus = seen[name]
    direction = ("+" if plus > minus else "-") + name if decided else None
    return FlowDirection(direction, int(plus), int(minus), m - lag)
