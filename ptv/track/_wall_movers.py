"""Tracks that run along a wall at a cell's speed: a cell's appearance, not tracers.

A cell drawn with a bright halo (a phase ring 6-8 px beyond its outline, as a
bright-field microscope slightly out of focus shows a red cell) passes the channel's
walls within a few pixels; where the halo meets the wall, the detector finds dark
points between the two (the halo lifts the filter's local mean), and they move with the
cell: on bench_robustness's cells-halo (270 frames) 13 of its 13 false tracks, 0.8-1.2 px
inside a wall, at 0.6-1.1 times the cells' speed.

No tracer can do that: the plasma sticks to the walls, so within ``wall_px`` (1.5 px,
0.35 um at 0.23 um/px) of one the flow is slow.  In the duct's Poiseuille flow u(d) =
6 U d / W (1 - d / W), 0.17 of the mean speed U at 0.35 um of a 12 um channel; in the
gap between a passing cell and the wall the flow goes from 0 at the wall to the
cell's speed v at its membrane, so a tracer 0.35 um from the wall moves at under half
of v unless that gap is under 0.7 um, narrower than three bead diameters.  A track
whose median distance to the nearest wall is within ``wall_px`` and whose median speed
along the channel is at least ``speed_fraction`` (0.5) of its cell's, in the cell's
direction, is the cell's appearance.  Tracks without a cell (the cell's velocity is
the lab velocity less the relative one of ``ptv.track.comoving``) are left alone.

A fluorescence look (``bench_foreign``'s: the dyed plasma's glow ends at the walls, a
passing cell darkens it) makes such points 1.7-2.5 px (0.4-0.6 um) inside the walls:
on its 540 frames, 39 false tracks of 16-22 positions each, one per cell passing, at
0.7-1.5 times the cells' speed (551 positions, half of the video's wrong links).  So
where the tracks carry their size in um (``x_um``, as ``comoving`` gives them) the
band is ``wall_um`` (0.6 um) wide if that is more than ``wall_px``.  The flow there is
still slow: in the gap of width g between a cell and the wall the plasma moves at
u(d) = v d / g (Couette), under half of v at d = 0.6 um unless g < 1.2 um (a 8.4 um wide
cell in a 12 um channel leaves g = 1.8 um); in the duct's Poiseuille flow, 0.27 of
the mean speed.
"""

import numpy as np
import pandas as pd

__all__ = ["wall_mover_rows"]


def wall_mover_rows(tracks, walls, *, wall_px=1.5, wall_um=0.6, speed_fraction=0.5, um_per_px=None):
    """Rows of ``tracks`` in tracks that run along a wall at their cell's speed.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, x, y`` (px), ``cell`` and the lab and relative velocities
        ``vx_mm_s, vx_rel_mm_s`` of :func:`ptv.track.comoving`.
    walls : ChannelWalls or None
        The channel's walls (``top``, ``bottom``: intercept and slope of each wall's row
        against the column).
    wall_px : float
        A track within this of a wall (its median distance, px).
    wall_um : float or None
        The same in um, used where wider than ``wall_px`` when the pixel size is known
        (``um_per_px``, else ``x_um / x`` where ``tracks`` has ``x_um``); None:
        ``wall_px`` alone.
    speed_fraction : float
        Its median speed along the channel, in its cell's direction, at least this
        fraction of the cell's.
    um_per_px : float or None
        The acquisition's pixel size (um); None: from ``x_um / x`` if there.

    Returns
    -------
    mask : ndarray of bool
        The rows of those tracks.
    n_tracks : int
    """
    n = len(tracks)
    none = np.zeros(n, bool), 0
    need = ("particle", "x", "y", "cell", "vx_mm_s", "vx_rel_mm_s")
    if not n or not walls or any(c not in tracks for c in need):
        return none
    x, y = tracks["x"].to_numpy(float), tracks["y"].to_numpy(float)
    top = walls.top[0] + walls.top[1] * x
    bottom = walls.bottom[0] + walls.bottom[1] * x
    scale = np.sqrt(1.0 + walls.tilt ** 2)  # rows to the distance across a tilted wall
    dist = np.minimum(y - top, bottom - y) / scale
    if wall_um is not None and um_per_px is None and "x_um" in tracks:
        x_um = tracks["x_um"].to_numpy(float)
        ok = np.isfinite(x_um) & (np.abs(x) > 1.0)
        if ok.any():
            um_per_px = float(np.median(x_um[ok] / x[ok]))
    if wall_um is not None and um_per_px is not None and um_per_px > 0:
        wall_px = max(wall_px, wall_um / um_per_px)
    vx = tracks["vx_mm_s"].to_numpy(float)
    vcell = vx - tracks["vx_rel_mm_s"].to_numpy(float)
    on_cell = (tracks["cell"].to_numpy() >= 0) & np.isfinite(vx) & np.isfinite(vcell)
    pid = tracks["particle"].to_numpy()
    per = pd.DataFrame({"p": pid, "d": dist, "v": np.where(on_cell, vx, np.nan),
                        "vc": np.where(on_cell, vcell, np.nan)}).groupby("p", sort=False)
    med = per.median()
    vc = med["vc"].to_numpy()
    along = med["v"].to_numpy() * np.sign(vc)  # the track's speed in its cell's direction
    movers = (med["d"].to_numpy() <= wall_px) & np.isfinite(vc) & (np.abs(vc) > 0) & (
        along >= speed_fraction * np.abs(vc))
    ids = med.index.to_numpy()[movers]
    return np.isin(pid, ids), int(len(ids))
