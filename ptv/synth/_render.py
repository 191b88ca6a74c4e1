"""Rendering a synthetic :class:`~ptv.synth._scene.Scene`: frames and ground truth, chunk by chunk.

:func:`iter_render` yields frames and ground truth chunk by chunk (memory does not grow
with the number of frames), :func:`iter_render_looks` the same scene under several
appearances at once, :func:`render` collects them, and :func:`write_synthetic` writes a
video, its sidecar TOML and its ground truth (Parquet) so that ``ptv.open_video`` needs
no flags.  Conventions: :mod:`ptv.synth._scene`.
"""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pandas as pd

from ptv.errors import InputError
from ptv.synth._cells import cell_axis_extent, cell_bounds, cell_sdf
from ptv.synth._flow import KinematicFlow, period_law_estimate
from ptv.synth._optics import (add_rings, add_spots, background_rows, digitize, illumination_map,
                               lamp_factor, ring_spots, spot_sigma_px)
from ptv.synth._scene import _UM_PER_MM, CELL_COLUMNS, TRACER_COLUMNS, GroundTruth, Scene, _build_flow
from ptv.synth._sprites import CellSprite
from ptv.synth._tracers import Tracers, as_velocity

__all__ = ["iter_render", "iter_render_looks", "render", "write_synthetic"]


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
    if hasattr(spec, "tail_on_row"):  # a mesh cell: its curved elements' section by y = 0
        tail = spec.tail_on_row(0.0)
        return float(rear), float(nose), min(tail, float(rear)) if np.isfinite(tail) else float(rear)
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
