"""Cell tracks: ids over frames, speed v_RBC, shape class, and the gap d_RBC of a pair.

Array core, DataFrame shell (like trackpy): the per-frame tables of
:func:`ptv.detect.cells.detect_cells` are linked into tracks (column ``cell``),
each track gets a robust speed and a shape class, and consecutive cells of a train
give the interior gap per frame.  :func:`track_cells` runs everything on a Video in
one streaming pass (plus a sparse read of at most 200 frames for the background).

Units: tables stay in px and frames (trackpy's convention); physical columns carry
their unit in the name (``t_s``, ``x_um``, ``v_mm_s``, ``d_um``).
"""

import dataclasses

import numpy as np
import pandas as pd

from ptv.errors import InputError
from ptv.track._cell_gaps import cell_gaps
from ptv.track._cell_link import link_cells
from ptv.track._cell_summary import (_DEFAULT_UM_PER_PX, _FRAGMENT_UM, _MAX_CELL_LENGTH_UM, VelocityFit, _apply_rear,
                                     _faint_edges, _flag_merged, cell_summary, classify_shape, fit_velocity)
# the names of this module before its split, kept importable from here (tests and benchmarks)
from ptv.track._cell_link import _link_cells_holding  # noqa: F401
from ptv.track._cell_summary import _ASYM_SPLIT, _FAINT_MIN_FRAMES, _OFFSET_SPLIT_UM, _UM_PER_MM  # noqa: F401
from ptv.track._cell_summary import _cell_summary_rows, _dimple_depth, _section_rear, _share_depths  # noqa: F401


__all__ = ["link_cells", "fit_velocity", "VelocityFit", "classify_shape", "cell_summary", "cell_gaps",
           "CellTracks", "finish_tracks", "track_cells"]


# -- the whole pass --------------------------------------------------------------------------
@dataclasses.dataclass
class CellTracks:
    """Everything :func:`track_cells` finds in a video.

    Attributes
    ----------
    cells : DataFrame
        Per frame per cell (px and frames; ``cell`` the track id; ``merged`` and
        ``partial`` flags; ``fragment``: a piece of a cell seen in pieces in that
        frame, which carries the cell's id and is no cell of its own (the frame's rows
        of that cell are all flagged ``merged``, so that no measurement comes from a
        piece); ``t_s``, ``x_um``, ``nose_x_um``, ``rear_x_um`` when the acquisition
        is known).
    summary : DataFrame
        Per cell (:func:`cell_summary`).
    gaps : DataFrame
        Per frame per pair (:func:`cell_gaps`).
    pairs : DataFrame
        Per pair (:func:`cell_gaps`).
    background : Background
    walls : ChannelWalls
    """

    cells: pd.DataFrame
    summary: pd.DataFrame
    gaps: pd.DataFrame
    pairs: pd.DataFrame
    background: object
    walls: object


# a cell's track takes no detection 3 times larger or smaller than its last one (link_cells)
_MAX_AREA_RATIO = 3.0


def finish_tracks(detections, *, um_per_px=None, fps=None, flow_direction="+x", max_disp_px=25.0, memory=3,
                  background=None, walls=None):
    """Link per-frame detections and compute summaries (the table half of :func:`track_cells`).

    The linking keeps one id per cell while it is in view: pieces of a cell near the
    detection of its track in the same frame are its fragments (within 6 um), and a
    cell missed for up to 30 frames inside the view (the image width from
    ``background``) keeps its id (:func:`link_cells`).  Summaries and gaps are computed
    without the fragments.

    For a pipeline that also locates tracers: stream the frames with
    :func:`ptv.detect.iter_detect_cells` (which yields each frame, its cells and
    their label image, for :func:`ptv.detect.cell_mask`), concatenate the cell
    tables, and pass them here.

    Parameters
    ----------
    detections : DataFrame
        Concatenated :func:`ptv.detect.detect_cells` tables.
    um_per_px, fps : float, optional
    flow_direction : {"+x", "-x"}
    max_disp_px, memory : see :func:`link_cells`.
    background, walls : optional
        Stored in the result.

    Returns
    -------
    CellTracks
    """
    # fragments of one cell: centroids within 6 um (half the length of the longest
    # cell, a slipper, is ~4.5 um; two cells of a pair that are both seen are each
    # assigned to their own track first, so only left-over detections are fragments)
    frag_px = _FRAGMENT_UM / (um_per_px if um_per_px else _DEFAULT_UM_PER_PX)
    shape = getattr(background, "shape", None)
    view = (0.0, float(shape[1] - 1)) if shape is not None else None
    cells = link_cells(detections, max_disp_px=max_disp_px, memory=memory, fragment_px=frag_px, view_px=view,
                       max_area_ratio=_MAX_AREA_RATIO)
    if len(cells):
        merged = _flag_merged(cells, _MAX_CELL_LENGTH_UM / um_per_px if um_per_px else None)
        # a frame where a cell was seen in pieces measures none of them whole
        frag = cells["fragment"].to_numpy(bool)
        pieces = pd.MultiIndex.from_arrays([cells["frame"], cells["cell"]])
        hit = pieces.isin(pieces[frag])
        cells["merged"] = merged | frag | hit
    else:
        cells["merged"] = pd.Series(dtype=bool)
    if len(cells) and "profile" in cells:
        cells = _faint_edges(cells, 1.0 if flow_direction == "+x" else -1.0)
    whole = cells[~cells["fragment"]] if len(cells) else cells
    summary = cell_summary(whole, um_per_px=um_per_px, fps=fps, flow_direction=flow_direction)
    if len(cells):
        cells = _apply_rear(cells, summary, 1.0 if flow_direction == "+x" else -1.0)
    cells = cells.drop(columns=[c for c in ("profile", "profile_x0", "profile_noise") if c in cells])
    gaps, pairs = cell_gaps(cells[~cells["fragment"]], um_per_px=um_per_px, fps=fps, flow_direction=flow_direction)
    cells["t_s"] = cells["frame"] / fps if fps else np.nan
    for c in ("x", "nose_x", "rear_x", "tail_x"):
        cells[f"{c}_um"] = cells[c] * um_per_px if um_per_px else np.nan
    return CellTracks(cells.reset_index(drop=True), summary, gaps, pairs, background, walls)


def track_cells(video, *, background=None, walls=None, n_background=200, chunk_size=64, max_disp_px=25.0,
                memory=3, progress=False, **detect_options):
    """Detect, link and measure the cells of a video in one streaming pass.

    Parameters
    ----------
    video : Video
        A lazy :class:`ptv.io.Video` (or anything with ``len``, ``iter_chunks`` and
        ``frame_shape``); its ``acquisition`` gives fps, um_per_px, channel width and
        flow direction when present.
    background : Background, optional
        Default: :func:`estimate_background` over ``n_background`` frames.
    walls : ChannelWalls, optional
        Default: :func:`find_walls` on the background (a ChannelScaleWarning when the
        width disagrees with um_per_px by more than 10 %).
    chunk_size : int
        Frames read at a time.
    max_disp_px, memory : see :func:`link_cells`.
    progress : bool
        Show a progress bar.
    **detect_options
        Passed to :func:`ptv.detect.detect_cells` (``threshold``, ``polarity``, ...).

    Returns
    -------
    CellTracks
        With no cells in the video, empty tables (not an error).
    """
    from ptv.detect._background import estimate_background, find_walls
    from ptv.detect.cells import iter_detect_cells

    if len(video) == 0:
        raise InputError("the video has no frames")
    acq = getattr(video, "acquisition", None)
    um = getattr(acq, "um_per_px", None)
    fps = getattr(acq, "fps", None)
    width = getattr(acq, "channel_width_um", 12.0) or 12.0
    direction = getattr(acq, "flow_direction", "+x") or "+x"
    if background is None:
        background = estimate_background(video, n_frames=n_background, chunk_size=chunk_size)
    if walls is None:
        walls = find_walls(background, um_per_px=um, channel_width_um=width)
    from ptv.detect.cells.segment import cell_background

    background = cell_background(video, background)  # a dim integer video's, de-quantized
    opts = dict(detect_options)
    opts.setdefault("um_per_px", um)
    opts.setdefault("flow_direction", direction)
    frames = iter_detect_cells(video, background, walls, chunk_size=chunk_size, **opts)
    if progress:
        from ptv._progress import progress as _progress

        frames = _progress(frames, total=len(video), desc="cells")
    tables = [t for _, _, t, _ in frames if len(t)]
    from ptv.detect.cells.detect import _empty_table

    det = pd.concat(tables, ignore_index=True) if tables else _empty_table()
    return finish_tracks(det, um_per_px=um, fps=fps, flow_direction=direction, max_disp_px=max_disp_px,
                         memory=memory, background=background, walls=walls)
