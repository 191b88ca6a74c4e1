"""Figure functions: each takes ``ax=None`` (a new figure then), draws, returns the Axes.

matplotlib is imported lazily, and nothing is shown from inside a computation; the
pipeline saves these figures, notebooks display them.
"""

import numpy as np

__all__ = ["trajectories", "relative_velocity", "orbits", "period_law", "flow_map", "cell_positions"]


def _axes(ax, figsize=(7, 3)):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def _tracks(tracks, id):
    for pid, g in tracks.groupby(id, sort=False):
        yield pid, g


def trajectories(tracks, *, background=None, x="x_um", y="y_um", id="particle", um_per_px=None,
                 origin_um=(0.0, 0.0), max_tracks=200, ax=None, **line_kw):
    """Tracer trajectories, optionally over a background image (the paper's Fig. 1a/b).

    Parameters
    ----------
    tracks : DataFrame
        Positions in columns ``x``, ``y`` (um), one track per ``id``.
    background : (M, N) ndarray, optional
        Image drawn underneath, with pixel (0, 0) at ``origin_um`` and ``um_per_px``
        (required with a background) as scale.
    max_tracks : int
        The longest tracks are drawn first, up to this many.
    """
    ax = _axes(ax)
    if background is not None:
        if um_per_px is None:
            raise ValueError("um_per_px is needed to place a background image")
        m, n = background.shape
        x0, y0 = origin_um
        ax.imshow(background, cmap="gray", origin="upper",
                  extent=(x0 - 0.5 * um_per_px, x0 + (n - 0.5) * um_per_px,
                          y0 + (m - 0.5) * um_per_px, y0 - 0.5 * um_per_px))
    sizes = tracks.groupby(id).size().sort_values(ascending=False)
    keep = set(sizes.index[:max_tracks])
    kw = {"lw": 0.8, "alpha": 0.8, **line_kw}
    for pid, g in _tracks(tracks[tracks[id].isin(keep)], id):
        ax.plot(g[x], g[y], **kw)
    ax.set_xlabel(f"{x} (um)" if not x.endswith("_um") else x.replace("_um", " (um)"))
    ax.set_ylabel(f"{y} (um)" if not y.endswith("_um") else y.replace("_um", " (um)"))
    ax.set_aspect("equal", adjustable="datalim")
    if background is None:
        ax.invert_yaxis()  # image convention: rows grow downwards
    return ax


def relative_velocity(tracks, fits=None, *, t="t_s", v="vx_rel_mm_s", id="particle", max_tracks=20, ax=None):
    """v_r,x(t) of tracers passing a cell with their sigmoid fits (the paper's Fig. 2b).

    Parameters
    ----------
    tracks : DataFrame
    fits : dict {particle: SigmoidFit}, optional
        Drawn as lines over the measured points, each track's time axis centred on
        its fitted centre.
    """
    ax = _axes(ax)
    ids = list(fits) if fits else list(tracks[id].unique())
    for pid in ids[:max_tracks]:
        g = tracks[tracks[id] == pid]
        fit = fits.get(pid) if fits else None
        t0 = fit.centre if fit else 0.0
        pts = ax.plot((g[t] - t0) * 1e3, g[v], ".", ms=3, alpha=0.6)
        if fit:
            tt = np.linspace(g[t].min(), g[t].max(), 200)
            ax.plot((tt - t0) * 1e3, fit.predict(tt), "-", color=pts[0].get_color(), lw=1.2)
    ax.set_xlabel("t - t_centre (ms)" if fits else "t (ms)")
    ax.set_ylabel("v_r,x (mm/s)")
    ax.axhline(0, color="0.5", lw=0.5)
    return ax


def orbits(tracks, periods=None, *, x="x_gap_um", y="y_gap_um", id="particle", ax=None):
    """Trajectories of trapped tracers about the gap centre of a pair, labelled with periods."""
    ax = _axes(ax, figsize=(5, 4))
    period = {} if periods is None else dict(zip(periods["particle"], periods["period_s"]))
    for pid, g in _tracks(tracks, id):
        p = period.get(pid, np.nan)
        label = f"{pid}: T = {p * 1e3:.2f} ms" if np.isfinite(p) else None
        ax.plot(g[x], g[y], "-", lw=0.9, label=label)
    ax.set_xlabel("x from gap centre (um)")
    ax.set_ylabel("y from gap centre (um)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.invert_yaxis()
    if period:
        ax.legend(fontsize="small", loc="best")
    return ax


def period_law(d_um, T_s, fit=None, *, T_err_s=None, ax=None):
    """Orbit period against the gap d_RBC with the fitted law (Eq. 1 of the paper)."""
    ax = _axes(ax, figsize=(5, 4))
    d = np.asarray(d_um, float)
    T = np.asarray(T_s, float)
    ax.errorbar(d, T * 1e3, yerr=None if T_err_s is None else np.asarray(T_err_s) * 1e3, fmt="o", ms=4)
    if fit:
        dd = np.linspace(max(0.5, d.min() * 0.8), d.max() * 1.1, 200)
        ax.plot(dd, fit.predict(dd) * 1e3, "-", label=f"v_t = {fit.v_t_mm_s:.3g} +- {fit.stderr:.2g} mm/s")
        ax.legend()
    ax.set_xlabel("d_RBC (um)")
    ax.set_ylabel("T (ms)")
    return ax


def flow_map(flow, *, min_count=3, streamlines=True, ax=None):
    """A binned co-moving velocity field (FlowMap): speed in colour, streamlines over it."""
    ax = _axes(ax)
    vx = np.where(flow.count >= min_count, flow.vx_mean, np.nan)
    vy = np.where(flow.count >= min_count, flow.vy_mean, np.nan)
    speed = np.hypot(vx, vy)
    mesh = ax.pcolormesh(flow.x_edges_um, flow.y_edges_um, speed, cmap="viridis", shading="flat")
    ax.figure.colorbar(mesh, ax=ax, label="|v_rel| (mm/s)")
    xc, yc = flow.x_centres_um, flow.y_centres_um
    if streamlines and np.isfinite(speed).sum() >= 4 and len(xc) > 1 and len(yc) > 1:
        ax.streamplot(xc, yc, np.nan_to_num(vx), np.nan_to_num(vy), color="w", density=1.0, linewidth=0.7)
    ax.set_xlabel("x_rel (um)")
    ax.set_ylabel("y_rel (um)")
    ax.set_aspect("equal", adjustable="box")
    ax.invert_yaxis()
    return ax


def cell_positions(cells, *, fps=None, x="x", t="frame", id="cell", ax=None):
    """Cell centroid along the channel against time (frames, or s with ``fps``)."""
    ax = _axes(ax)
    for cid, g in _tracks(cells, id):
        tt = g[t] / fps if fps else g[t]
        ax.plot(tt, g[x], ".", ms=2, label=f"cell {cid}")
    ax.set_xlabel("t (s)" if fps else "frame")
    ax.set_ylabel(f"{x} (px)")
    ax.legend(fontsize="small")
    return ax


def background(image, *, walls=None, labels=None, detections=None, frame=None, mirrored=False, ax=None):
    """What ptv found in the background: the image, the channel walls and mask, one
    frame's cell outlines and tracer detections (``figures/background.png``).

    Parameters
    ----------
    image : (M, N) ndarray
        The background image (px).
    walls : ChannelWalls, optional
        Drawn as two lines; the pixels outside the channel are tinted.  None: no walls
        were found (said in the title).
    labels : (M, N) int ndarray, optional
        One frame's cell labels: their outlines are drawn.
    detections : DataFrame, optional
        That frame's tracer detections (``x, y`` px): small circles.
    frame : int, optional
        The frame's index, for the title.
    mirrored : bool
        The pipeline saw the video mirrored left-right (flow towards -x): said in the title.

    Pixel (0, 0) is at the top left; equal aspect.
    """
    ax = _axes(ax, figsize=(8, max(2.0, 8 * image.shape[0] / image.shape[1] + 1.0)))
    m, n = image.shape
    ax.imshow(image, cmap="gray", origin="upper", interpolation="nearest")
    title = "background"
    if walls is not None and walls:
        outside = ~walls.inside(image.shape)
        tint = np.zeros((m, n, 4))
        tint[..., 0], tint[..., 3] = 1.0, 0.18 * outside
        ax.imshow(tint, origin="upper", interpolation="nearest")
        xs = np.array([-0.5, n - 0.5])
        for a, b in (walls.top, walls.bottom):
            ax.plot(xs, a + b * xs, color="tab:orange", lw=1.0)
        title += f", walls ({walls.source}, width {walls.width_px:.1f} px)"
    else:
        title += ", no channel walls found"
    if labels is not None and np.any(labels):
        ax.contour(labels > 0, levels=[0.5], colors="tab:cyan", linewidths=0.8)
    if detections is not None and len(detections):
        ax.scatter(detections["x"], detections["y"], s=14, facecolors="none", edgecolors="tab:red", lw=0.6)
    if frame is not None:
        title += f"; cells and tracers of frame {frame}"
    if mirrored:
        title += " (mirrored: flow towards -x)"
    ax.set_title(title, fontsize=8)
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(m - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    return ax
