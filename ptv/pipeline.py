"""analyze_video: one video in, the flow around its cells out.

Orchestration only: the numerics live in ptv.detect, ptv.track and ptv.analysis.
The scene decides what runs: without cells, lab-frame tracks (and nothing that needs
a cell); with one cell, the co-moving frame and the sigmoid fits of tracers passing
it; with a slipper, the reversal region behind it; with a pair, the orbits of the
tracers trapped between the cells and their period; with several pairs at different
gaps, the period law T(d_RBC).

Frames are read once, in chunks (plus a subsample of at most a few hundred frames for
the background model when cells are detected); nothing holds the whole video.  The
cell stage (background, walls, cells per chunk) is ``ptv._cell_stage``; the tracer
detection over chunks and its processes ``ptv._chunks``.
"""

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from ptv._cell_stage import _CellStage, _accepted_labels, _cell_prior, _empty_cells, _motion, _off_cell_parts
from ptv._chunks import (_ChunkWork, _install_work, _Oriented, _n_processes, _release_free_memory, _run_chunk,
                         _with_previous)
from ptv._pool import ordered_map
from ptv._progress import progress
from ptv.errors import InputError
from ptv.io import atomic_directory, open_video

__all__ = ["Analysis", "analyze_video", "default_diameter"]


def default_diameter(um_per_px):
    """Feature size (px) for 250 nm tracers: about 0.8 um in the image, odd, at least 5.

    A 250 nm bead at NA 1.25 images as a spot of sigma 0.1-0.2 um in focus, 0.2-0.3 um
    a micrometre out of it: 0.8 um is +-2 sigma of the widest that are tracked.  A
    larger window takes in the neighbours of the crowded vortex between two cells: at
    0.15 um/px (a 100x objective) 1 um (7 px) against 0.8 um (5 px) lost in-focus
    recall, 0.878 against 0.909 on tests/_foreign.py's pair (link precision 0.950
    against 0.970) and 0.823 against 0.844 on a ptv.synth pair, period and d_RBC the
    same; at 0.23 um/px both rules give 5 px.
    """
    d = max(5, int(round(0.8 / um_per_px)))
    return d + 1 - d % 2


@dataclass
class Analysis:
    """The result of :func:`analyze_video`.

    Attributes
    ----------
    cells : DataFrame
        Per frame and cell (px, frames): ``frame, cell, x, y, nose_x, rear_x, ...``.
    tracks : DataFrame
        Linked tracer positions: ``frame, particle, x, y`` (px), ``t_s, x_um, y_um,
        vx_mm_s, vy_mm_s`` and, with cells, the co-moving columns
        (``cell, x_rel_um, y_rel_um, vx_rel_mm_s, vy_rel_mm_s``; with a pair ``pair,
        x_gap_um, y_gap_um``).
    summary : dict
        What ``summary.json`` holds (keys fixed in DESIGN.md, plus diagnostics).
    results : dict
        Analysis objects by name (``sigmoid`` DataFrame, ``orbits`` DataFrame,
        ``period`` PeriodSummary, ``period_law`` fit, ``flow_map``, ``reversal``), for
        notebooks.
    """

    cells: pd.DataFrame
    tracks: pd.DataFrame
    summary: dict
    results: dict = field(default_factory=dict)
    background: np.ndarray | None = None
    # what figures/background.png draws (one frame's worth: see _CellStage.snapshot)
    diagnostics: dict = field(default_factory=dict)

    def save(self, directory, *, figures=True):
        """Write summary.json, tracks.parquet, cells.parquet, figures/ and report.html into ``directory``.

        Everything is written into a temporary sibling first and moved in file by
        file at the end, so a failure leaves what was there before untouched.
        Returns the directory as a Path.
        """
        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            with open(tmp / "summary.json", "w") as fh:
                json.dump(_jsonable(self.summary), fh, indent=2, allow_nan=False)
                fh.write("\n")
            self.tracks.to_parquet(tmp / "tracks.parquet", index=False)
            self.cells.to_parquet(tmp / "cells.parquet", index=False)
            t0 = time.perf_counter()
            captions = self._figures(tmp / "figures") if figures else None
            from ptv.report import write_report

            shown = _jsonable(self.summary)
            shown["timings_s"] = {**shown.get("timings_s", {}), "figures_s": time.perf_counter() - t0}
            write_report(tmp, shown, captions)
        return directory

    def _figures(self, folder):
        """The run's figures as PNG files in ``folder``; returns ``{name: title}`` in reading order."""
        from ptv._figures import save_figures

        return save_figures(self, folder)


def _jsonable(obj):
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


def analyze_video(path_or_video, *, fps=None, um_per_px=None, diameter=None, polarity=None,
                  search_range=None, memory=3, min_track_length=10, cells=True, chunk_size=64,
                  locate_options=None, processes=None, walls=None):
    """Analyze a high-speed video of red blood cells and tracers.

    Parameters
    ----------
    path_or_video : path or Video
    fps, um_per_px : float, optional
        Acquisition frame rate (frames/s) and pixel size (um/px); override the sidecar.
        Both must be known from one or the other.
    diameter : float, optional
        Tracer feature size (px). Default: the acquisition's ``tracer_diameter_px``,
        else :func:`default_diameter` (about 0.8 um).
    polarity : {"auto", "bright", "dark"}, optional
        Default: the acquisition's ``tracer_polarity`` ("auto" unless set).
    search_range : float, optional
        Linking radius (px) around each tracer's predicted position. Default: 3 px
        plus half the fastest cell's step per frame.
    memory : int
        Frames a tracer may be missed and its track continued.
    min_track_length : int
        Shorter tracks are dropped (they carry no velocity and mostly noise).
    cells : bool
        Detect and track red blood cells (False: tracers only, lab frame).
    chunk_size : int
        Frames per chunk of the streaming pass.
    locate_options : dict, optional
        More options for :func:`ptv.locate_tracers` (threshold, refine, ...).
    processes : int, optional
        Worker processes for the per-frame detection (cells and tracers), once the
        tracers' polarity and spot width are decided on the first chunks; the results do
        not depend on it.  Default: the cores available, at most 4, and 1 for videos of
        fewer than 4 chunks left.  1: everything in this process (always so in a
        daemonic process, e.g. a multiprocessing.Pool worker analysing one video).
    walls : sequence, optional
        The channel walls by hand, ``[top, bottom]`` rows (px) at column 0 of the video
        (optionally ``[top, bottom, tilt]``, tilt in px per px): no wall detection.
        Default: the acquisition's ``walls_px`` (sidecar), else found in the video.
        Outside the frame, in the wrong order or more than 25 % from
        ``channel_width_um / um_per_px`` apart: InputError.

    Returns
    -------
    Analysis
    """
    from ptv.analysis import single_cell_analysis, train_analysis
    from ptv.analysis._scene import _MAX_ORBIT_SPEED
    from ptv.track import comoving, link_arrays, pair_gaps
    from ptv.detect._weak import WEAK_LEVEL
    from ptv.track._ghosts import ghost_rows
    from ptv.track._stuck import stuck_rows
    from ptv.track._wall_movers import wall_mover_rows

    t_start = time.perf_counter()
    video = open_video(path_or_video, fps=fps, um_per_px=um_per_px)
    acq = video.acquisition.require("fps", "um_per_px")
    n = len(video)
    if diameter is None:
        diameter = acq.tracer_diameter_px or default_diameter(acq.um_per_px)
    if not (isinstance(diameter, (int, float)) and math.isfinite(diameter) and diameter >= 3):
        raise InputError(f"diameter must be a number of pixels >= 3, not {diameter!r}")
    polarity = polarity or acq.tracer_polarity
    if polarity not in ("auto", "bright", "dark"):
        raise InputError(f"polarity must be auto, bright or dark, not {polarity!r}")
    _n_processes(processes, n, chunk_size)  # a bad value fails before any work
    _given_walls(walls, acq, video.frame_shape)  # checked before any work, too
    acq, direction_note = _seen_direction(video, acq)
    given = _given_walls(walls, acq, video.frame_shape)  # in the pipeline's columns
    from ptv._compile import ensure_compiled

    compile_s = ensure_compiled()  # 0.0: nothing left to compile since issue 14 (ptv._compile.KERNELS empty)
    stored_shape = tuple(video.frame_shape)
    if acq.flow_direction != "+x":
        # turn the frames once, so that every stage sees the channel along x and the
        # cells move towards +x (DESIGN: x positive downstream): mirrored for "-x" (x
        # columns then count from the right edge), transposed for a channel running
        # down the image ("+y"; "-y" transposed and mirrored)
        video = _Oriented(video, acq.flow_direction)
    notes = [direction_note] if direction_note else []
    timings = {"compile_s": compile_s}

    # --- cells: background model, then per-frame segmentation in the streaming pass
    cell_stage = _CellStage(video, acq, walls=given) if cells else None
    timings["background_s"] = time.perf_counter() - t_start - compile_s

    # --- one pass over the frames: cells and tracers
    features, weak_features = [], []
    opts = dict(locate_options or {})
    sigma = opts.pop("sigma", None)
    camera = cell_stage.bg.camera if cell_stage else None
    if camera is not None and camera.model == "poisson" and "noise" not in opts:
        # the camera's photon-transfer curve fits: its variance model for every fit (ep
        # calibrated with the camera's gain and offset, not a constant variance)
        opts.update(camera.locate_options())
    if cell_stage is not None and cell_stage.walls is None and "background" not in opts:
        # no channel found, so no mask: the static scene is subtracted (per frame, scaled
        # by its gain) before detection, so that walls, steps, halos and texture give no
        # tracers (issue 15). (With walls found the mask already keeps the channel; there
        # the subtraction raised the tracked positions on sample_videos/cluster.avi from
        # 5901 to 8469 but 2.3 % of them, along a wall, were false: not used yet.)
        opts["background"] = cell_stage.bg
    if opts.get("refine", "mle") == "mle":
        # the weak spots too (ptv.detect._weak: extrema above 4 sd that are no detection):
        # not tracers, the fillers of the tracks' gaps (ptv.track._fill: hysteresis)
        opts.setdefault("weak_threshold", WEAK_LEVEL)
    work = _ChunkWork(cell_stage, diameter, opts)
    bar = progress(total=n, desc="analyzing")
    t0 = time.perf_counter()
    chunks = _with_previous(video.iter_chunks(chunk_size))
    done = 0

    def collect(cells_found, f, n_block):
        nonlocal done
        if cells_found is not None and len(cells_found):
            cell_stage.detections.append(cells_found)
        if "weak" in f:
            weak = f["weak"].to_numpy()
            if weak.any():
                weak_features.append(f[weak].drop(columns="weak").reset_index(drop=True))
            f = f[~weak].drop(columns="weak").reset_index(drop=True) if weak.any() else f.drop(columns="weak")
        features.append(f)
        done += n_block
        bar.update(n_block)

    # polarity and spot width are decided once, on the first frames with candidates, and
    # kept, so that every frame is measured with the same model (as locate_many); until
    # then the chunks run here, one after the other, and the rest, whose every input is
    # then fixed, in worker processes (the results are the same as in one process)
    for start, block, previous in chunks:
        cells_found, f, polarity, sigma = work(start, block, polarity, sigma, previous)
        collect(cells_found, f, len(block))
        if polarity != "auto" and sigma is not None:
            break
    n_proc = _n_processes(processes, n - done, chunk_size)
    if n_proc > 1:
        items = ((start, block, polarity, sigma, previous) for start, block, previous in chunks)
        for cells_found, f, n_block in ordered_map(_run_chunk, items, processes=n_proc, initializer=_install_work,
                                                   initargs=(work,)):
            collect(cells_found, f, n_block)
    else:
        for start, block, previous in chunks:
            cells_found, f, polarity, sigma = work(start, block, polarity, sigma, previous)
            collect(cells_found, f, len(block))
    bar.close()
    timings["detect_s"] = time.perf_counter() - t0
    cell_table, cell_summary = cell_stage.finish(video) if cell_stage else (_empty_cells(), [])
    notes.extend(cell_stage.notes + cell_stage.warnings if cell_stage else [])
    n_unexposed = sum(int(f.attrs.get("n_unexposed", 0)) for f in features)
    if n_unexposed:
        notes.append(f"{n_unexposed} frames are no exposure of the scene (all one value, or their level over 2x off "
                     "the background's: a camera's blank frames, a closed shutter, a flash) and were analysed as empty")
    n_stale = sum(int(f.attrs.get("n_stale", 0)) for f in features)
    n_kept = sum(len(f) for f in features)
    inter_frame = n_stale > 0.01 * (n_stale + n_kept)  # (an inter-frame codec: H.264, MPEG)
    if inter_frame:
        notes.append(_stale_note(n_stale, n_kept))
    # drop detections on or within margin_px of an accepted cell (rim and body features;
    # blobs that were not accepted as cells, beads or dirt, mask nothing): a row mask per
    # chunk, the chunks' tables kept as they are until the tracks are gathered from them
    # (blobs set aside as defocused tracers or cells joined by other blobs: all of their
    # label, their threshold's fringe too)
    accepted, whole = _accepted_labels(cell_table), cell_stage.masked_whole(polarity) if cell_stage else set()
    parts, empty = _off_cell_parts(features, accepted, whole=whole)
    weak_parts, _ = _off_cell_parts(weak_features, accepted, whole=whole)
    diagnostics = cell_stage.snapshot(video, cell_table, parts) if cell_stage else {}
    n_features = sum(int(keep.sum()) for _, keep in parts)
    if n_features == 0 and len(cell_table) == 0:
        raise InputError(f"nothing to analyze: no cells and no tracers found in {n} frames "
                         f"(polarity {polarity}, diameter {diameter:g} px; check --polarity and --diameter)")

    # --- linking, with the cells' motion as the predictor of a tracer's first step
    t0 = time.perf_counter()
    motion = _motion(cell_table, acq)
    prior = _cell_prior(motion)
    if search_range is None:
        fastest = float(np.max(np.abs(motion["vx"]))) if len(motion) else 0.0
        search_range = 3.0 + 0.5 * fastest
    if n_features:
        # linked on the positions alone (what ptv.track.link reads), and only the rows
        # of tracks long enough are then copied out of the chunks, once: the one table
        # of that size that the analysis holds (tracks grows with the video's length)
        frames = np.concatenate([f["frame"].to_numpy()[keep] for f, keep in parts])
        coords = np.concatenate([f[["x", "y"]].to_numpy(float)[keep] for f, keep in parts])
        ids = link_arrays(frames, coords, search_range, memory=memory, prior=prior)
        long = np.bincount(ids)[ids] >= min_track_length
        tracks, n_filled = _filled_tracks(parts, weak_parts, frames, coords, ids, long, memory)
        del frames, coords, ids, long
    else:
        feats = (empty.reset_index(drop=True) if empty is not None
                 else pd.DataFrame(columns=["frame", "x", "y", "mass", "ep"]))
        tracks = feats.assign(particle=pd.Series(dtype=np.int64))
        n_filled = 0
    del parts, empty, weak_parts
    _release_free_memory()
    # tracks that do not move (dirt on the optics, dead pixels, stuck beads) are no flow
    gone, n_stuck = stuck_rows(tracks)
    if n_stuck:
        notes.append(f"{n_stuck} tracks that did not move were dropped with every detection at their sites "
                     f"({int(gone.sum())} positions; within 0.4 px of one point over >= 60 frames: dirt on the "
                     "optics, dead pixels, stuck beads)")
        tracks = tracks[~gone].reset_index(drop=True)
    if inter_frame:
        # the codec's old tracer images touched up by a residual (not bit-identical copies)
        gone, n_ghost, n_stale_pos = ghost_rows(tracks, cell_stage.walls if cell_stage else None,
                                                 um_per_px=acq.um_per_px)
        if gone.any():
            what = ([f"{n_ghost} tracks standing still in the flow"] if n_ghost else []) + (
                [f"{n_stale_pos} positions where a moving track stood still for a frame"] if n_stale_pos else [])
            notes.append(f"{' and '.join(what)} dropped: old tracer images the codec kept in place")
            tracks = tracks[~gone].reset_index(drop=True)
    del gone
    tracks = comoving(tracks, cell_table, fps=acq.fps, um_per_px=acq.um_per_px)
    # tracks along a wall at their cell's speed: the cell's halo meeting the wall, no flow
    gone, n_wall_movers = wall_mover_rows(tracks, cell_stage.walls if cell_stage else None,
                                          um_per_px=acq.um_per_px)
    if n_wall_movers:
        notes.append(f"{n_wall_movers} tracks within 0.6 um of a wall moving at their cell's speed were dropped "
                     f"({int(gone.sum())} positions: a cell's appearance; the plasma there is slow)")
        tracks = tracks[~gone].reset_index(drop=True)
    del gone
    _release_free_memory()
    timings["link_s"] = time.perf_counter() - t0

    # --- analyses the scene calls for
    t0 = time.perf_counter()
    results = {}
    summary_cells = [{"cell": c["cell"], "v_mm_s": c["v_mm_s"], "shape": c.get("shape")} for c in cell_summary]
    v_rbc = float(np.mean([c["v_mm_s"] for c in cell_summary])) if cell_summary else None
    d_rbc = cell_stage.gap_um() if cell_stage and len(cell_summary) >= 2 else None
    orbits_list, period, period_err, n_orbits_used, period_note = [], None, None, 0, None
    period_warnings = []
    if len(cell_summary) >= 1 and len(tracks):
        results.update(single_cell_analysis(tracks, cell_summary, fps=acq.fps, um_per_px=acq.um_per_px,
                                            channel_width_um=acq.channel_width_um))
    gaps, pairs = [], pair_gaps(motion)  # consecutive cells in view together (comoving's pairs)
    if "pair" in tracks and (tracks["pair"] >= 0).any():
        # each gap of a train on its own tracers; summary.json's orbits and period are
        # those of the gap whose d_RBC it gives (the pair seen longest), every gap in "gaps"
        gaps = train_analysis(tracks, _pair_table(pairs, cell_stage), v_rbc_mm_s=v_rbc)
        reported = _reported_gap(gaps, cell_stage)
        if len(gaps) > 1:
            notes.append(_train_note(gaps, reported, len(cell_summary)))
    if gaps and reported is None:
        notes.append("no tracers between the cells of the pair whose d_rbc_um is given: no period for it (the other "
                     "gaps' periods are in \"gaps\")")
    elif gaps:
        orbit_res = {k: reported[k] for k in ("orbits", "trapped", "period")}
        results.update(orbit_res)
        good = orbit_res["orbits"][orbit_res["orbits"]["success"]]
        orbits_list = good[["particle", "period_s", "fraction_observed"]].to_dict("records")
        combined = orbit_res["period"]
        period, period_err = combined.period_s, combined.stderr_s
        n_orbits_used, period_note = combined.n_orbits, combined.note or None
        for o in orbits_list:  # which orbits the period rests on
            o["used"] = o["particle"] in combined.particles
        if combined.note:
            notes.append(combined.note)
        if not combined:
            # no period, and why: what became of the tracks between the cells
            why = orbit_res["orbits"]["reason"].astype(str).value_counts() if len(orbit_res["orbits"]) else {}
            period_note = (f"no period: {combined.reason} among the {len(orbit_res['orbits'])} track(s) between the "
                           "cells" + (" (" + "; ".join(f"{n}: {r}" for r, n in why.items()) + ")" if len(why) else ""))
            notes.append(period_note)
        reasons = orbit_res["orbits"]["reason"].astype(str)
        n_fast = int(reasons.str.startswith("faster than the vortex").sum())
        if n_fast:
            notes.append(f"{n_fast} track(s) set aside whose fitted period is shorter than the pair's vortex allows "
                         f"(a loop of d_RBC at {_MAX_ORBIT_SPEED:g} x v_RBC): jitter, not orbits")
        if combined and (combined.partial_only or combined.n_orbits == 1):  # uncertain: on the one-line output
            period_warnings.append(f"period {1e3 * period:.3g} ms uncertain: {combined.note}")
    elif len(cell_summary) >= 2 and not gaps:
        notes.append("two cells but no tracers between them: no orbit analysis")
    period_law = None
    if gaps:
        results["gaps"] = gaps
        law = _gaps_law(gaps)
        if law:
            results["period_law"] = law
            period_law = {"v_t_mm_s": float(law.v_t_mm_s), "v_t_stderr_mm_s": float(law.stderr),
                          "n_gaps": int(law.n_points)}
    timings["analysis_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    results["view"] = _view(video, cell_table, cell_stage, acq, motion, pairs)
    timings["view_s"] = time.perf_counter() - t0
    timings["total_s"] = time.perf_counter() - t_start

    summary = {
        "n_frames": n,
        "fps": acq.fps,
        "um_per_px": acq.um_per_px,
        "cells": summary_cells,
        "v_rbc_mm_s": v_rbc,
        "d_rbc_um": d_rbc,
        # the interval the true gap lies in when the leading cell's rear surface is not
        # seen (d_rbc_um is then its lower bound, the outline's); None: d_rbc_um measured
        "d_rbc_range_um": list(cell_stage.d_range_um) if cell_stage and cell_stage.d_range_um else None,
        "orbits": orbits_list,
        "period_s": period,
        "gaps": [_gap_record(g) for g in gaps],
        "period_law": period_law,
        # diagnostics
        "period_stderr_s": period_err,
        "n_orbits_used": n_orbits_used,
        "period_note": period_note,
        "video": str(video.path) if video.path else None,
        "frame_shape": list(stored_shape),
        "polarity": polarity,
        "noise": _noise_summary(camera, opts),
        "diameter_px": float(diameter),
        "search_range_px": float(search_range),
        "n_features": int(n_features),
        "n_tracks": int(tracks["particle"].nunique()) if len(tracks) else 0,
        "n_stuck_tracks": int(n_stuck),
        # track positions in gaps the linker bridged, from spots in no track (weak ones too)
        "n_filled_positions": int(n_filled),
        "n_wall_mover_tracks": int(n_wall_movers),
        "flow_direction": acq.flow_direction,
        "processes": n_proc,
        "scene": "pair" if len(cell_summary) >= 2 else ("single cell" if cell_summary else "no cells"),
        "walls_px": cell_stage.walls_summary(video.frame_shape[1], acq.flow_direction) if cell_stage else None,
        "warnings": (list(cell_stage.warnings) if cell_stage else []) + period_warnings,
        "notes": notes,
        "timings_s": timings,
        "acquisition": {**acq.to_dict(), "sources": dict(acq.sources)},
    }
    for key in ("sigmoid_summary", "reversal_summary"):
        if key in results:
            summary[key.replace("_summary", "")] = results.pop(key)
    background = cell_stage.background if cell_stage else None
    return Analysis(cells=cell_table, tracks=tracks, summary=summary, results=results, background=background,
                    diagnostics=diagnostics)


def _pair_table(pairs, cell_stage):
    """``pairs`` (``pair_gaps`` of the cells' motion: ``comoving``'s order, its ``pair``
    column) with their d_RBC and time together."""
    seen = cell_stage.tracks.pairs if cell_stage is not None and cell_stage.tracks is not None else None
    d, n = [], []
    for p in pairs.itertuples():
        row = (seen[(seen["lead"] == p.leading) & (seen["trail"] == p.trailing)]
               if seen is not None and len(seen) else ())
        d.append(float(row["d_mean_um"].iloc[0]) if len(row) else math.nan)
        n.append(int(row["n_frames"].iloc[0]) if len(row) else int(p.last_frame - p.first_frame + 1))
    return pairs.assign(d_rbc_um=d, n_frames=n)


def _longest_pair(cell_stage):
    """``(leading, trailing)`` of the pair seen longest (``_CellStage.longest_pair``: the
    one whose d_RBC summary.json gives), or None."""
    top = cell_stage.longest_pair() if cell_stage is not None else None
    return None if top is None else (int(top["lead"]), int(top["trail"]))


def _reported_gap(gaps, cell_stage):
    """The gap of the pair seen longest (whose d_RBC summary.json gives), or None."""
    top = _longest_pair(cell_stage)
    if top is None:
        return gaps[0] if len(gaps) == 1 else None
    return next((g for g in gaps if top in g["cells"]), None)


def _gap_record(g):
    """summary.json's entry of one gap: its pairs' cells, d_RBC, time in view and period."""
    P = g["period"]
    return {"cells": [list(c) for c in g["cells"]], "d_rbc_um": g["d_rbc_um"], "n_frames": g["n_frames"],
            "period_s": P.period_s, "period_stderr_s": P.stderr_s, "n_orbits_used": P.n_orbits,
            "period_note": P.note or None}


def _gaps_law(gaps):
    """Eq. 1 fitted to a train's gaps (at least two with a period and a d_RBC), or None."""
    from ptv.analysis import fit_period_law

    pts = [(g["d_rbc_um"], g["period"].period_s, g["period"].stderr_s) for g in gaps
           if g["d_rbc_um"] is not None and g["period"]]
    if len(pts) < 2:
        return None
    d, T, err = (np.array(v, float) for v in zip(*pts))
    weighted = bool(np.all(np.isfinite(err) & (err > 0)))
    law = fit_period_law(d, T, T_err_s=err if weighted else None)
    return law or None


def _train_note(gaps, reported, n_cells):
    """The note of a video with several gaps between cells (a train)."""
    def one(g):
        d = "d_RBC unknown" if g["d_rbc_um"] is None else f"d_RBC {g['d_rbc_um']:.1f} um"
        P = g["period"]
        return f"{d}: " + (f"T {1e3 * P.period_s:.3g} ms" if P else "no period")
    which = ("the pair seen longest's" if reported is not None else "none of them (no tracers in that pair)")
    return (f"{len(gaps)} gaps between {n_cells} cells, each measured on its own tracers ("
            + "; ".join(one(g) for g in gaps) + f"): d_rbc_um and period_s are {which}; every gap in \"gaps\"")


def _view(video, cell_table, cell_stage, acq, motion, pairs):
    """The cells as seen in their co-moving frame, for Fig. 1a and the flow maps (or None)."""
    from ptv._view import comoving_view

    if cell_stage is None or len(cell_table) == 0:
        return None
    top = _longest_pair(cell_stage)
    if top is not None and len(pairs) > 1:  # a train: the view of the pair whose gap summary.json gives
        mine = pairs[(pairs["leading"] == top[0]) & (pairs["trailing"] == top[1])]
        pairs = mine if len(mine) else pairs
    return comoving_view(video, cell_table, motion, background=cell_stage.background, walls=cell_stage.walls,
                         pairs=pairs, um_per_px=acq.um_per_px, fps=acq.fps)


def _stale_note(n_stale, n_kept):
    """The note of a video whose frames copy blocks of the previous one (inter-frame compression)."""
    return (f"{n_stale} of {n_stale + n_kept} tracer detections ({n_stale / (n_stale + n_kept):.0%}) were "
            "bit-identical copies of the previous frame's pixels, dropped: the video is compressed with "
            "inter-frame prediction (H.264, MPEG), which keeps old tracer images in the blocks it skips; the "
            "tracks, and the orbits and period from them, rest on the blocks it coded anew and may be wrong; ep, "
            "from a noise the codec smoothed away, understates the position errors")


def _noise_summary(camera, opts):
    """summary.json's ``noise``: the camera model from the background frames' photon-transfer
    curve (``model, gain_adu_per_e, offset_adu, read_noise_e``, ...) and ``used``: the
    model the tracer fits used ("auto": decided per block from the frames)."""
    d = camera.as_dict() if camera is not None else {
        "model": None, "gain_adu_per_e": None, "offset_adu": None, "read_noise_e": None,
        "reason": "no background model (cells=False)"}
    d["used"] = opts.get("noise", "auto")
    return d


def _filled_tracks(parts, weak_parts, frames, coords, ids, long, memory):
    """The tracks (``long``: the rows of ``parts`` in tracks long enough, ``ids`` their
    particles; ``frames, coords`` the parts' kept rows) with the gaps the linker's memory
    bridged filled (:func:`ptv.track._fill.fill_gaps`) from the detections in no track
    and the weak spots (``weak_parts``); returns ``(tracks, n_filled)``, by frame.
    ``parts`` and ``weak_parts`` are emptied.
    """
    from ptv.track._fill import fill_gaps

    spare = np.flatnonzero(~long)
    wf = [f["frame"].to_numpy()[keep] for f, keep in weak_parts]
    wc = [f[["x", "y"]].to_numpy(float)[keep] for f, keep in weak_parts]
    ep = [f["ep"].to_numpy(float)[keep] for f, keep in parts + weak_parts]
    sf = np.concatenate([frames[spare]] + wf)
    sc = np.concatenate([coords[spare]] + wc) if len(sf) else np.zeros((0, 2))
    se = np.concatenate([np.concatenate(ep[:len(parts)])[spare]] + ep[len(parts):])
    take, filled_ids = fill_gaps(frames[long], coords[long, 0], coords[long, 1], ids[long], sf, sc[:, 0], sc[:, 1],
                                 max_gap=memory, spare_ep=se)
    del sf, sc, se, wf, wc, ep
    strong = take < len(spare)
    rows = long.copy()
    rows[spare[take[strong]]] = True
    ids = ids.copy()
    ids[spare[take[strong]]] = filled_ids[strong]
    tracks = _gather(parts, rows)
    tracks["particle"] = ids[rows]
    if not (~strong).any():
        weak_parts.clear()
        return tracks, len(take)
    n_weak = sum(int(keep.sum()) for _, keep in weak_parts)
    at = take[~strong] - len(spare)
    wrows = np.zeros(n_weak, bool)
    wrows[at] = True
    wids = np.zeros(n_weak, tracks["particle"].dtype)
    wids[at] = filled_ids[~strong]
    weak = _gather(weak_parts, wrows)
    weak["particle"] = wids[wrows]
    # the few weak rows merged in by frame, column by column (no second full-size table)
    order = np.argsort(np.r_[tracks["frame"].to_numpy(), weak["frame"].to_numpy()], kind="stable")
    out = {}
    for c in list(tracks.columns):
        out[c] = np.concatenate([tracks[c].to_numpy(), weak[c].to_numpy()])[order]
        del tracks[c]
    return pd.DataFrame(out, copy=False), len(take)


def _gather(parts, rows):
    """One table of the rows ``rows`` (a mask over the parts' kept rows, in order) of ``parts``.

    As ``pd.concat`` of the kept rows (without ``near_label``) then ``[rows]``, the
    index counting the kept rows (as ``ignore_index``), but each column is allocated
    once at its final size and filled chunk by chunk, each chunk's table let go once
    copied (``parts`` is emptied): no full-size intermediate table.  Chunks whose
    columns or dtypes differ go through ``pd.concat``.
    """
    columns = [c for c in parts[0][0].columns if c != "near_label"]
    dtypes = [parts[0][0][c].dtype for c in columns]
    same = all(isinstance(d, np.dtype) for d in dtypes) and all(
        [c for c in f.columns if c != "near_label"] == columns and
        all(f[c].dtype == d for c, d in zip(columns, dtypes)) for f, _ in parts)
    if not same:
        merged = pd.concat([f[keep] for f, keep in parts], ignore_index=True)
        parts.clear()
        return merged.drop(columns="near_label", errors="ignore")[rows]
    out = {c: np.empty(int(rows.sum()), d) for c, d in zip(columns, dtypes)}
    at = done = 0
    for i, (f, keep) in enumerate(parts):
        parts[i] = None
        take = keep.copy()
        k = int(keep.sum())
        take[keep] = rows[done:done + k]
        done += k
        m = int(take.sum())
        for c in columns:
            out[c][at:at + m] = f[c].to_numpy()[take]
        at += m
        del f, take
        if i % 32 == 31:
            _release_free_memory()  # the chunks copied so far, while the columns fill
    parts.clear()
    return pd.DataFrame(out, index=pd.Index(np.flatnonzero(rows)), copy=False)


def _seen_direction(video, acq):
    """The acquisition with the flow direction the frames show when none was given.

    A video whose acquisition (argument, sidecar or manifest) does not say
    ``flow_direction`` is looked at (:func:`ptv.detect._direction.flow_direction`):
    when things clearly move towards -x, or along the image's columns (a channel
    filmed upright), it is analysed mirrored or transposed, as with that
    ``flow_direction``, and a note says so. Undecided (nothing moving, beads
    diffusing): "+x", the default, as before.
    """
    import dataclasses

    from ptv.detect._direction import flow_direction

    if acq.sources.get("flow_direction", "default") != "default":
        return acq, None
    seen = flow_direction(video)
    if seen.direction in (None, "+x"):
        return acq, None
    sources = {**acq.sources, "flow_direction": "video"}
    label, how = {"-x": ("right to left", "mirrored"),
                  "+y": ("a channel running down the image, flow towards the bottom", "transposed"),
                  "-y": ("a channel running down the image, flow towards the top", "transposed and mirrored"),
                  }[seen.direction]
    way, other = (seen.n_minus, seen.n_plus) if seen.direction[0] == "-" else (seen.n_plus, seen.n_minus)
    note = (f"flow_direction {seen.direction} ({label}) seen in the video ({way} of {seen.n_pairs} frame pairs "
            f"shift that way, {other} the other): analysed {how}; set flow_direction in the sidecar to override")
    return dataclasses.replace(acq, flow_direction=seen.direction, sources=sources), note


def _given_walls(walls, acq, frame_shape):
    """The user's walls (argument, else the acquisition's walls_px) checked, in the
    pipeline's columns (mirrored for flow towards -x; for a channel running down the
    image, ``[left, right]`` columns at row 0 of the video as stored), or None."""
    from ptv.detect import user_walls

    given = walls if walls is not None else acq.walls_px
    if given is None:
        return None
    shape = tuple(frame_shape)
    if acq.flow_direction in ("+y", "-y"):
        shape = shape[1::-1]  # the transposed frame: columns at row 0 are its rows at column 0
    out = user_walls(given, shape, um_per_px=acq.um_per_px, channel_width_um=acq.channel_width_um)
    return out.mirrored(shape[1]) if acq.flow_direction in ("-x", "-y") else out


