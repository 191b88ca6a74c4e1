"""``ptv simulate SCENE.toml -o DIR``: run the BI solver on a scene file.

Scene file (TOML; every table but ``cells``/``pair`` optional)::

    [channel]                 # omit, or kind = "none", for unbounded fluid
    kind = "rectangular"      # or "tube" (then radius_um)
    width_um = 12.0
    depth_um = 10.0
    length_um = 42.0          # optional wall window; default from the decay law

    [flow]
    mean_velocity_mm_s = 1.0
    viscosity_mpa_s = 1.2

    [resolution]
    element_size_um = 0.8     # optional; default: each shape's own mesh
    tol = 2e-3                # disturbance left at the window ends

    [[cells]]                 # one table per cell ...
    shape = "croissant"       # sphere | ellipsoid | biconcave | croissant | slipper
    params = { curvature_radius_um = 2.6 }   # keyword arguments of the shape
    position_um = [0.0, 0.0, 0.0]
    velocity_mm_s = [1.0, 0.0, 0.0]          # omit for a free cell
    angular_velocity_rad_s = [0.0, 0.0, 0.0] # optional, prescribed cells only
    membrane = { shear_modulus_uN_m = 5.0 }  # optional: an elastic cell (ptv.bim.Membrane
                                             # keywords; {} = a healthy red cell)

    [settle]                  # scenes with elastic cells: ptv.bim.settle's options
    duration_s = 0.02         # omit: until steady
    max_steps = 20000
    time_step_s = 1e-6        # omit: 0.8 x the stability limit (docs/bim.md)

    [pair]                    # ... or two free copies with an interior gap
    shape = "croissant"
    gap_um = 10.0

    [grid]                    # velocity grid in a plane
    plane = "xy"
    offset_um = 0.0
    u_um = [-15.0, 15.0, 61]  # start, stop, count
    v_um = [-6.0, 6.0, 25]
    frame = "comoving"
    cell = 0
    zero_out_of_plane = true

    [tracers]
    seeds_um = [[0.0, 1.0, 0.0]]             # and/or a line of seeds:
    line = { start_um = [0, 0.5, 0], stop_um = [0, 4.5, 0], n = 8 }
    duration_s = 0.2
    backward = false
    frame = "comoving"
    cell = 0
    zero_out_of_plane = "z"   # or "none"

Outputs in DIR: ``summary.json`` (cell velocities, forces, torques, timings, mesh
sizes, orbit periods of the tracers; with elastic cells a ``settle`` entry:
converged, steady, reason, steps, time step), ``settle_history.parquet`` (elastic
cells), ``velocity_grid.parquet``, ``tracers.parquet``
and ``figures/streamlines.png``, ``figures/tracers.png``.  Every file is written to a
temporary sibling and renamed.
"""

import json
import os
import sys
import time
import tomllib
import warnings
from pathlib import Path

import numpy as np

from ptv.errors import InputError

from . import _shapes
from ._channel import Channel
from ._scenes import pair_scene
from ._membrane import Membrane
from ._settle import settle
from ._solver import Cell, ResolutionWarning, Scene, solve

_SHAPES = {"sphere": _shapes.sphere, "ellipsoid": _shapes.ellipsoid, "biconcave": _shapes.biconcave,
           "croissant": _shapes.croissant, "slipper": _shapes.slipper}


def register(subparsers):
    p = subparsers.add_parser("simulate", help="run the boundary-integral Stokes solver on a scene file",
                              description=__doc__.splitlines()[0])
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=run)


def run(args):
    path = Path(args.scene)
    if not path.is_file():
        raise InputError(f"scene file {path} does not exist")
    try:
        cfg = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InputError(f"scene file {path} is not valid TOML: {e}") from None
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    scene, res = build_scene(cfg)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ResolutionWarning)
        settled = None
        if any(c.membrane is not None for c in scene.cells):
            st = cfg.get("settle", {})
            if not isinstance(st, dict):
                raise InputError("[settle] must be a table")
            settled = settle(scene, duration_s=st.get("duration_s"), element_size_um=res.get("element_size_um"),
                             time_step_s=st.get("time_step_s"), max_steps=int(st.get("max_steps", 20000)),
                             tol=float(res.get("tol", 2e-3)))
            sol = settled.solution
            scene = sol.scene
            if not settled:
                print(f"warning: settle did not converge: {settled.reason}", file=sys.stderr)
        else:
            sol = solve(scene, element_size_um=res.get("element_size_um"), tol=float(res.get("tol", 2e-3)),
                        wall_element_size_um=res.get("wall_element_size_um"))
    msgs = [str(w.message) for w in caught if issubclass(w.category, ResolutionWarning)]
    for m in msgs:
        print(f"warning: {m}", file=sys.stderr)
    summary = {
        "cells": [{"cell": i, "shape": c.shape.name, "free": c.free,
                   "position_um": c.position_um.tolist(),
                   "velocity_mm_s": sol.cell_velocity_mm_s[i].tolist(),
                   "angular_velocity_rad_s": sol.cell_angular_velocity_rad_s[i].tolist(),
                   "force_pN": sol.force_pN[i].tolist(), "torque_pN_um": sol.torque_pN_um[i].tolist()}
                  for i, c in enumerate(scene.cells)],
        "channel": None if scene.channel is None else repr(scene.channel),
        "mean_velocity_mm_s": scene.mean_velocity_mm_s,
        "viscosity_mpa_s": scene.viscosity_mpa_s,
        "unknowns": sol.info["unknowns"],
        "cell_elements": sol.info.get("cell_elements", [len(c.shape.triangles) for c in scene.cells]),
        "wall_elements": sol.info["wall_elements"],
        "element_size_um": sol.info["element_size_um"],
        "window_um": sol.info["window_um"],
        "min_gaps_um": sol.info.get("min_gaps_um"),
        "warnings": msgs,
        "timings_s": {k[5:-2]: v for k, v in sol.info.items() if k.startswith("time_") and k.endswith("_s")},
        "orbits": [],
        "period_s": None,
    }
    if settled is not None:
        summary["settle"] = {"converged": settled.converged, "steady": settled.steady, "reason": settled.reason,
                             "steps": settled.info["steps"], "t_s": settled.info["t_s"],
                             "time_step_s": settled.info["time_step_s"],
                             "stability_limit_s": settled.info["stability_limit_s"]}
        _write_parquet(settled.history, out / "settle_history.parquet")
    grid_cfg = cfg.get("grid")
    field = None
    if grid_cfg is not None:
        t = time.perf_counter()
        field = _grid(sol, grid_cfg)
        _write_parquet(field, out / "velocity_grid.parquet")
        summary["timings_s"]["grid"] = time.perf_counter() - t
    tr_cfg = cfg.get("tracers")
    tracks = None
    if tr_cfg is not None:
        t = time.perf_counter()
        tracks = _tracers(sol, tr_cfg)
        _write_parquet(tracks, out / "tracers.parquet")
        summary["timings_s"]["tracers"] = time.perf_counter() - t
        summary["orbits"], summary["period_s"] = _periods(tracks, scene, cfg)
    if not args.no_figures:
        _figures(out, sol, field, tracks, grid_cfg)
    summary["timings_s"]["total"] = time.perf_counter() - t0
    _write_text(json.dumps(summary, indent=2, default=_json_default), out / "summary.json")
    v = sol.cell_velocity_mm_s
    for i in range(len(v)):
        print(f"cell {i}: velocity {np.round(v[i], 5).tolist()} mm/s, force {np.round(sol.force_pN[i], 4).tolist()} pN")
    return 0


def build_scene(cfg):
    """(Scene, resolution table) from a parsed scene file."""
    ch_cfg = cfg.get("channel")
    channel = None
    if ch_cfg is not None:
        kind = ch_cfg.get("kind", "rectangular")
        if kind == "rectangular":
            channel = Channel.rectangular(ch_cfg.get("width_um", 12.0), ch_cfg.get("depth_um", 10.0),
                                          ch_cfg.get("length_um"))
        elif kind == "tube":
            channel = Channel.tube(ch_cfg.get("radius_um", 5.0), ch_cfg.get("length_um"))
        elif kind != "none":
            raise InputError(f'channel kind must be "rectangular", "tube" or "none", got {kind!r}')
    flow = cfg.get("flow", {})
    mean = float(flow.get("mean_velocity_mm_s", 0.0))
    mu = float(flow.get("viscosity_mpa_s", 1.2))
    res = dict(cfg.get("resolution", {}))
    if "pair" in cfg:
        p = cfg["pair"]
        shape = _shape(p.get("shape", "croissant"), p.get("params", {}))
        if "gap_um" not in p:
            raise InputError("[pair] needs gap_um")
        scene = pair_scene(shape, p["gap_um"], channel=channel if channel is not None else Channel.rectangular(),
                           mean_velocity_mm_s=mean, viscosity_mpa_s=mu)
        return scene, res
    cells_cfg = cfg.get("cells")
    if not cells_cfg and channel is None:
        raise InputError("the scene file needs [[cells]], [pair] or a [channel]")
    cells = []
    for i, c in enumerate(cells_cfg or []):
        if "shape" not in c:
            raise InputError(f"cell {i} has no shape")
        shape = _shape(c["shape"], c.get("params", {}))
        membrane = c.get("membrane")
        if membrane is not None:
            if not isinstance(membrane, dict):
                raise InputError(f"cell {i}: membrane must be a table of ptv.bim.Membrane keywords")
            try:
                membrane = Membrane(**membrane)
            except TypeError as e:
                raise InputError(f"cell {i}: bad membrane parameters: {e}") from None
        cells.append(Cell(shape, position_um=c.get("position_um", (0.0, 0.0, 0.0)),
                          velocity_mm_s=c.get("velocity_mm_s"), membrane=membrane,
                          angular_velocity_rad_s=c.get("angular_velocity_rad_s")))
    return Scene(cells, channel=channel, mean_velocity_mm_s=mean, viscosity_mpa_s=mu), res


def _shape(name, params):
    if name not in _SHAPES:
        raise InputError(f"unknown shape {name!r}; choose one of {sorted(_SHAPES)}")
    if not isinstance(params, dict):
        raise InputError("shape params must be a table")
    try:
        return _SHAPES[name](**params)
    except TypeError as e:
        raise InputError(f"bad parameters for shape {name!r}: {e}") from None


def _axis(spec, name):
    try:
        a, b, n = spec
        return np.linspace(float(a), float(b), int(n))
    except (TypeError, ValueError):
        raise InputError(f"{name} must be [start, stop, count]") from None


def _grid(sol, g):
    return sol.field(_axis(g.get("u_um", [-15.0, 15.0, 61]), "grid.u_um"),
                     _axis(g.get("v_um", [-6.0, 6.0, 25]), "grid.v_um"),
                     plane=g.get("plane", "xy"), offset_um=float(g.get("offset_um", 0.0)),
                     frame=g.get("frame", "comoving"), cell=int(g.get("cell", 0)),
                     zero_out_of_plane=bool(g.get("zero_out_of_plane", False)))


def _tracers(sol, t):
    seeds = [np.asarray(t.get("seeds_um", []), float).reshape(-1, 3)]
    if "line" in t:
        ln = t["line"]
        a = np.asarray(ln.get("start_um"), float)
        b = np.asarray(ln.get("stop_um"), float)
        n = int(ln.get("n", 8))
        if a.shape != (3,) or b.shape != (3,) or n < 1:
            raise InputError("tracers.line needs start_um, stop_um (3 numbers each) and n >= 1")
        seeds.append(a + np.linspace(0, 1, n)[:, None] * (b - a))
    seeds = np.concatenate(seeds)
    if len(seeds) == 0:
        raise InputError("[tracers] needs seeds_um or line")
    zoop = t.get("zero_out_of_plane", None)
    zoop = None if zoop in (None, "none") else zoop
    return sol.trace(seeds, float(t.get("duration_s", 0.1)), frame=t.get("frame", "comoving"),
                     cell=int(t.get("cell", 0)), backward=bool(t.get("backward", False)),
                     n_samples=int(t.get("n_samples", 400)), zero_out_of_plane=zoop)


def _periods(tracks, scene, cfg):
    """Orbit periods of the tracers through ptv.analysis.orbit_periods (gap-centred x)."""
    try:
        from ptv.analysis import orbit_periods
    except ImportError:  # the analysis package is optional for the solver
        return [], None
    # Pair scenes have the gap centre at x = 0, as orbit_periods expects.
    per = orbit_periods(tracks, id="seed")
    rows = [{"particle": int(r.particle), "period_s": None if not np.isfinite(r.period_s) else float(r.period_s),
             "fraction_observed": None if not np.isfinite(r.fraction_observed) else float(r.fraction_observed)}
            for r in per.itertuples()]
    good = [r["period_s"] for r in rows if r["period_s"] is not None]
    return rows, (float(np.median(good)) if good else None)


def _figures(out, sol, field, tracks, grid_cfg):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figdir = out / "figures"
    figdir.mkdir(exist_ok=True)
    sc = sol.scene
    if field is not None:
        plane = (grid_cfg or {}).get("plane", "xy")
        ax_names = {"xy": ("x_um", "y_um", "vx_mm_s", "vy_mm_s"), "xz": ("x_um", "z_um", "vx_mm_s", "vz_mm_s"),
                    "yz": ("y_um", "z_um", "vy_mm_s", "vz_mm_s")}[plane]
        u = np.unique(field[ax_names[0]])
        v = np.unique(field[ax_names[1]])
        solid = field["in_cell"].to_numpy().reshape(len(v), len(u)) >= 0
        U = np.ma.array(field[ax_names[2]].to_numpy().reshape(len(v), len(u)), mask=solid)
        V = np.ma.array(field[ax_names[3]].to_numpy().reshape(len(v), len(u)), mask=solid)
        fig, ax = plt.subplots(figsize=(8, 3.5))
        speed = np.hypot(U, V)
        ax.streamplot(u, v, U, V, color=speed, cmap="viridis", density=1.6, linewidth=0.8)
        _outline(ax, sol, plane, float((grid_cfg or {}).get("offset_um", 0.0)))
        ax.set_aspect("equal")
        ax.set_xlabel(ax_names[0].replace("_um", " (um)"))
        ax.set_ylabel(ax_names[1].replace("_um", " (um)"))
        ax.set_title("streamlines, co-moving frame" if (grid_cfg or {}).get("frame", "comoving") == "comoving"
                     else "streamlines, lab frame")
        _savefig(fig, figdir / "streamlines.png")
        plt.close(fig)
    if tracks is not None:
        fig, ax = plt.subplots(figsize=(8, 3.5))
        for _, g in tracks.groupby("seed"):
            ax.plot(g.x_um, g.y_um, lw=0.8)
        _outline(ax, sol, "xy", 0.0)
        if sc.cells:
            xs = np.concatenate([c.shape.vertices[:, 0] + c.position_um[0] for c in sc.cells])
            ax.set_xlim(xs.min() - 8, xs.max() + 8)
        ax.set_aspect("equal")
        ax.set_xlabel("x (um)")
        ax.set_ylabel("y (um)")
        ax.set_title("virtual tracers (projected on x-y)")
        _savefig(fig, figdir / "tracers.png")
        plt.close(fig)


def _outline(ax, sol, plane, offset):
    """Cell cross-sections (vertices near the plane) and channel walls."""
    ia, ib, ic = {"xy": (0, 1, 2), "xz": (0, 2, 1), "yz": (1, 2, 0)}[plane]
    for c in sol.scene.cells:
        v = c.shape.vertices + c.position_um
        near = np.abs(v[:, ic] - offset) < max(0.6 * c.shape.element_size(), 0.2)
        ax.plot(v[near, ia], v[near, ib], "k.", ms=2)
    ch = sol.scene.channel
    if ch is not None and plane != "yz":
        half = ch.width_um / 2 if ib == 1 else ch.depth_um / 2
        for s in (-half, half):
            ax.axhline(s, color="0.3", lw=1)


def _savefig(fig, path):
    tmp = path.with_name("." + path.name + ".tmp")
    fig.savefig(tmp, dpi=120, format="png")
    os.replace(tmp, path)


def _write_parquet(df, path):
    tmp = path.with_name("." + path.name + ".tmp")
    df.to_parquet(tmp, index=False)
    os.replace(tmp, path)


def _write_text(text, path):
    tmp = path.with_name("." + path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(type(o).__name__)
