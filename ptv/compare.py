"""Experiment beside simulation: the boundary-integral scene a video shows, simulated.

:func:`compare` takes what ``ptv analyze`` measured (an :class:`~ptv.pipeline.Analysis`
or its output directory), builds the :mod:`ptv.bim` scene it shows (model only what
the scene requires: the channel when walls were seen, one cell or two), solves it with
free cells, scales the imposed flow so that the simulated cell speed equals the
measured v_RBC (Stokes flow is linear in it), puts virtual tracers where the real ones
were, and runs the same analyses on both (:func:`ptv.analysis.orbit_periods`,
:func:`ptv.analysis.sigmoid_fits`, :func:`ptv.analysis.bin_flow`).

Coordinates: the simulation's frame is the measurement's co-moving frame.  For a pair,
the centre of the gap (on the axis, halfway between the trailing cell's nose and the
leading cell's rear surface) is x = 0, as ``x_gap_um``; for one cell, the cell's
centroid is x = 0, as ``x_rel_um``.  y is across the width (image rows), z through the
depth.  A video shows no z, and a detector sees tracers far out of focus; each measured
track gets the depth |z| at which the simulated field best matches its velocities
(``ptv/_compare_field.py``), bounded by its tracers' images where they show the focus,
with the range of depths allowed (``ptv/_compare_depth.py``): the field is compared
there, and passing tracers start there and are traced in 3D.  A compared sigmoid's
amplitude ratio is given over its track's depth range too (``ratio_range``), and
``sigmoid_goal["verdict"]`` judges the 10 % goal on the ratio and on that range.  A
pair's orbit tracers start in the central plane z = 0 (the paper's choice) unless
``three_d`` asks for the depth too; each orbit's simulated period is fitted over the
time its measured orbit was seen, from the same start (a loop need not be closed: its
period may change from turn to turn), the fit over ``orbit_turns`` given beside it, and
its ratio over seeds moved +-``_SEED_SHIFT_PX`` px along the axis (``ratio_range``: how
well the gap frame is located; at d = 6 um that moves a loop's period 6-9 %).  A train: the gap whose d_RBC the analysis gives is
simulated, with its own tracers' orbits.
"""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ptv._compare_pairs import _NEAR_CELL_UM, _axial_extents, _pair_frame, _pair_orbits, _passing_tracks, _reported_gap_cells
from ptv._compare_sigmoids import _sigmoids, sigmoid_depth_range
from ptv.errors import InputError

__all__ = ["CampaignComparison", "Comparison", "compare", "scene_from_analysis"]



@dataclasses.dataclass
class Comparison:
    """Experiment and simulation of one video side by side.

    Attributes
    ----------
    summary : dict
        What ``compare.json`` holds: ``scene``, ``experiment``, ``simulation``,
        ``difference`` and ``notes``.
    measured : DataFrame
        The measured co-moving tracks that seeded virtual tracers (``particle, t_s,
        x_um, y_um``: gap or cell frame, um).
    simulated : DataFrame
        The virtual tracers (``particle, t_s, x_um, y_um, z_um``), same frame, traced
        for the measured track's duration (``run == "track"``), for full orbits
        (``run == "orbit"``) and, for a pair, the passing tracks (``run == "passing"``).
    plane : DataFrame or None
        The simulated central-plane field on a grid (``x_um, y_um, vx_mm_s, vy_mm_s,
        in_cell``), co-moving, scaled to the measured v_RBC.
    flow_map : FlowMap or None
        The measured co-moving field, binned (:func:`ptv.analysis.bin_flow`).
    depths : DataFrame or None
        Per measured track (index ``particle``): its fitted depth ``depth_um`` (|z|, um)
        and ``rms_mm_s``, the velocity difference there (``ptv/_compare_field.py``).
    """

    summary: dict
    measured: pd.DataFrame
    simulated: pd.DataFrame
    plane: pd.DataFrame | None = None
    flow_map: object = None
    depths: pd.DataFrame | None = None

    def save(self, directory):
        """Write ``compare.json`` and ``figures/`` into ``directory`` (atomically); the Path."""
        from ptv._compare_figures import figures
        from ptv.io import atomic_directory

        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            _write_json(tmp / "compare.json", self.summary)
            self.simulated.to_parquet(tmp / "simulated_tracks.parquet", index=False)
            figures(self, tmp / "figures")
        return directory


@dataclasses.dataclass
class CampaignComparison:
    """:func:`compare` of a ``ptv batch`` output: one :class:`Comparison` per pair video.

    ``summary`` (as the campaign's compare.json) holds ``videos`` (per video: its
    output name, status, the experiment's and the simulation's d_RBC, v_RBC and period
    or the reason it was not compared) and ``period_law``: the measured and simulated
    (d_RBC, T) points, for T(d_RBC) measured beside simulated (the paper's Fig. 4).
    """

    summary: dict
    videos: dict

    def save(self, directory):
        """``compare.json``, ``figures/period_law.png`` and one folder per compared video."""
        from ptv._compare_figures import campaign_figure
        from ptv.io import atomic_directory

        directory = Path(directory)
        with atomic_directory(directory) as tmp:
            _write_json(tmp / "compare.json", self.summary)
            for name, comp in self.videos.items():
                comp.save(tmp / name)
            (tmp / "figures").mkdir()
            campaign_figure(self.summary, tmp / "figures" / "period_law.png")
        return directory


def _write_json(path, obj):
    """``obj`` as JSON (NaN refused, numpy values as Python's), as summary.json is written."""
    from ptv.pipeline import _jsonable

    with open(path, "w") as fh:
        json.dump(_jsonable(obj), fh, indent=2, allow_nan=False)
        fh.write("\n")


# --------------------------------------------------------------------------- loading
def _load(analysis_or_dir):
    """(summary, tracks, cells) of an Analysis or an analysis directory."""
    if hasattr(analysis_or_dir, "summary") and hasattr(analysis_or_dir, "tracks"):
        a = analysis_or_dir
        return dict(a.summary), a.tracks, a.cells
    d = Path(analysis_or_dir)
    need = [d / "summary.json", d / "tracks.parquet", d / "cells.parquet"]
    missing = [p.name for p in need if not p.is_file()]
    if missing:
        raise InputError(f"{d} is not an analysis directory of ptv analyze (missing {', '.join(missing)})")
    try:
        summary = json.loads(need[0].read_text())
        tracks = pd.read_parquet(need[1])
        cells = pd.read_parquet(need[2])
    except (OSError, ValueError) as exc:
        raise InputError(f"{d}: cannot read the analysis ({exc})") from None
    return summary, tracks, cells


def _acquisition_value(summary, key, default):
    acq = summary.get("acquisition") or {}
    value = acq.get(key, summary.get(key))
    return default if value is None else float(value)


# --------------------------------------------------------------------------- the scene
def _stretched(shape, scale):
    """``shape`` scaled by ``scale`` (3,) about its centroid (and remeshable)."""
    from ptv.bim import Shape

    c = shape.centroid()
    scale = np.asarray(scale, float)
    old = shape._remesh

    def make(s):
        return Shape(c + (s.vertices - c) * scale, s.triangles, c + (s.midpoints - c) * scale, name=s.name,
                     remesh=None if old is None else (lambda h: make(old(h))))

    return make(shape)


def _measured_outline(cells, um_per_px):
    """Per cell id: medians over its complete frames of the projected outline (um).

    ``length``: from the nose on the axis to the rearmost point of the outline (the
    tails of a croissant); ``width``: the outline's extent across the channel;
    ``axis``: the cell's thickness on the axis (nose to rear surface).
    """
    out = {}
    need = {"nose_x", "rear_x", "tail_x", "extent_y"}
    if not need <= set(cells.columns) or not len(cells):
        return out
    ok = np.ones(len(cells), bool)
    for col in need:
        ok &= np.isfinite(cells[col].to_numpy(float))
    for flag in ("partial", "merged"):
        if flag in cells:
            ok &= ~cells[flag].to_numpy(bool)
    for cid, g in cells[ok].groupby("cell"):
        out[int(cid)] = {"length": float(np.median(g["nose_x"] - g["tail_x"])) * um_per_px,
                         "width": float(np.median(g["extent_y"])) * um_per_px,
                         "axis": float(np.median(g["nose_x"] - g["rear_x"])) * um_per_px}
    return out


def _outline(shape):
    """The shape's projected length (axis nose to the outline's rear edge on the axis row, as
    the cell table's ``tail_x``), width and axis thickness (nose to rear surface) (um)."""
    rear, front = _axis_extent(shape)
    lo, hi = shape.extent()
    return {"length": float(front - _tail_on_axis_row(shape)), "width": float(hi[1] - lo[1]),
            "axis": float(front - rear)}


def _model_shape(kind, measured, notes):
    """The parametric shape of a class, scaled along the axis to the measured projected outline.

    The class's parametric shape (:func:`ptv.bim.croissant` or :func:`ptv.bim.slipper`)
    is stretched along the axis so that its projected length (nose on the axis to the
    outline's rear edge on the axis row, both sub-pixel outer edges in the cell table)
    is the measured one.  The width is not fitted: the cell table's ``extent_y`` counts
    the rows of the thresholded mask, which includes the rim's outer flank (on
    bim-flow synthetic video of a known mesh it is 1.8 um, 22 %, too wide,
    ``benchmarks/bench_closed_loop.py``), and a cell 1.8 um wider in a 12 um duct
    closes most of the gap beside it; the width's model/measured difference is
    reported (``width_residual_um``).  The depth is kept (a projection does not show
    it).  The axial thickness (nose to rear surface on the axis) is not fitted either:
    its residual is reported too.  Stretches outside 0.75-1.33 are refused (the
    detection, not the shape, is then in doubt) and the shape is used as it is.
    """
    from ptv import bim

    name = "slipper" if kind == "slipper" else "croissant"
    if kind not in ("croissant", "slipper"):
        notes.append(f"cell class {kind!r} unknown: modelled as a croissant")
    shape = bim.slipper() if name == "slipper" else bim.croissant()
    model = _outline(shape)
    fit = {"class": name, "model": model, "measured": measured, "stretch": [1.0, 1.0, 1.0]}
    if not measured:
        notes.append("no measured outline: the parametric shape as it is")
        return shape, fit
    sx = measured["length"] / model["length"]
    sy = 1.0  # the mask's width is biased (see above): not fitted
    if not (0.75 <= sx <= 1.33 and 0.75 <= sy <= 1.33):
        notes.append(f"measured outline ({measured['length']:.2f} x {measured['width']:.2f} um) is far from "
                     f"the {name} model's ({model['length']:.2f} x {model['width']:.2f} um): shape not scaled")
        return shape, fit
    shape = _stretched(shape, (sx, sy, 1.0))
    fitted = _outline(shape)
    fit.update(stretch=[float(sx), float(sy), 1.0], fitted=fitted,
               axis_residual_um=float(fitted["axis"] - measured["axis"]),
               width_residual_um=float(fitted["width"] - measured["width"]))
    return shape, fit


def scene_from_analysis(summary, cells, *, notes=None):
    """The :class:`ptv.bim.Scene` (at a mean flow of 1 mm/s) that an analysis shows.

    Returns ``(scene, info, gap_centre_x)``: ``info`` (for compare.json) says what was
    modelled and how the shapes were fitted; the scene's coordinates are the
    co-moving frame of the measurement (gap centre or the single cell's centroid at
    x = 0).
    """
    from ptv import bim

    notes = [] if notes is None else notes
    um = summary.get("um_per_px")
    if um is None or not (isinstance(um, (int, float)) and um > 0):
        raise InputError("the analysis has no pixel size (um_per_px): cannot build its scene")
    cell_list = summary.get("cells") or []
    if not cell_list:
        raise InputError("the analysis found no cells: there is nothing to simulate")
    # at most the pair the analysis measured: the two cells of the gap, else the first
    if len(cell_list) > 2:
        gap = _reported_gap_cells(summary)
        if gap is not None and summary.get("d_rbc_um") is not None:
            # a train: the gap whose d_RBC (and orbits, period) summary.json gives, not the
            # first two cells by id (which need not be neighbours, nor that gap's pair)
            by_id = {int(c["cell"]): c for c in cell_list}
            cell_list = [by_id[i] for i in gap if i in by_id] + [c for c in cell_list if int(c["cell"]) not in gap]
            notes.append(f"{len(summary['cells'])} cells in a train: the pair of the gap whose d_RBC the analysis "
                         f"gives (cells {gap[0]} and {gap[1]}) is simulated; the train's other gaps are not")
        else:
            notes.append(f"{len(cell_list)} cells: the first pair is simulated")
    cell_list = cell_list[:2] if summary.get("d_rbc_um") is not None else cell_list[:1]
    outlines = _measured_outline(cells, um)
    shapes, fits = [], []
    for c in cell_list:
        shape, fit = _model_shape(c.get("shape"), outlines.get(int(c["cell"])), notes)
        fit["cell"] = int(c["cell"])
        shapes.append(shape)
        fits.append(fit)
    # the channel: from the walls and the acquisition's depth; none seen, none modelled
    walls = summary.get("walls_px")
    found = isinstance(walls, dict) and walls.get("top") is not None and walls.get("bottom") is not None
    if isinstance(walls, dict):
        no_walls = not found
    else:  # an analysis written before summary.json had walls_px: its notes say
        no_walls = any("no channel walls" in str(n) for n in summary.get("notes", []))
    depth = _acquisition_value(summary, "channel_depth_um", 10.0)
    width = _acquisition_value(summary, "channel_width_um", 12.0)
    if found:
        tilt = float(walls.get("tilt") or 0.0)
        width = abs(float(walls["bottom"]) - float(walls["top"])) * um / math.sqrt(1.0 + tilt**2)
    channel = None if no_walls else bim.Channel.rectangular(width_um=width, depth_um=depth)
    if no_walls:
        notes.append("no channel walls in the video: unbounded flow")
    if len(shapes) == 2:
        d = float(summary["d_rbc_um"])
        # trailing cell's nose and leading cell's rear surface at -d/2 and +d/2 on the axis;
        # the analysis lists cells by id, so order them by position in the cell table
        order = _upstream_first(cells, [f["cell"] for f in fits])
        shapes = [shapes[i] for i in order]
        fits = [fits[i] for i in order]
        # on the curved elements, the surface the solver integrates over (the vertices' flat
        # triangles put ptv.bim's croissant's rear surface 0.094 um behind it: the simulated
        # gap was 0.09 um wider than d_RBC and its centre 0.045 um downstream of x = 0)
        _, front_t = _axis_extent(shapes[0])
        rear_l, _ = _axis_extent(shapes[1])
        lead = fits[1].get("measured") or {}
        short = bool(lead) and lead["length"] < 0.5 * fits[1]["model"]["axis"]
        if _rear_at_outline(cells, fits[1]["cell"]) and short:
            # an outline shorter than half the cell's own thickness on the axis is not its
            # projection (e.g. only its in-focus section is seen): the edge measured
            # cannot be the projection's rear edge, which lies behind the rear surface
            fits[1]["gap_ends_at"] = "rear surface (outline implausibly short)"
            notes.append(f"the leading cell's measured outline is {lead['length']:.2f} um long on the axis, less "
                         f"than half its model's thickness there ({fits[1]['model']['axis']:.2f} um): not its "
                         "projection, so the measured d_RBC is taken to end at its rear surface; the gap, and "
                         "with it the simulated period, is uncertain")
        elif _rear_at_outline(cells, fits[1]["cell"]):
            # the analysis found no dimple in the leading cell: its d_RBC ends at the
            # outline's rear edge on the axis row, not at the rear surface on the axis
            rear_l = _tail_on_axis_row(shapes[1])
            fits[1]["gap_ends_at"] = "outline"
            notes.append("the measured d_RBC ends at the leading cell's outline (no dimple seen): the simulated "
                         "leading cell's projected rear edge on the axis row is placed there")
        cells_bim = [bim.Cell(shapes[0], position_um=(-0.5 * d - front_t, 0, 0)),
                     bim.Cell(shapes[1], position_um=(0.5 * d - rear_l, 0, 0))]
    else:
        c = shapes[0].centroid()
        cells_bim = [bim.Cell(shapes[0], position_um=(-c[0], -c[1], -c[2]))]
    scene = bim.Scene(cells_bim, channel=channel, mean_velocity_mm_s=1.0,
                      viscosity_mpa_s=_acquisition_value(summary, "viscosity_mpa_s", 1.2))
    info = {"n_cells": len(cells_bim), "cells": fits, "d_rbc_um": summary.get("d_rbc_um") if len(shapes) == 2 else None,
            "channel": None if channel is None else {"width_um": width, "depth_um": depth,
                                                     "width_from": "walls" if found else "acquisition"},
            "frame": "gap centre at x = 0" if len(shapes) == 2 else "cell centroid at x = 0"}
    return scene, info


def _rear_at_outline(cells, cid):
    """True if the cell table's rear surface of cell ``cid`` is its outline's rear edge (no dimple found)."""
    if not {"rear_x", "tail_x", "cell"} <= set(cells.columns):
        return False
    g = cells[cells["cell"] == cid]
    dr = (g["rear_x"] - g["tail_x"]).to_numpy(float)
    dr = dr[np.isfinite(dr)]
    return bool(len(dr) and np.median(np.abs(dr)) < 1e-6)


def _tail_on_axis_row(shape):
    """Rear-most x (um) of the shape's projection along z on the row y = 0 (its curved elements)."""
    from ptv.synth._mesh_cells import curved_tail_on_row

    x = curved_tail_on_row(shape, 0.0)
    return x if np.isfinite(x) else float(shape.extent()[0][0])


def _axis_extent(shape):
    """(rear, front) x (um) where the axis y = z = 0 crosses the shape's curved elements (the
    surface the solver integrates over; ``Shape.axis_extent`` intersects the flat triangles of
    the vertices, ptv.synth's video truth the curved elements: :mod:`ptv.synth._mesh_cells`)."""
    from ptv.synth._mesh_cells import curved_axis_extent

    return curved_axis_extent(shape, 0.0, 0.0)


def _upstream_first(cells, ids):
    """Indices into ``ids`` ordered upstream (trailing) first, by mean x over shared frames."""
    if len(ids) < 2 or not len(cells):
        return list(range(len(ids)))
    means = []
    shared = set(cells.loc[cells["cell"] == ids[0], "frame"]) & set(cells.loc[cells["cell"] == ids[1], "frame"])
    for cid in ids:
        g = cells[(cells["cell"] == cid) & cells["frame"].isin(shared)] if shared else cells[cells["cell"] == cid]
        means.append(float(g["x"].mean()))
    return list(np.argsort(means))


# --------------------------------------------------------------------------- seeds and traces
def _measured_seeds(summary, tracks, *, max_seeds):
    """Measured co-moving tracks to seed from: (table particle, t_s, x_um, y_um; kind)."""
    if summary.get("d_rbc_um") is not None and "x_gap_um" in tracks:
        ids = [o["particle"] for o in summary.get("orbits") or []]
        if not ids:
            return None, "pair"
        g = tracks[tracks["particle"].isin(ids)].dropna(subset=["x_gap_um"])
        g = pd.DataFrame({"particle": g["particle"], "t_s": g["t_s"], "x": g["x_gap_um"], "y": g["y_gap_um"]})
        kind = "pair"
    elif "x_rel_um" in tracks:
        g = tracks.dropna(subset=["x_rel_um", "vx_rel_mm_s"])
        if not len(g):
            return None, "single"
        # the longest co-moving tracks among those that come near the cell (within
        # _NEAR_CELL_UM of its centroid along the axis): the tracers that pass it or turn
        # in front of it (a long track far from the cell fits no sigmoid, only noise)
        near = g.groupby("particle")["x_rel_um"].agg(lambda x: float(np.min(np.abs(x))))
        n = g.groupby("particle")["t_s"].agg(lambda t: t.max() - t.min())
        close = near.index[near <= _NEAR_CELL_UM]
        ids = list(n.loc[close if len(close) else n.index].sort_values(ascending=False).index[:max_seeds])
        g = g[g["particle"].isin(ids)]
        g = pd.DataFrame({"particle": g["particle"], "t_s": g["t_s"], "x": g["x_rel_um"], "y": g["y_rel_um"]})
        kind = "single"
    else:
        return None, "none"
    g = g[["particle", "t_s", "x", "y"]].sort_values(["particle", "t_s"])
    # the first max_seeds in the order chosen above (a pair: the analysis' own orbits
    # before those its period set aside), not the lowest ids
    present = set(g["particle"])
    keep = [i for i in ids if i in present][:max_seeds]
    return g[g["particle"].isin(keep)].rename(columns={"x": "x_um", "y": "y_um"}), kind


def _orbit_windows(orbits):
    """The time (s) each measured orbit was seen (particle -> fraction_observed x period)."""
    out = {}
    for o in orbits:
        f, T = o.get("fraction_observed"), o.get("period_s")
        if f is not None and T is not None and np.isfinite(f) and np.isfinite(T) and f > 0 and T > 0:
            out[o["particle"]] = float(f) * float(T)
    return out


def _windowed_periods(orbit_run, windows, full, orbit_periods, full_window_s=None):
    """Each virtual orbit's period over its measured orbit's window (``windows``).

    A loop of a pair's vortex need not be closed: in the pair at d = 6 um of
    ``benchmarks/bench_closed_loop.py`` a tracer on the central plane drifts outwards
    from loop to loop, its turn taking 37.1, 38.4, 40.1, 42.2 ms one after the other (the
    video's flow, traced finely: the same in the video's ground truth), and a fit over
    two turns gave 39.9 ms where the 1.36 turns the video shows give 37.1.  The measured
    period is that of the turns seen, so the simulated one is fitted over the same time
    from the same start.  Seeds without a window, or whose windowed fit fails, keep
    ``full``'s (the fit over ``orbit_turns``, ``full_window_s``; None: the whole run).
    Returns a frame indexed by particle:
    ``period_s, window_s``.
    """
    rows = []
    for pid, g in orbit_run.groupby("particle", sort=False):
        w = windows.get(pid)
        fit = None
        if w is not None:
            part = g[g["t_s"] <= w * (1 + 1e-9)]
            res = orbit_periods(part, x="x_um", y="y_um", t="t_s", id="particle")
            if len(res) and bool(res["success"].iloc[0]):
                fit = (float(res["period_s"].iloc[0]), w)
        if fit is None and pid in full.index:
            fit = (float(full.at[pid, "period_s"]),
                   float(g["t_s"].max()) if full_window_s is None else float(full_window_s))
        if fit is not None:
            rows.append({"particle": pid, "period_s": fit[0], "window_s": fit[1]})
    return pd.DataFrame(rows, columns=["particle", "period_s", "window_s"]).set_index("particle")


# How well a pair's gap frame is located along the axis (px): its x = 0 comes from the
# cells' edges on the axis (sub-pixel, but in a low-contrast look biased).  On the bim-flow
# pair at d = 6 um of benchmarks/bench_closed_loop.py the measured gap frame lies 0.116 um
# (0.51 px) behind the true one on all four orbits (median of x_gap - true, sd 0.013 um),
# and a seed moved 0.1 um along the axis changes those loops' periods by 6-9 % (orbits 39,
# 41) and 2-3 % (10, 25): the seed's loop is that sensitive.
_SEED_SHIFT_PX = 0.5


def _seed_shift_periods(trace, seeds, particles, shift_um, windows, orbit_periods):
    """Each seed's windowed simulated period with the seed moved by -+``shift_um`` along the axis.

    ``trace(points)`` traces the (m, 3) points over the orbit run (as ``_trace``);
    returns particle -> [period (s) of the seed at x - shift, ... at x + shift] (those that
    fit; a particle without any is left out).
    """
    if not (shift_um > 0) or not len(seeds):
        return {}
    pts = np.vstack([seeds - [shift_um, 0.0, 0.0], seeds + [shift_um, 0.0, 0.0]])
    tr = trace(pts)
    n = len(seeds)
    k = tr["seed"].to_numpy()
    tr = tr.assign(particle=k)  # one id per shifted seed
    w = {i: windows.get(particles[i % n]) for i in range(2 * n)}
    w = {i: v for i, v in w.items() if v is not None}
    full = pd.DataFrame(columns=["period_s"])
    got = _windowed_periods(tr, w, full, orbit_periods)
    out = {}
    for i, r in got.iterrows():
        out.setdefault(particles[int(i) % n], []).append(float(r.period_s))
    return out


def _trace(sol, seeds, durations, scale, *, three_d, n_samples=120, table=None):
    """Trace seeds (m, 3) for their durations (s, at the measured speed), scaled flow.

    The solution is at a mean flow of 1 mm/s; at ``scale`` times that flow a tracer
    covers in time t what it covers in ``scale * t`` at the unit flow, so the seeds are
    traced (all in one integration) for ``scale`` times the longest duration, times
    are divided by ``scale``, and each tracer is cut at its own duration.
    """
    durations = np.maximum(np.asarray(durations, float), 1e-4)
    tr = sol.trace(seeds, duration_s=float(durations.max()) * scale, frame="comoving", cell=0,
                   n_samples=n_samples, zero_out_of_plane=None if three_d else "z",
                   table=None if three_d else table)
    tr["t_s"] = tr["t_s"] / scale
    keep = tr["t_s"].to_numpy() <= durations[tr["seed"].to_numpy()] * (1 + 1e-9) + 1.0 / n_samples * durations.max()
    return tr[keep].reset_index(drop=True)


# --------------------------------------------------------------------------- compare
def compare(analysis_or_dir, *, element_size_um=None, max_seeds=12, orbit_turns=2.0, three_d=False):
    """Simulate the scene an analysis shows and set the two side by side.

    Parameters
    ----------
    analysis_or_dir : Analysis or path
        What :func:`ptv.analyze_video` returned, or the directory ``ptv analyze`` wrote.
    element_size_um : float, optional
        Boundary-element size (um); None: the solver's default (about 1 % accuracy).
    max_seeds : int
        At most this many measured tracks seed virtual tracers.
    orbit_turns : float
        Full-orbit runs last this many measured (or simulated) periods.
    three_d : bool
        Trace a pair's orbit tracers in 3D (z free) instead of in the central plane.
        Passing tracers (a single cell's, a pair's) always start at their measured
        track's fitted depth (``ptv/_compare_field.py``) and are traced in 3D.

    Returns
    -------
    Comparison
    """
    from ptv import bim
    from ptv._compare_field import depth_range, field_difference, track_depths
    from ptv.analysis import bin_flow, orbit_periods

    if not hasattr(analysis_or_dir, "summary") and (Path(analysis_or_dir) / "campaign.parquet").is_file():
        return _compare_campaign(Path(analysis_or_dir), element_size_um=element_size_um, max_seeds=max_seeds,
                                 orbit_turns=orbit_turns, three_d=three_d)
    summary, tracks, cells = _load(analysis_or_dir)
    notes = []
    scene, info = scene_from_analysis(summary, cells, notes=notes)
    v_rbc = summary.get("v_rbc_mm_s")
    if v_rbc is None or not math.isfinite(v_rbc) or v_rbc <= 0:
        raise InputError("the analysis has no cell speed v_RBC: cannot scale the simulated flow")
    sol = bim.solve(scene, element_size_um=element_size_um)
    U = np.asarray(sol.cell_velocity_mm_s, float)
    u_cell = float(U[0, 0])  # the reference cell of the co-moving frame (trailing of a pair)
    if not math.isfinite(u_cell) or u_cell <= 0:
        raise InputError("the simulated cell does not move downstream: cannot scale the flow")
    scale = v_rbc / u_cell  # mean flow (mm/s) that gives the measured cell speed
    simulation = {"cell_velocity_mm_s": (U * scale).tolist(), "mean_velocity_mm_s": scale,
                  "d_rbc_um": info["d_rbc_um"], "element_size_um": element_size_um,
                  "n_unknowns": int(sol.info["unknowns"]), "solve_time_s": float(sol.info["time_total_s"])}
    if len(U) == 2:
        rel = abs(U[1, 0] - U[0, 0]) / abs(U[0, 0])
        simulation["speed_difference_rel"] = float(rel)
        if rel > 0.01:
            notes.append(f"the simulated cells move at speeds {100 * rel:.1f} % apart: the frozen pair "
                         "would not keep its gap")

    if summary.get("d_rbc_um") is not None and {"x_gap_um", "pair"} <= set(tracks.columns):
        summary = dict(summary, orbits=_pair_orbits(summary, tracks))
    measured, kind = _measured_seeds(summary, tracks, max_seeds=max_seeds)
    # the measured tracks' depths (the video shows no z): fitted to the simulated field
    xcol, ycol = "x_rel_um", "y_rel_um"
    if kind == "pair" and "x_gap_um" in tracks:
        tracks = _pair_frame(tracks, scene, info)
        xcol, ycol = "x_pair_um", "y_pair_um"
    vel = tracks.dropna(subset=[xcol, ycol, "vx_rel_mm_s", "vy_rel_mm_s"]) if xcol in tracks else tracks.iloc[:0]
    depth_info = {}
    depths = track_depths(sol, U[0], scale, vel, xcol, ycol, depth_range(scene), tracks=tracks, info=depth_info)
    # the central plane on a grid: the streamline figure, and a table the plane traces
    # interpolate in (one evaluation per grid point instead of one per tracer and step)
    plane, table = _central_plane(sol, scene, measured if measured is not None else pd.DataFrame(columns=["x_um"]),
                                  element_size_um)
    plane[["vx_mm_s", "vy_mm_s", "vz_mm_s"]] *= scale
    experiment = {"v_rbc_mm_s": v_rbc, "d_rbc_um": summary.get("d_rbc_um"),
                  "period_s": summary.get("period_s"), "period_stderr_s": summary.get("period_stderr_s")}
    sim_tracks = pd.DataFrame(columns=["particle", "run", "t_s", "x_um", "y_um", "z_um"])
    difference = {}
    if measured is None or not len(measured):
        notes.append("no measured tracks to seed virtual tracers from")
        measured = pd.DataFrame(columns=["particle", "t_s", "x_um", "y_um"])
    else:
        first = measured.groupby("particle", sort=False).first()
        span = measured.groupby("particle", sort=False)["t_s"].agg(lambda t: float(t.max() - t.min()))
        seeds = np.column_stack([first["x_um"], first["y_um"], np.zeros(len(first))])
        track_3d = three_d
        if kind == "single":
            # a passing tracer's velocity history depends on its depth: it starts at its
            # track's fitted depth and is traced in 3D (the central plane would give it
            # the mid-plane's faster flow)
            seeds[:, 2] = depths["depth_um"].reindex(first.index).fillna(0.0).to_numpy()
            track_3d = True
            notes.append("single cell: virtual tracers start at their measured track's fitted depth and are "
                         "traced in 3D")
        elif three_d:
            notes.append("virtual tracers traced in 3D from the central plane (z = 0 at the start)")
        def trace_3d(pts, spans, n):
            return _trace(sol, pts, spans, scale, three_d=True, n_samples=n)

        runs = []
        # sampled at the measured frame interval: the velocities of both come from one estimator
        fps = summary.get("fps") or _acquisition_value(summary, "fps", 0.0)
        n_track = int(round(float(span.max()) * fps)) + 1 if fps > 0 else 120
        tr = _trace(sol, seeds, span.to_numpy(), scale, three_d=track_3d, n_samples=max(n_track, 8), table=table)
        tr["run"] = "track"
        runs.append(tr)
        if kind == "pair":
            T_meas = summary.get("period_s") or float(2 * span.max())
            windows = _orbit_windows(summary.get("orbits") or [])
            longest = max([orbit_turns * T_meas, *windows.values()])
            tr = _trace(sol, seeds, np.full(len(seeds), longest), scale, three_d=three_d,
                        n_samples=max(240, int(np.ceil(240 * longest / (orbit_turns * T_meas)))), table=table)
            tr["run"] = "orbit"
            runs.append(tr)
        sim = pd.concat(runs, ignore_index=True)
        sim["particle"] = np.asarray(first.index)[sim["seed"].to_numpy()]
        sim_tracks = sim.drop(columns="seed")[["particle", "run", "t_s", "x_um", "y_um", "z_um"]]
        t_rel = measured.groupby("particle")["t_s"].transform("min")
        measured = measured.assign(t_s=measured["t_s"] - t_rel)
        if kind == "pair":
            meas_orbits = pd.DataFrame(summary.get("orbits") or []).set_index("particle")
            orbit_run = sim_tracks[sim_tracks["run"] == "orbit"]
            turns_s = orbit_turns * T_meas
            full = orbit_periods(orbit_run[orbit_run["t_s"] <= turns_s * (1 + 1e-9)],
                                 x="x_um", y="y_um", t="t_s", id="particle")
            full = full[full["success"]].set_index("particle")
            ok = _windowed_periods(orbit_run, windows, full, orbit_periods, full_window_s=turns_s)
            shift_um = _SEED_SHIFT_PX * float(summary["um_per_px"])
            spread = _seed_shift_periods(
                lambda pts: _trace(sol, pts, np.full(len(pts), longest), scale, three_d=three_d,
                                   n_samples=max(240, int(np.ceil(240 * longest / (orbit_turns * T_meas)))),
                                   table=table),
                seeds, np.asarray(first.index), shift_um, windows, orbit_periods)
            per_seed = []
            rejected = meas_orbits["rejected"] if "rejected" in meas_orbits else pd.Series(None, meas_orbits.index)
            for pid, row in meas_orbits.iterrows():
                t_sim = float(ok.at[pid, "period_s"]) if pid in ok.index else None
                why = rejected.get(pid)
                per_seed.append({"particle": pid, "period_measured_s": float(row["period_s"]),
                                 "fraction_observed": float(row["fraction_observed"]),
                                 "period_simulated_s": t_sim,
                                 "period_simulated_turns_s": float(full.at[pid, "period_s"]) if pid in full.index
                                 else None,
                                 "ratio": None if t_sim is None else float(row["period_s"]) / t_sim,
                                 "rejected_by_analysis": why if isinstance(why, str) else None})
                lo_hi = spread.get(pid)
                if lo_hi is not None and t_sim is not None:
                    # the measured period over the simulated ones of seeds shifted by the gap
                    # frame's uncertainty along the axis (shorter period: larger ratio)
                    per_seed[-1].update(period_simulated_range_s=[min(lo_hi + [t_sim]), max(lo_hi + [t_sim])],
                                        ratio_range=[float(row["period_s"]) / max(lo_hi + [t_sim]),
                                                     float(row["period_s"]) / min(lo_hi + [t_sim])],
                                        seed_shift_um=shift_um)
            wide = [p for p in per_seed if p.get("ratio_range") and p["ratio"] is not None
                    and p["ratio_range"][1] - p["ratio_range"][0] > 0.05]
            if wide:
                notes.append(
                    f"the simulated periods of orbit(s) {', '.join(str(p['particle']) for p in wide)} change with "
                    f"the seed's position along the axis: seeds moved by +-{shift_um:.2f} um ({_SEED_SHIFT_PX:g} px, "
                    "how well the gap frame is located: the cells' edges) give ratios "
                    + ", ".join(f"{p['ratio_range'][0]:.3f}-{p['ratio_range'][1]:.3f}" for p in wide[:4])
                    + " (ratio_range): their ratio is that uncertain however right the simulated flow is")
            drift = [p for p in per_seed if p["period_simulated_s"] and p["period_simulated_turns_s"]
                     and abs(p["period_simulated_turns_s"] / p["period_simulated_s"] - 1) > 0.02]
            if drift:
                notes.append(
                    f"the simulated loops of {', '.join(str(p['particle']) for p in drift)} are not closed (a tracer "
                    "on them drifts to another loop, its period changing from turn to turn: "
                    + ", ".join(f"{1e3 * p['period_simulated_s']:.3g} ms over the measured window against "
                                f"{1e3 * p['period_simulated_turns_s']:.3g} ms over {orbit_turns:g} turns"
                                for p in drift[:3])
                    + "); each orbit's ratio compares the measured and simulated periods over the measured "
                    "track's own window")
            simulation["orbits"] = [{"particle": p, "period_s": float(r.period_s),
                                     "window_s": float(r.window_s)} for p, r in ok.iterrows()]
            kept = ok[~ok.index.isin([p["particle"] for p in per_seed if p["rejected_by_analysis"]])]
            simulation["period_s"] = float(np.median(kept["period_s"])) if len(kept) else None
            difference["period_ratio"] = per_seed
            ratios = [p["ratio"] for p in per_seed if p["ratio"] is not None and not p["rejected_by_analysis"]]
            difference["period_ratio_median"] = float(np.median(ratios)) if ratios else None
            every = [p["ratio"] for p in per_seed if p["ratio"] is not None]
            if len(every) > len(ratios):
                difference["period_ratio_median_with_rejected"] = float(np.median(every))
                notes.append(f"{len(every) - len(ratios)} orbit(s) that the analysis' period set aside as outliers "
                             "against the pair's other loops are compared too (rejected_by_analysis): in a Stokes "
                             "flow each loop has its own period, which the simulation gives per seed")
            if simulation["period_s"] and experiment["period_s"]:
                difference["summary_period_ratio"] = experiment["period_s"] / simulation["period_s"]
            # the orbits are traced in the central plane (the paper's choice): say if the
            # orbit tracks' own velocities put them clearly elsewhere (the flow is even in
            # z, so a mid-plane track's depth is found only within about 1 um)
            dz = depths["depth_um"].reindex(first.index).dropna()
            difference["orbit_track_depth_um_median"] = float(dz.median()) if len(dz) else None
            if len(dz) and float(dz.median()) > 1.5:
                notes.append(f"the orbit tracks' fitted depths (median |z| {dz.median():.1f} um) are off the "
                             "central plane, where the virtual orbits are traced: their periods may differ")
            # the passing tracers of a pair: near a cell, not on an orbit, from their fitted depth in 3D
            passing = _passing_tracks(tracks, scene, exclude=set(first.index), max_seeds=max_seeds)
            if len(passing):
                pf = passing.groupby("particle", sort=False).first()
                pspan = passing.groupby("particle", sort=False)["t_s"].agg(lambda t: float(t.max() - t.min()))
                pseeds = np.column_stack([pf["x_pair_um"], pf["y_pair_um"],
                                          depths["depth_um"].reindex(pf.index).fillna(0.0).to_numpy()])
                n_pass = int(round(float(pspan.max()) * fps)) + 1 if fps > 0 else 120
                tr = _trace(sol, pseeds, pspan.to_numpy(), scale, three_d=True, n_samples=max(n_pass, 8))
                tr["run"] = "passing"
                tr["particle"] = np.asarray(pf.index)[tr["seed"].to_numpy()]
                sim_tracks = pd.concat([sim_tracks, tr.drop(columns="seed")[list(sim_tracks.columns)]],
                                       ignore_index=True)
            _sigmoids(sim_tracks[sim_tracks["run"] == "passing"], tracks, list(passing["particle"].unique()),
                      experiment, simulation, difference, notes, fps=fps, extents=_axial_extents(scene),
                      x="x_pair_um")
            if len(passing):
                sigmoid_depth_range(trace_3d, {p: (float(pf.at[p, "x_pair_um"]), float(pf.at[p, "y_pair_um"]),
                                                   float(pspan[p])) for p in pf.index},
                                    depths, difference, notes, fps=fps)
        else:
            _sigmoids(sim_tracks[sim_tracks["run"] == "track"], tracks, list(first.index),
                      experiment, simulation, difference, notes, fps=fps, extents=_axial_extents(scene),
                      x="x_rel_um")
            sigmoid_depth_range(trace_3d, {p: (float(first.at[p, "x_um"]), float(first.at[p, "y_um"]),
                                               float(span[p])) for p in first.index},
                                depths, difference, notes, fps=fps)

    # the co-moving field, measured (binned) against simulated, where both have data
    diff_field, flow = field_difference(sol, scene, U[0], scale, v_rbc, vel, xcol, ycol, depths, bin_flow)
    difference.update(diff_field)
    img = depth_info.get("image") or {}
    if img.get("used"):
        notes.append(f"track depths bounded by the tracers' images too: their peak falls with the depth (calibrated "
                     f"on {img['n_tracks']} tracks whose velocities fix it; z^2 to {img['w_sd_um2']:.2f} um^2), read "
                     "as even in z, i.e. with the focal plane at the mid-plane (one off it would make the peak "
                     "ambiguous and widen the calibration's scatter)")
    if "track_depth_um" in difference:
        dep = difference["track_depth_um"]
        dep["image"] = depth_info.get("image")
        if len(depths) and "depth_lo_um" in depths:
            dep["range_um_median"] = float(np.median(depths["depth_hi_um"] - depths["depth_lo_um"]))
            dep["how"] += ("; with the tracers' images (their peak against the depth, calibrated on the video's own "
                           "tracks) when they show one; depth_lo/hi: the range allowed (ptv/_compare_depth.py)")

    source = _video_source(summary)
    if source is not None:
        experiment["source"] = source
        if source["flow"] == "kinematic":
            notes.insert(0, "the video is synthetic and its flow kinematic (ptv.synth's stand-in, not a Stokes "
                            "flow): the differences measure how far that stand-in is from the Stokes flow of the "
                            "scene, not an error of the measurement or of the simulation")
    summary_out = {"scene": info, "experiment": experiment, "simulation": simulation, "difference": difference,
                   "notes": notes, "analysis": {"video": summary.get("video"), "n_frames": summary.get("n_frames")}}
    return Comparison(summary=summary_out, measured=measured, simulated=sim_tracks, plane=plane, flow_map=flow,
                      depths=depths)


def _video_source(summary):
    """What made the analysed video, from its sidecar's ``[synthetic]`` table: None for a
    recording (or a video no longer where the analysis read it), else ``{"synthetic": True,
    "flow": "kinematic" | "ptv.bim" | "other", "description": ...}``."""
    from ptv.errors import MetadataError
    from ptv.io import read_sidecar

    video = summary.get("video")
    if not video:
        return None
    try:
        syn = read_sidecar(video).get("synthetic")
    except (MetadataError, OSError):
        return None
    if not isinstance(syn, dict):
        return None
    flow = syn.get("flow")
    text = str(flow.get("kind", "") if isinstance(flow, dict) else (flow or ""))
    kind = "ptv.bim" if "ptv.bim" in text else "kinematic" if ("kinematic" in text.lower() or not flow) else "other"
    return {"synthetic": True, "flow": kind, "description": text or "ptv.synth's kinematic flow (default)"}


def _compare_campaign(folder, **options):
    """Each ok pair video of a ``ptv batch`` output, compared; the campaign's T(d_RBC) points."""
    try:
        table = pd.read_parquet(folder / "campaign.parquet")
    except (OSError, ValueError) as exc:
        raise InputError(f"{folder}: cannot read campaign.parquet ({exc})") from None
    if "output" not in table or "status" not in table:
        raise InputError(f"{folder}/campaign.parquet is not a ptv batch table (no output/status columns)")
    videos, rows = {}, []
    for r in table.itertuples(index=False):
        row = {"video": getattr(r, "video", None), "output": r.output}
        if r.status != "ok" or not isinstance(r.output, str):
            rows.append(dict(row, compared=False, reason=f"video {r.status}"))
            continue
        if (getattr(r, "n_cells", 0) or 0) < 1:
            rows.append(dict(row, compared=False, reason="no cells"))
            continue
        try:
            comp = compare(folder / r.output, **options)
        except InputError as exc:
            rows.append(dict(row, compared=False, reason=str(exc)))
            continue
        videos[r.output] = comp
        exp, sim = comp.summary["experiment"], comp.summary["simulation"]
        rows.append(dict(row, compared=True, reason=None, v_rbc_mm_s=exp["v_rbc_mm_s"], d_rbc_um=exp["d_rbc_um"],
                         period_measured_s=exp.get("period_s"), period_simulated_s=sim.get("period_s"),
                         mean_velocity_mm_s=sim["mean_velocity_mm_s"]))
    if not videos:
        raise InputError(f"{folder}: no video of the campaign could be compared (no analysed cells)")
    pairs = [r for r in rows if r.get("compared") and r.get("d_rbc_um") is not None]
    summary = {"n_videos": len(rows), "n_compared": len(videos), "videos": rows,
               "period_law": {"d_rbc_um": [r["d_rbc_um"] for r in pairs],
                              "v_rbc_mm_s": [r["v_rbc_mm_s"] for r in pairs],
                              "period_measured_s": [r["period_measured_s"] for r in pairs],
                              "period_simulated_s": [r["period_simulated_s"] for r in pairs]}}
    return CampaignComparison(summary=summary, videos=videos)


def _central_plane(sol, scene, measured, element_size_um):
    """(plane DataFrame as ``Solution.field`` gives it, co-moving with cell 0, at the unit
    flow; a plane ``VelocityTable`` of the lab velocity on the same grid).

    Grid step 0.2 um (the cells' outlines drawn smoothly; the table's interpolation
    error in the periods is about 1 % there, docs/bim.md), a quarter of a finer element
    size, so that a finer resolution refines both.
    """
    from ptv.bim import VelocityTable

    step = 0.2 if element_size_um is None else min(0.2, 0.25 * float(element_size_um))
    ext = _plane_extent(scene, measured)
    gx = np.arange(ext[0], ext[1] + 1e-9, step)
    gy = np.linspace(ext[2], ext[3], int(np.ceil((ext[3] - ext[2]) / step)) + 1)
    X, Y = np.meshgrid(gx, gy)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    vel = sol.velocity(pts)  # lab frame, u varying fastest
    table = VelocityTable(sol, (gx, gy, np.zeros(1)), vel.reshape(len(gy), len(gx), 3).transpose(1, 0, 2)[:, :, None])
    co = vel - sol.cell_velocity_mm_s[0]
    co[:, 2] = 0.0  # the central plane: the out-of-plane component is zero by symmetry
    inside = sol.inside(pts)
    plane = pd.DataFrame({"x_um": pts[:, 0], "y_um": pts[:, 1], "z_um": pts[:, 2], "vx_mm_s": co[:, 0],
                          "vy_mm_s": co[:, 1], "vz_mm_s": co[:, 2], "in_cell": inside})
    return plane, table


def _plane_extent(scene, measured):
    """(x0, x1, y0, y1) of the figure's plane: the cells with 3 um around, the channel width."""
    lo = np.min([c.shape.extent()[0] + c.position_um for c in scene.cells], axis=0)
    hi = np.max([c.shape.extent()[1] + c.position_um for c in scene.cells], axis=0)
    x0, x1 = lo[0] - 3.0, hi[0] + 3.0
    if len(measured):
        x0 = min(x0, float(measured["x_um"].min()))
        x1 = max(x1, float(measured["x_um"].max()))
    if scene.channel is not None:
        half = 0.5 * scene.channel.width_um - 0.05
    else:
        half = max(abs(lo[1]), abs(hi[1])) + 2.0
    return x0, x1, -half, half
