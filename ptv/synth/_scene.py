"""Synthetic scenes: cells and tracers in the channel, rendered frame by frame with ground truth.

Orchestration of the pure parts (:mod:`._cells`, :mod:`._flow`, :mod:`._optics`):
:class:`Scene` says what is in the channel and how it is filmed, :func:`make_scene`
builds the four standard scenes of the reference study, :func:`iter_render` yields
frames and ground truth chunk by chunk (memory does not grow with the number of
frames), :func:`render` collects them, and :func:`write_synthetic` writes a video, its
sidecar TOML and its ground truth (Parquet) so that ``ptv.open_video`` needs no flags.

Conventions: lab frame, x along the channel (image columns, downstream +x), y across
the width (rows), z through the depth; the centre of column 0 is x = 0 and the
channel axis lies on row ``(rows - 1) / 2``.  Frame k is exposed over
``[k / fps - exposure / 2, k / fps + exposure / 2]``; its ground truth is the state at
the centre of the exposure, ``t = k / fps``.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ptv.bim._duct import duct_profile
from ptv.errors import InputError
from ptv.synth._cells import CellSpec, cell_axis_extent, cell_bounds, cell_sdf
from ptv.synth._flow import KinematicFlow, PoiseuilleFlow, period_law_estimate
from ptv.synth._optics import (Camera, Optics, add_rings, add_spots, background_rows, digitize, illumination_map,
                               lamp_factor, ring_spots, spot_sigma_px)
from ptv.synth._sprites import CellSprite
from ptv.synth._tracers import Tracers, as_velocity

__all__ = ["Scene", "GroundTruth", "make_scene", "iter_render", "iter_render_looks", "render", "write_synthetic",
           "SCENE_KINDS", "TRACER_COLUMNS", "CELL_COLUMNS", "APPEARANCE_OPTICS", "APPEARANCE_CAMERA"]

SCENE_KINDS = ("croissant", "slipper", "cluster", "poiseuille")
_DEFAULT_SPEED = {"croissant": 2.83, "slipper": 6.50, "cluster": 3.64, "poiseuille": 2.83}
_UM_PER_MM = 1000.0

# Appearance fields of Optics and Camera that make_scene and ``ptv synth`` take flat.
APPEARANCE_OPTICS = ("wall_style", "wall_contrast", "outside_level", "vignetting", "flicker", "flicker_hz",
                     "flicker_jitter", "gradient_x", "drift", "cell_style", "cell_contrast", "rim_contrast",
                     "tracer_style", "tracer_contrast", "ring_slope", "focus_z_um")
APPEARANCE_CAMERA = ("background_e", "gain_adu_per_e", "offset_adu", "read_noise_e", "adc_bits",
                     "full_scale_fraction")

TRACER_COLUMNS = ("frame", "particle", "x", "y", "z_um", "x_um", "y_um", "t_s", "in_focus",
                  "trapped", "sigma_px")
CELL_COLUMNS = ("frame", "cell", "x", "y", "nose_x", "rear_x", "tail_x", "x_um", "nose_x_um",
                "rear_x_um", "tail_x_um", "t_s", "v_mm_s", "shape", "in_view")


@dataclasses.dataclass(frozen=True)
class Scene:
    """Everything that is in the channel and how it is filmed.

    Parameters
    ----------
    kind : str
        A label ("croissant", "slipper", "cluster", "poiseuille" or your own).
    cells : tuple of CellSpec
        Cells at t = 0 (lab frame, um); all move along +x at ``v_rbc_mm_s``.
    v_rbc_mm_s : float
        Cell speed (mm/s); ignored without cells.
    mean_velocity_mm_s : float or None
        Bulk velocity of the plasma far from cells (mm/s); None: ``v_rbc_mm_s``.
    channel_width_um, channel_depth_um : float
        Channel cross-section (um): width along y (in the image), depth along z.
    frame_shape : (int, int)
        (rows, columns) of each frame.
    tracers_in_view : float
        Mean number of tracers inside the imaged part of the channel; sets the tracer
        concentration, which recycling at the inflow keeps constant.
    trapped_tracers : int
        Extra tracers seeded at t = 0 on closed orbits of the prescribed period (exactly)
        between the cells of a pair (0: only the random ones).
    trapped_max_z_um : float
        The seeded trapped tracers stay within this distance of the focal plane (um)
        on their whole orbits (with the focal plane off the mid-plane: at t = 0); inf:
        anywhere in the depth.
    trapped_clearance_um : float
        The seeded trapped tracers' orbits keep at least this distance (um, in the
        image plane) from the cells' projected outlines and from the wall lines, so
        they show in the free gap (0: no such condition).
    passing_tracers : int
        Extra tracers seeded at t = 0 within 0.3 um of the focal plane, 2-9 um ahead of
        the front cell and near a side wall, on streamlines that pass the cell through
        the gap between its rim and the wall within 9 ms (co-moving frame: front to rear).
    hairpin_tracers : int
        The same, on streamlines that turn in front of the cell (a hairpin: v_r,x rises
        sigmoidally from negative to positive, Fig. 2b of Yaya et al.).
    vortex_period_s : float or None
        Orbit period imposed between the cells of a pair (s); None: Eq. (1) of Yaya
        et al. with their fitted tracer speed (:func:`period_law_estimate`).
    decay_um : float
        Decay length of a cell's disturbance in the kinematic flow (um).
    diffusion_um2_s : float
        Brownian diffusion coefficient of the tracers (um^2/s); 0 (the default) keeps
        them on their streamlines.  Stokes-Einstein for a 250 nm bead in plasma
        (1.2 mPa s, 37 C) gives 1.5 um^2/s: 0.018 um per frame at 9000 frames/s.
    optics : Optics
    camera : Camera
    flow : object or None
        A velocity field to use instead of the kinematic stand-in: an object with
        ``velocity(points_um (n, 3), t_s) -> (n, 3) mm/s`` (lab frame), or such a
        callable.  The cells in ``cells`` are still drawn, and tracers are still kept
        out of them.
    """

    kind: str = "custom"
    cells: tuple = ()
    v_rbc_mm_s: float = 2.83
    mean_velocity_mm_s: float | None = None
    channel_width_um: float = 12.0
    channel_depth_um: float = 10.0
    frame_shape: tuple = (80, 1024)
    tracers_in_view: float = 30.0
    trapped_tracers: int = 0
    trapped_max_z_um: float = 1.0
    trapped_clearance_um: float = 0.5
    passing_tracers: int = 0
    hairpin_tracers: int = 0
    vortex_period_s: float | None = None
    decay_um: float = 2.5
    diffusion_um2_s: float = 0.0
    optics: Optics = dataclasses.field(default_factory=Optics)
    camera: Camera = dataclasses.field(default_factory=Camera)
    flow: object = None

    def __post_init__(self):
        object.__setattr__(self, "cells", tuple(self.cells))
        for c in self.cells:
            if not isinstance(c, CellSpec):
                raise InputError(f"Scene.cells must hold CellSpec objects, not {type(c).__name__}")
        rows, cols = (int(v) for v in self.frame_shape)
        object.__setattr__(self, "frame_shape", (rows, cols))
        if rows < 8 or cols < 8:
            raise InputError(f"frame_shape must be at least 8 x 8 px, not {self.frame_shape}")
        for name in ("v_rbc_mm_s", "channel_width_um", "channel_depth_um", "decay_um"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise InputError(f"Scene.{name} must be positive, not {value!r}")
        if self.mean_velocity_mm_s is not None and not (np.isfinite(self.mean_velocity_mm_s)
                                                        and self.mean_velocity_mm_s >= 0):
            raise InputError(f"Scene.mean_velocity_mm_s must be >= 0, not {self.mean_velocity_mm_s!r}")
        if not (np.isfinite(self.diffusion_um2_s) and self.diffusion_um2_s >= 0):
            raise InputError(f"Scene.diffusion_um2_s must be >= 0, not {self.diffusion_um2_s!r}")
        if not (np.isfinite(self.tracers_in_view) and self.tracers_in_view >= 0):
            raise InputError(f"Scene.tracers_in_view must be >= 0, not {self.tracers_in_view!r}")
        if not (np.isfinite(self.trapped_clearance_um) and self.trapped_clearance_um >= 0):
            raise InputError(f"Scene.trapped_clearance_um must be >= 0, not {self.trapped_clearance_um!r}")
        if not (self.trapped_max_z_um > 0):
            raise InputError(f"Scene.trapped_max_z_um must be positive, not {self.trapped_max_z_um!r}")
        for name in ("trapped_tracers", "passing_tracers", "hairpin_tracers"):
            if int(getattr(self, name)) < 0:
                raise InputError(f"Scene.{name} must be >= 0, not {getattr(self, name)!r}")
        if (self.passing_tracers or self.hairpin_tracers) and not self.cells:
            raise InputError("passing_tracers and hairpin_tracers need a cell")
        if self.trapped_tracers and len(self.cells) < 2:
            raise InputError("trapped_tracers needs a pair of cells (kind 'cluster')")
        if self.flow is not None and not (callable(self.flow) or hasattr(self.flow, "velocity")):
            raise InputError("Scene.flow must have a velocity(points_um, t_s) method or be such a callable")
        if rows * self.um_per_px < self.channel_width_um and self.optics.wall_style != "none":
            raise InputError(f"{rows} rows of {self.um_per_px:.3f} um do not show the {self.channel_width_um} um "
                             "channel (a frame inside a wider channel needs Optics.wall_style='none')")

    @property
    def um_per_px(self):
        """Pixel size in the object plane (um/px)."""
        return self.camera.pixel_um / self.optics.magnification

    @property
    def fps(self):
        return self.camera.fps

    @property
    def mean_velocity(self):
        """Bulk plasma velocity (mm/s)."""
        if self.mean_velocity_mm_s is not None:
            return float(self.mean_velocity_mm_s)
        return float(self.v_rbc_mm_s)

    @property
    def y_axis_px(self):
        """Image row of the channel axis."""
        return (self.frame_shape[0] - 1) / 2.0

    @property
    def walls_px(self):
        """Rows of the two channel walls (top, bottom: y = -+width/2), exact, in px.

        The wall is the middle of the dark line (``wall_style`` "line"), of the bright
        band ("halo"), or the half-way point of the step ("step"); with "none" they are
        where the walls would be (outside the frame when the frame lies inside the
        channel).
        """
        half = self.channel_width_um / 2.0 / self.um_per_px
        return (self.y_axis_px - half, self.y_axis_px + half)

    def gaps_um(self):
        """Interior gaps d_RBC between consecutive cells on the channel axis (um)."""
        cells = sorted(self.cells, key=lambda c: c.x_um)
        out = []
        for trail, lead in zip(cells[:-1], cells[1:]):
            out.append(cell_axis_extent(lead, y_um=0.0, z_um=0.0)[0] - cell_axis_extent(trail, y_um=0.0, z_um=0.0)[1])
        return out

    def to_dict(self):
        """Scene parameters as TOML-able tables (no None values)."""
        gaps = self.gaps_um()
        d = {
            "kind": self.kind,
            "v_rbc_mm_s": self.v_rbc_mm_s if self.cells else None,
            "mean_velocity_mm_s": self.mean_velocity,
            "centreline_velocity_mm_s": float(duct_profile(0.0, 0.0, width_um=self.channel_width_um,
                                                           depth_um=self.channel_depth_um,
                                                           mean_velocity=self.mean_velocity)),
            "channel_width_um": self.channel_width_um,
            "channel_depth_um": self.channel_depth_um,
            "frame_shape": list(self.frame_shape),
            "tracers_in_view": self.tracers_in_view,
            "trapped_tracers": int(self.trapped_tracers),
            "trapped_max_z_um": self.trapped_max_z_um if self.trapped_tracers else None,
            "trapped_clearance_um": self.trapped_clearance_um if self.trapped_tracers else None,
            "passing_tracers": int(self.passing_tracers) if self.passing_tracers else None,
            "hairpin_tracers": int(self.hairpin_tracers) if self.hairpin_tracers else None,
            "decay_um": self.decay_um,
            "diffusion_um2_s": self.diffusion_um2_s,
            "cells": [c.to_dict() for c in self.cells],
            "flow": (self.flow.describe() if hasattr(self.flow, "describe") else
                     "custom velocity field" if self.flow is not None else
                     "duct Poiseuille series" if not self.cells else
                     "kinematic stand-in (ptv.synth._flow.KinematicFlow), not a Stokes solution"),
        }
        if gaps:
            gaps = [round(g, 9) for g in gaps]
            d["d_rbc_um"] = gaps[0] if len(gaps) == 1 else gaps
        return {k: v for k, v in d.items() if v is not None}


@dataclasses.dataclass
class GroundTruth:
    """What a synthetic video really shows.

    Attributes
    ----------
    tracers : DataFrame
        One row per tracer visible in a frame (see ``TRACER_COLUMNS``): ``frame``,
        ``particle`` (a new id after recycling at the inflow), ``x, y`` (px, at the
        centre of the exposure), ``z_um`` (height, 0 = mid-plane), ``x_um, y_um`` (lab),
        ``t_s``, ``in_focus`` (|z - focus| <= depth of field / 2), ``trapped`` (on a
        closed orbit of the prescribed period, exactly), ``sigma_px`` (spot width).
    cells : DataFrame
        One row per cell and frame (``CELL_COLUMNS``): ``x, y`` the centroid of the
        projected outline (px), ``nose_x`` / ``rear_x`` the front and rear surface on the
        channel axis (y = z = 0, as DESIGN's d_RBC; the rear of a croissant is the bottom
        of its dimple), ``tail_x`` the rear end of the projected outline on the axis row,
        their lab positions in um (all three NaN for a cell that does not cross the
        axis), ``v_mm_s``, ``shape``, ``in_view`` (the outline on the cell's own axis
        line overlaps the view).
    params : dict
        Scene parameters, including ``vortex_period_s`` (the true orbit period) where
        one exists.
    """

    tracers: pd.DataFrame
    cells: pd.DataFrame
    params: dict


# -- scene construction ---------------------------------------------------------------------
def make_scene(kind, **params):
    """One of the standard scenes, with the reference study's defaults.

    Parameters
    ----------
    kind : {"croissant", "slipper", "cluster", "poiseuille"}
        A single croissant (2.83 mm/s), a single slipper (6.50 mm/s, off-axis and
        tilted), a pair of croissants (3.64 mm/s, interior gap ``d_rbc_um``), or tracers
        in plain duct flow.
    **params
        ``v_rbc_mm_s``, ``mean_velocity_mm_s``, ``d_rbc_um`` (cluster, default 8.0:
        within the paper's 5-10 um, and wide enough that the orbits show between the
        projected outlines),
        ``cell_x_um`` (lab x of the front cell's nose at t = 0; default 30 % into the
        window), ``slipper_y_um`` (1.2), ``slipper_tilt_deg`` (-8), ``frame_shape``
        ((80, 1024)), ``fps`` (9000), ``um_per_px`` (13.7 um / 60 = 0.228; sets the
        magnification), ``exposure_s``, ``bit_depth``, ``mode`` ("bright_field" or
        "fluorescence"), ``tracers_in_view`` (30), ``trapped_tracers`` (cluster: 4),
        ``trapped_max_z_um`` (1.0), ``trapped_clearance_um`` (0.5), ``passing_tracers`` and
        ``hairpin_tracers`` (croissant and slipper: 3 and 2),
        ``vortex_period_s``, ``decay_um``, ``diffusion_um2_s`` (0), ``channel_width_um``,
        ``channel_depth_um``,
        ``flow`` (a velocity field object, or ``"bim"``: croissant and cluster only, the
        cells drawn from a :func:`ptv.bim.croissant` mesh and the tracers carried by the
        boundary-integral solution of that scene, free cells in the duct, scaled so that
        the trailing cell moves at ``v_rbc_mm_s``, see :class:`ptv.synth._bim_flow.BimFlow`;
        ``trapped_tracers`` are then seeded in the central plane on closed orbits of
        that flow, no passing or hairpin tracers), ``bim_element_size_um`` (0.8) and
        ``bim_table_step_um`` (0.25),
        and ``optics`` / ``camera`` objects (overridden by the flat options; ``camera``
        may also be a :meth:`Camera.preset` name: "8bit", "scmos", "highspeed12").
        The appearance options of :class:`Optics` and :class:`Camera` are accepted
        flat as well (see ``APPEARANCE_OPTICS`` and ``APPEARANCE_CAMERA``):
        ``wall_style``, ``wall_contrast``, ``outside_level``, ``vignetting``,
        ``flicker``, ``flicker_hz``, ``flicker_jitter``, ``gradient_x``, ``drift``,
        ``cell_style``, ``cell_contrast``, ``rim_contrast``, ``tracer_style``,
        ``tracer_contrast``, ``ring_slope``, ``focus_z_um``; ``background_e``,
        ``gain_adu_per_e``, ``offset_adu``, ``read_noise_e``, ``adc_bits``,
        ``full_scale_fraction``.  None leaves a field as it is.

    Returns
    -------
    Scene
    """
    if kind not in SCENE_KINDS:
        raise InputError(f"scene kind must be one of {SCENE_KINDS}, not {kind!r}")
    p = dict(params)
    optics = p.pop("optics", None) or Optics()
    camera = p.pop("camera", None) or Camera()
    if isinstance(camera, str):
        camera = Camera.preset(camera)
    opt_changes = {k: p.pop(k) for k in APPEARANCE_OPTICS if k in p}
    cam_changes = {k: p.pop(k) for k in APPEARANCE_CAMERA if k in p}
    opt_changes = {k: v_ for k, v_ in opt_changes.items() if v_ is not None}
    cam_changes = {k: v_ for k, v_ in cam_changes.items() if v_ is not None}
    if p.get("um_per_px") is not None:
        um = float(p.pop("um_per_px"))
        if not (np.isfinite(um) and um > 0):
            raise InputError(f"um_per_px must be positive, not {um!r}")
        opt_changes["magnification"] = camera.pixel_um / um
    p.pop("um_per_px", None)
    if p.get("mode") is not None:
        opt_changes["mode"] = p.pop("mode")
    p.pop("mode", None)
    for name in ("fps", "exposure_s", "bit_depth"):
        if p.get(name) is not None:
            cam_changes[name] = p.pop(name)
        p.pop(name, None)
    optics = dataclasses.replace(optics, **opt_changes)
    camera = dataclasses.replace(camera, **cam_changes)
    v = float(p.pop("v_rbc_mm_s", None) or _DEFAULT_SPEED[kind])
    d_rbc = p.pop("d_rbc_um", None)
    cell_x = p.pop("cell_x_um", None)
    slip_y = p.pop("slipper_y_um", 1.2)
    slip_tilt = p.pop("slipper_tilt_deg", -8.0)
    frame_shape = tuple(p.pop("frame_shape", None) or (80, 1024))
    bim_opts = {k: p.pop(k) for k in ("bim_element_size_um", "bim_table_step_um") if k in p}
    bim_opts = {k: v_ for k, v_ in bim_opts.items() if v_ is not None}
    use_bim = isinstance(p.get("flow"), str)
    if use_bim:
        if p.pop("flow") != "bim":
            raise InputError("flow must be a velocity field object or 'bim'")
        if kind not in ("croissant", "cluster"):
            raise InputError(f"flow='bim' draws croissants: scene kinds 'croissant' and 'cluster', not {kind!r}")
        if p.get("mean_velocity_mm_s") is not None:
            raise InputError("with flow='bim' the mean flow follows from v_rbc_mm_s (Stokes flow is linear in it)")
    elif bim_opts:
        raise InputError(f"{sorted(bim_opts)[0]} applies to flow='bim' only")
    scene_keys = {"mean_velocity_mm_s", "tracers_in_view", "trapped_tracers", "trapped_max_z_um",
                  "passing_tracers", "hairpin_tracers",
                  "trapped_clearance_um", "vortex_period_s",
                  "decay_um", "diffusion_um2_s", "channel_width_um", "channel_depth_um", "flow"}
    unknown = sorted(set(p) - scene_keys)
    if unknown:
        raise InputError(f"unknown scene parameter {unknown[0]!r} for make_scene({kind!r})")
    extra = {k: v_ for k, v_ in p.items() if v_ is not None}
    width_px = frame_shape[1] * camera.pixel_um / optics.magnification
    if cell_x is None:
        cell_x = 0.3 * width_px
    cell_x = float(cell_x)
    cells = []
    body = _bim_body(bim_opts) if use_bim else None
    if kind == "croissant":
        c = CellSpec("croissant") if body is None else _mesh_cell(body)
        cells = [c.moved(cell_x - cell_axis_extent(c)[1])]
    elif kind == "slipper":
        c = CellSpec("slipper", y_um=float(slip_y), tilt_deg=float(slip_tilt))
        cells = [c.moved(cell_x - cell_axis_extent(c)[1])]
    if kind in ("croissant", "slipper"):
        extra.setdefault("passing_tracers", 3)
        extra.setdefault("hairpin_tracers", 2)
    elif kind == "cluster":
        d = 8.0 if d_rbc is None else float(d_rbc)
        if not (np.isfinite(d) and d > 0.5):
            raise InputError(f"d_rbc_um must be a gap larger than 0.5 um, not {d!r}")
        lead = CellSpec("croissant") if body is None else _mesh_cell(body)
        lead = lead.moved(cell_x - cell_axis_extent(lead)[1])
        trail = CellSpec("croissant") if body is None else _mesh_cell(body)
        trail = trail.moved(cell_axis_extent(lead)[0] - d - cell_axis_extent(trail)[1])
        cells = [trail, lead]
        extra.setdefault("trapped_tracers", 4)
    if kind == "poiseuille":
        extra.setdefault("mean_velocity_mm_s", v)
    if use_bim:
        extra = _bim_extra(extra, body, cells, v, bim_opts)
    return Scene(kind=kind, cells=tuple(cells), v_rbc_mm_s=v, frame_shape=frame_shape,
                 optics=optics, camera=camera, **extra)


def _bim_body(opts):
    """The ptv.bim croissant both the flow is solved for and the cells are drawn from."""
    from ptv import bim

    return bim.croissant(element_size_um=opts.get("bim_element_size_um"))


def _mesh_cell(shape):
    from ptv.synth._mesh_cells import mesh_cell

    return mesh_cell(shape, kind="croissant")


def _bim_extra(extra, body, cells, v, opts):
    """Scene options of a bim-flow scene: the solved, tabulated flow; its trapped tracers."""
    from ptv.synth._bim_flow import BimFlow

    extra = dict(extra)
    n_trap = int(extra.pop("trapped_tracers", 0) or 0)
    for name in ("passing_tracers", "hairpin_tracers"):  # seeded in the kinematic flow only
        extra[name] = 0
    step = opts.get("bim_table_step_um")
    table = {} if step is None else {"table_step_um": float(step),
                                     "table_step_z_um": (float(step), max(0.6, 2.4 * float(step)))}
    flow = BimFlow([body] * len(cells), [(c.x_um, c.y_um, c.z_um) for c in cells], v,
                   width_um=extra.get("channel_width_um", 12.0), depth_um=extra.get("channel_depth_um", 10.0),
                   trapped_tracers=n_trap, clearance_um=extra.get("trapped_clearance_um", 0.5), **table)
    extra["flow"] = flow
    extra["mean_velocity_mm_s"] = flow.scale
    return extra


def _build_flow(scene):
    if scene.flow is not None:
        return scene.flow
    if not scene.cells:
        return PoiseuilleFlow(scene.mean_velocity, width_um=scene.channel_width_um, depth_um=scene.channel_depth_um)
    return KinematicFlow(scene.cells, v_rbc_mm_s=scene.v_rbc_mm_s, mean_velocity_mm_s=scene.mean_velocity_mm_s,
                         width_um=scene.channel_width_um, depth_um=scene.channel_depth_um,
                         decay_um=scene.decay_um, vortex_period_s=scene.vortex_period_s)


def _params(scene, n_frames, seed):
    d = scene.to_dict()
    d["n_frames"] = int(n_frames)
    d["fps"] = scene.fps
    d["um_per_px"] = scene.um_per_px
    top, bottom = scene.walls_px
    d["walls_px"] = [top, bottom]
    d["walls_in_view"] = bool(top >= -0.5 and bottom <= scene.frame_shape[0] - 0.5)
    if seed is not None:
        d["seed"] = int(seed)
    if len(scene.cells) > 1:
        if scene.vortex_period_s is not None:
            d["vortex_period_s"] = float(scene.vortex_period_s)
        elif getattr(scene.flow, "orbit_periods_s", None):  # the bim flow's seeded orbits
            d["vortex_period_s"] = float(np.median(scene.flow.orbit_periods_s))
        elif scene.flow is None:  # what KinematicFlow imposes by default
            per = [period_law_estimate(g, scene.v_rbc_mm_s) for g in scene.gaps_um()]
            d["vortex_period_s"] = per[0] if len(per) == 1 else per
    return d


def iter_render(scene, n_frames, *, seed=None, rng=None, chunk_frames=64):
    """Render a scene chunk by chunk.

    Parameters
    ----------
    scene : Scene
    n_frames : int
        Number of frames.
    seed : int, optional
        Seed of ``numpy.random.default_rng``; the same seed gives the same video, bit
        for bit.
    rng : numpy.random.Generator, optional
        Used instead of ``seed``.
    chunk_frames : int
        Frames per chunk.

    Yields
    ------
    frames : (m, rows, cols) ndarray of the camera dtype
    tracers : DataFrame
        Ground truth of those frames (``TRACER_COLUMNS``).
    cells : DataFrame
        Ground truth of those frames (``CELL_COLUMNS``).
    """
    for frames, tdf, cdf in iter_render_looks(scene, [scene], n_frames, seed=seed, rng=rng,
                                              chunk_frames=chunk_frames):
        yield frames[0], tdf, cdf


# Fields that set where things are and what the ground truth says: the looks rendered
# together by iter_render_looks must agree on them (everything else is appearance).
_GEOMETRY_OPTICS = ("magnification", "numerical_aperture", "wavelength_um", "focus_z_um", "psf_sigma_um",
                    "defocus_um", "depth_of_field_um", "tracer_diameter_um")
_GEOMETRY_CAMERA = ("pixel_um", "fps", "exposure_s")


def _check_looks(scene, looks):
    out = []
    for look in looks:
        if not isinstance(look, Scene):
            raise InputError(f"looks must be Scene objects, not {type(look).__name__}")
        same = (all(getattr(look.optics, k) == getattr(scene.optics, k) for k in _GEOMETRY_OPTICS)
                and all(getattr(look.camera, k) == getattr(scene.camera, k) for k in _GEOMETRY_CAMERA)
                and dataclasses.replace(look, optics=scene.optics, camera=scene.camera) == scene)
        if not same:
            raise InputError("the looks of iter_render_looks may differ from the scene in appearance only "
                             f"(Optics and Camera fields other than {_GEOMETRY_OPTICS + _GEOMETRY_CAMERA})")
        out.append(look)
    return out


class _Look:
    """The image-forming part of one look of a scene: static background, cell sprites,
    tracer spots, lamp and camera; its own noise and flicker streams."""

    def __init__(self, look, n_frames, rng_noise, rng_flicker):
        self.scene = look
        opt = look.optics
        rows, cols = look.frame_shape
        s = look.um_per_px
        self.n_frames = n_frames
        self.rng_noise = rng_noise
        base = background_rows(rows, y_axis_px=look.y_axis_px, um_per_px=s, width_um=look.channel_width_um,
                               optics=opt)[:, None] * np.ones((1, cols))
        self.field = illumination_map((rows, cols), opt)  # vignetting and gradient (1.0 if neither)
        if opt.vignetting or opt.gradient_x:
            base = base * self.field
        self.base = base
        self.phase = float(rng_flicker.uniform(0, 2 * np.pi))
        # per-frame lamp jitter, drawn for the whole video at once (frame k's draw does
        # not depend on the chunking); the flicker stream draws nothing else
        self.jitter = (opt.flicker_jitter * rng_flicker.standard_normal(n_frames) if opt.flicker_jitter
                       else np.zeros(n_frames))
        self.sprites = [CellSprite(look, c, i) for i, c in enumerate(look.cells)]
        sigma0_px = opt.sigma0_um / s
        self.mass = opt.tracer_contrast * 2 * np.pi * sigma0_px**2  # conserved with defocus
        self.rings = opt.tracer_style == "rings"

    def frame(self, k, t, shift, px_x, px_y, sig, dz, n_exp):
        """Camera counts of frame ``k``: spots at the exposure's sampled positions."""
        look = self.scene
        opt, cam = look.optics, look.camera
        rows, cols = look.frame_shape
        s = look.um_per_px
        trans = np.ones((rows, cols))
        for sp in self.sprites:
            sp.apply(trans, shift, s)
        illum = lamp_factor(k, self.n_frames, opt, phase=2 * np.pi * opt.flicker_hz * t + self.phase,
                            jitter=self.jitter[k])
        spots = np.zeros((rows, cols))
        if len(sig):
            m = self.mass
            if not self.rings:
                add_spots(spots, px_x, px_y, np.tile(sig, n_exp), np.full(n_exp * len(sig), m / n_exp))
            else:
                core, radius, width, ring_peak = ring_spots(dz, opt, s)
                add_spots(spots, px_x, px_y, np.tile(sig, n_exp), np.tile(core * m / n_exp, n_exp))
                add_rings(spots, px_x, px_y, np.tile(radius, n_exp), np.tile(width, n_exp),
                          np.tile(ring_peak / n_exp, n_exp))
        if opt.mode == "bright_field":
            mu = cam.background_e * illum * self.base * trans * np.clip(1.0 - spots, 0.0, None)
        else:
            bg = opt.fluorescence_background * cam.background_e * self.base / self.base.max()
            shade = 1.0 - 0.3 * (1.0 - trans)
            mu = illum * (bg * shade + cam.background_e * spots * self.field)
        return digitize(mu, cam, self.rng_noise)


def iter_render_looks(scene, looks, n_frames, *, seed=None, rng=None, chunk_frames=64):
    """Render several looks of one scene in one pass: the same motion, other appearances.

    Parameters
    ----------
    scene : Scene
        Sets the motion and the ground truth.
    looks : sequence of Scene
        The scene with other appearance options (``dataclasses.replace(scene,
        optics=..., camera=...)`` changing only appearance fields: wall, cell and
        tracer styles, contrasts, illumination, camera noise, gain, bit depth); the
        tracers' and cells' motion is computed once for all of them.
    n_frames, seed, rng, chunk_frames
        As :func:`iter_render`.  With ``seed``, look ``i`` is bit for bit
        ``render(looks[i], n_frames, seed=seed)``.

    Yields
    ------
    frames : list of (m, rows, cols) ndarray
        One chunk per look, in the order of ``looks``.
    tracers, cells : DataFrame
        Ground truth of those frames (shared by every look).
    """
    n_frames = int(n_frames)
    if n_frames < 1:
        raise InputError(f"n_frames must be at least 1, not {n_frames}")
    if int(chunk_frames) < 1:
        raise InputError(f"chunk_frames must be at least 1, not {chunk_frames}")
    looks = _check_looks(scene, looks)
    if not looks:
        raise InputError("iter_render_looks needs at least one look")
    if rng is None:
        rng = np.random.default_rng(seed)
    rng_tracers, rng_noise, rng_flicker = rng.spawn(3)
    streams = []
    for i in range(len(looks)):
        if i == 0 or seed is None:
            streams.append((rng_noise, rng_flicker) if i == 0 else tuple(rng_noise.spawn(2)))
        else:  # the streams a render of this look alone with the same seed would use
            streams.append(tuple(np.random.default_rng(seed).spawn(3)[1:]))
    imagers = [_Look(look, n_frames, *st) for look, st in zip(looks, streams)]
    cam, opt = scene.camera, scene.optics
    rows, cols = scene.frame_shape
    s = scene.um_per_px
    flow = _build_flow(scene)
    v_cells = scene.v_rbc_mm_s if scene.cells else 0.0
    sprites = imagers[0].sprites if looks[0] is scene else [CellSprite(scene, c, i)
                                                            for i, c in enumerate(scene.cells)]
    on_axis = [_axis_truth(c, scene.channel_depth_um) for c in scene.cells]  # (rear, nose, tail) um
    view_len = cols * s
    x_in = min([0.0] + [cell_bounds(c)[0][0] for c in scene.cells]) - 6 * scene.decay_um - 10.0
    x_out = view_len + 6 * scene.decay_um + 10.0
    tracers = Tracers(scene, flow, rng_tracers, x_in, x_out, scene.cells)
    seeded = np.zeros(0, int)
    if len(getattr(flow, "seeds_um", ())):  # a flow's own trapped tracers (BimFlow), after the random ones
        seeded = np.arange(len(tracers.p), len(tracers.p) + len(flow.seeds_um))
        tracers.p = np.concatenate([tracers.p, flow.seeds_um])
        tracers.ids = np.concatenate([tracers.ids, seeded])
        tracers.next_id = int(tracers.ids.max()) + 1
    # Motion blur of tracers: the exposure is sampled at n_exp points on the straight
    # path through the mid-exposure position (the path curves negligibly within it).
    fastest = max(2.2 * scene.mean_velocity, 2.0 * v_cells, 1e-9)
    blur_px = fastest * _UM_PER_MM * cam.exposure / s
    n_exp = int(min(15, max(1, math.ceil(blur_px / 0.4))))
    n_exp += 1 - n_exp % 2
    offsets = cam.exposure * ((np.arange(n_exp) + 0.5) / n_exp - 0.5)
    half_dof = opt.depth_of_field_um / 2
    t_prev = 0.0
    u = as_velocity(flow)(tracers.p, 0.0) if len(tracers.p) else np.zeros((0, 3))
    is_kin = isinstance(flow, KinematicFlow)
    narrow = rows * s < scene.channel_width_um  # a frame inside a wider channel
    for start in range(0, n_frames, int(chunk_frames)):
        stop = min(start + int(chunk_frames), n_frames)
        chunks = [np.empty((stop - start, rows, cols), im.scene.camera.dtype) for im in imagers]
        trows, crows = [], []
        for k in range(start, stop):
            t = k / cam.fps
            if k > 0:
                u = tracers.advance(t_prev, t)
            t_prev = t
            p = tracers.p
            shift = v_cells * _UM_PER_MM * t
            # Tracers: spots at the sampled positions of the exposure.
            xpx = p[:, 0] / s
            ypx = scene.y_axis_px + p[:, 1] / s
            margin = 6
            vis = (xpx > -margin) & (xpx < cols - 1 + margin)
            sig = spot_sigma_px(p[vis, 2] - opt.focus_z_um, opt, s)
            if vis.any():
                path = p[vis][None, :, :2] + offsets[:, None, None] * _UM_PER_MM * u[vis][None, :, :2]
                px_x, px_y = (path[..., 0] / s).ravel(), (scene.y_axis_px + path[..., 1] / s).ravel()
            else:
                px_x = px_y = np.zeros(0)
            dz = p[vis, 2] - opt.focus_z_um
            for im, chunk in zip(imagers, chunks):
                chunk[k - start] = im.frame(k, t, shift, px_x, px_y, sig, dz, n_exp)
            # Ground truth.
            inside = (xpx >= -0.5) & (xpx <= cols - 0.5)
            if narrow:
                inside &= (ypx >= -0.5) & (ypx <= rows - 0.5)
            if inside.any():
                trapped = (flow.trapped(p[inside] - np.array([shift, 0.0, 0.0])) if is_kin
                           else np.isin(tracers.ids[inside], seeded))
                trows.append(pd.DataFrame({
                    "frame": k, "particle": tracers.ids[inside], "x": xpx[inside], "y": ypx[inside],
                    "z_um": p[inside, 2], "x_um": p[inside, 0], "y_um": p[inside, 1], "t_s": t,
                    "in_focus": np.abs(p[inside, 2] - opt.focus_z_um) <= half_dof,
                    "trapped": trapped,
                    "sigma_px": spot_sigma_px(p[inside, 2] - opt.focus_z_um, opt, s),
                }))
            for sp, (rear_um, nose_um, tail_um) in zip(sprites, on_axis):
                cx, cy = sp.centroid_um
                crows.append({
                    "frame": k, "cell": sp.index, "x": (cx + shift) / s, "y": scene.y_axis_px + cy / s,
                    "nose_x": (nose_um + shift) / s, "rear_x": (rear_um + shift) / s,
                    "tail_x": (tail_um + shift) / s, "x_um": cx + shift, "nose_x_um": nose_um + shift,
                    "rear_x_um": rear_um + shift, "tail_x_um": tail_um + shift, "t_s": t,
                    "v_mm_s": v_cells, "shape": sp.cell.shape,
                    # seen at all: the outline on the cell's own axis line (defined also
                    # for a cell that does not cross the channel axis)
                    "in_view": bool(sp.tail_um + shift < view_len and sp.nose_um + shift > 0),
                })
        tdf = pd.concat(trows, ignore_index=True) if trows else _empty(TRACER_COLUMNS)
        cdf = pd.DataFrame(crows, columns=list(CELL_COLUMNS)) if crows else _empty(CELL_COLUMNS)
        yield chunks, tdf[list(TRACER_COLUMNS)], cdf


def _axis_truth(spec, depth_um):
    """Rear, nose and tail of a cell on the channel axis (um, lab frame at t = 0).

    ``rear, nose``: where the body crosses the axis line y = z = 0
    (:func:`cell_axis_extent`; a croissant's rear is the bottom of its dimple);
    ``tail``: the rear end of the body's projection along z on the axis row y = 0 (the
    outline seen in the image), from a 0.01 um (x) by 0.05 um (z) grid of the y = 0
    plane (the rear end is an extremum in z: the z step costs < 0.001 um).  All three
    NaN for a cell that does not cross the axis (a slipper far off it).
    """
    rear, nose = cell_axis_extent(spec, y_um=0.0, z_um=0.0)
    if not np.isfinite(nose):
        return float("nan"), float("nan"), float("nan")
    (x0, x1), _, (z0, z1) = cell_bounds(spec)
    xs = np.arange(x0, x1, 0.01)
    zs = np.arange(max(z0, -depth_um / 2), min(z1, depth_um / 2) + 1e-9, 0.05)
    X, Z = np.meshgrid(xs, zs)
    inside = (cell_sdf(spec, np.stack([X, np.zeros_like(X), Z], -1)) < 0).any(axis=0)
    tail = float(xs[np.flatnonzero(inside)[0]]) if inside.any() else rear
    return float(rear), float(nose), min(tail, float(rear))


def _empty(columns):
    return pd.DataFrame({c: pd.Series(dtype=float) for c in columns})


def render(scene, n_frames, *, seed=None, rng=None, chunk_frames=64):
    """Render a whole scene into memory.

    Parameters
    ----------
    scene : Scene
    n_frames : int
    seed : int, optional
        Seed of ``numpy.random.default_rng`` (bit-for-bit reproducible).
    rng : numpy.random.Generator, optional
        Used instead of ``seed``.
    chunk_frames : int
        Internal chunk size (does not change the result).

    Returns
    -------
    frames : (n_frames, rows, cols) ndarray of the camera dtype
    truth : GroundTruth

    Examples
    --------
    >>> from ptv.synth import make_scene, render
    >>> frames, truth = render(make_scene("poiseuille", frame_shape=(64, 128)), 3, seed=1)
    >>> frames.shape, frames.dtype.name
    ((3, 64, 128), 'uint8')
    """
    chunks, tlist, clist = [], [], []
    for frames, tdf, cdf in iter_render(scene, n_frames, seed=seed, rng=rng, chunk_frames=chunk_frames):
        chunks.append(frames)
        tlist.append(tdf)
        clist.append(cdf)
    truth = GroundTruth(tracers=pd.concat(tlist, ignore_index=True), cells=pd.concat(clist, ignore_index=True),
                        params=_params(scene, n_frames, seed))
    return np.concatenate(chunks), truth


def write_synthetic(path, scene, n_frames, *, seed, fmt=None, chunk_frames=64, container_fps=None,
                    quality=None, crf=None):
    """Write a synthetic video, its sidecar TOML and its ground truth.

    Parameters
    ----------
    path : path
        Video file (``.avi``, ``.tif``/``.tiff``; ``.mp4``/``.mkv`` for H.264).
    scene : Scene
    n_frames : int
    seed : int
        Seed of ``numpy.random.default_rng`` (recorded in the sidecar).
    fmt : {"avi", "tiff", "mjpeg", "h264"} or None
        ``"avi"``: uncompressed 8-bit AVI; ``"tiff"``: lossless multi-page TIFF (8 or
        16 bit); ``"mjpeg"``: motion-JPEG AVI (every frame a JPEG, as camera software
        and frame grabbers save); ``"h264"``: H.264 (as videos re-encoded for
        sharing; needs PyAV or an OpenCV build with an H.264 encoder, see
        :mod:`ptv.synth._encode`).  None: from the suffix (.tif/.tiff: TIFF, .mp4/.mkv:
        H.264, else raw AVI).  The compressed formats hold 8-bit frames; the ground
        truth is that of the frames before compression.
    chunk_frames : int
        Frames rendered at a time (memory use does not grow with ``n_frames``).
    container_fps : float, optional
        Playback rate to store in the container instead of the acquisition rate.
    quality : int, optional
        MJPEG only: JPEG quality 1-100 (default 75).
    crf : int, optional
        H.264 only: constant rate factor 0-51 (default 23).

    Returns
    -------
    paths : dict
        ``video``, ``sidecar``, ``tracers`` and ``cells`` (Paths).  The ground truth
        is ``<stem>.tracers.parquet`` and ``<stem>.cells.parquet``; the sidecar holds the
        ``[acquisition]`` table (fps, um_per_px, channel, tracer polarity) and the
        ``[synthetic]``, ``[optics]``, ``[camera]`` and ``[ground_truth]`` tables.
    """
    from ptv.io import Acquisition, atomic_path, write_avi, write_sidecar, write_tiff

    from ptv.synth._encode import DEFAULT_CRF, DEFAULT_QUALITY, write_compressed

    path = Path(path)
    suffix = path.suffix.lower()
    if fmt is None:
        fmt = "tiff" if suffix in (".tif", ".tiff") else "h264" if suffix in (".mp4", ".mkv") else "avi"
    if fmt not in ("avi", "tiff", "mjpeg", "h264"):
        raise InputError(f"fmt must be 'avi', 'tiff', 'mjpeg' or 'h264', not {fmt!r}")
    if fmt != "tiff" and scene.camera.bit_depth != 8:
        raise InputError(f"the {fmt.upper()} writer stores 8-bit frames: use a .tif path for 16-bit output")
    if fmt != "mjpeg" and quality is not None:
        raise InputError("quality applies to fmt='mjpeg' only")
    if fmt != "h264" and crf is not None:
        raise InputError("crf applies to fmt='h264' only")
    collected_t, collected_c = [], []

    def frames():
        for chunk, tdf, cdf in iter_render(scene, n_frames, seed=seed, chunk_frames=chunk_frames):
            collected_t.append(tdf)
            collected_c.append(cdf)
            yield from chunk

    if fmt == "avi":
        write_avi(path, frames(), fps=scene.fps, container_fps=container_fps)
    elif fmt == "tiff":
        write_tiff(path, frames())
    else:
        write_compressed(path, frames(), codec=fmt, fps=container_fps or scene.fps, quality=quality, crf=crf)
    stem = path.with_suffix("")
    out = {"video": path, "tracers": Path(f"{stem}.tracers.parquet"), "cells": Path(f"{stem}.cells.parquet")}
    for key, dfs in (("tracers", collected_t), ("cells", collected_c)):
        df = pd.concat(dfs, ignore_index=True)
        with atomic_path(out[key]) as tmp:
            df.to_parquet(tmp, index=False)
    params = _params(scene, n_frames, seed)
    if fmt == "mjpeg":
        params["compression"] = {"codec": "mjpeg", "quality": DEFAULT_QUALITY if quality is None else int(quality)}
    elif fmt == "h264":
        params["compression"] = {"codec": "h264", "crf": DEFAULT_CRF if crf is None else int(crf)}
    sig = scene.optics.sigma0_um / scene.um_per_px
    acq = Acquisition(fps=scene.fps, um_per_px=scene.um_per_px, channel_width_um=scene.channel_width_um,
                      channel_depth_um=scene.channel_depth_um, flow_direction="+x",
                      tracer_polarity=scene.optics.polarity,
                      tracer_diameter_px=float(2 * math.ceil(2 * 2 * sig) + 1))
    out["sidecar"] = write_sidecar(
        path, acq, synthetic={"note": "synthetic video rendered by ptv.synth; not a recording", **params},
        optics=scene.optics.to_dict(), camera=scene.camera.to_dict(),
        ground_truth={"tracers": out["tracers"].name, "cells": out["cells"].name,
                      "frame_time": "frame k shows the state at t = k / fps (centre of the exposure)"})
    return out
