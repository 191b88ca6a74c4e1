"""ptv.detect: find things in frames.

Tracers: :func:`locate_tracers` (one frame) and :func:`locate_many` (a sequence).
Cells: :func:`estimate_background` (temporal median of a frame subsample),
:func:`find_walls` (channel walls and axis; :func:`motion_map` and
:func:`walls_from_motion` for the motion cue, :func:`user_walls` for given ones), :func:`detect_cells` (one frame),
:func:`detect_cells_block` and :func:`locate_block` (a chunk of frames per call, as the
pipeline streams), :func:`iter_detect_cells` (streaming), :func:`cell_mask` and
:func:`near_labels` (for the tracer detector).
"""

from ._background import Background, BackgroundWarning, ChannelScaleWarning, estimate_background
from .cells import cell_mask, detect_cells, detect_cells_block, iter_detect_cells, near_labels
from ._locate import locate_block, locate_many, locate_tracers
from ._walls import ChannelWalls, find_walls, user_walls
from ._walls_motion import MotionMap, motion_map, walls_from_motion

__all__ = [
    "Background",
    "BackgroundWarning",
    "ChannelScaleWarning",
    "ChannelWalls",
    "cell_mask",
    "detect_cells",
    "detect_cells_block",
    "estimate_background",
    "find_walls",
    "iter_detect_cells",
    "locate_block",
    "locate_many",
    "locate_tracers",
    "motion_map",
    "MotionMap",
    "near_labels",
    "user_walls",
    "walls_from_motion",
]
