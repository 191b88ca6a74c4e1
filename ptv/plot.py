"""Figure functions: each takes ``ax=None`` (a new figure then), draws, returns the Axes.

matplotlib is imported lazily, and nothing is shown from inside a computation; the
pipeline saves these figures, notebooks display them.
"""

import numpy as np

__all__ = ["trajectories", "relative_velocity", "orbits", "period_law", "flow_map", "cell_positions",
           "cell_view", "comoving_flow", "background"]


def _axes(ax, figsize=(7, 3)):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=figsize, layout="constrained")
    return ax


def _figsize(width_um, height_um, *, width_in=7.5, extra_in=(0.0, 1.0), max_height_in=5.0, min_width_in=2.5):
    """A figure size whose data area keeps the aspect of ``width_um x height_um`` (plus room
    for labels and a colour bar, ``extra_in`` = (width, height) in inches); a tall map is
    made narrower rather than taller than ``max_height_in``, but not narrower than
    ``min_width_in`` (room for the tick labels of a strip standing upright)."""
    aspect = max(height_um, 1e-9) / max(width_um, 1e-9)
    w = width_in - extra_in[0]
    h = w * aspect + extra_in[1]
    if h > max_height_in:
        w = (max_height_in - extra_in[1]) / aspect
        return (float(max(w + extra_in[0], min_width_in)), float(max_height_in))
    return (width_in, float(max(h, 1.8)))


def _view_frame(ax, view, *, walls=True, outlines=True, color="w"):
    """The channel walls (grey bands beyond them) and the cells' outlines of a ComovingView;
    the axes cropped to the view, equal aspect in um, y down as in the image."""
    x0, x1 = float(view.x_um[0]), float(view.x_um[-1])
    y0, y1 = float(view.y_um[0]), float(view.y_um[-1])
    if walls and view.walls_um is not None:
        top, bottom = view.walls_um
        kw = {"color": "0.55", "alpha": 0.85, "lw": 0, "zorder": 3}
        ax.fill_between([x0, x1], y0, top, **kw)
        ax.fill_between([x0, x1], bottom, y1, **kw)
        for w in (top, bottom):
            ax.axhline(w, color="k", lw=1.0, zorder=3)
    if outlines:
        for k, xy in enumerate(view.outlines_um):
            ax.plot(xy[:, 0], xy[:, 1], "-", color=color, lw=1.2, zorder=4,
                    label="cell outline" if k == 0 else None)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y1, y0)  # image convention: rows grow downwards
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x from the " + ("pair's middle" if view.kind == "pair" else "cell's centroid") + " (um)")
    ax.set_ylabel("y from the channel axis (um)" if view.walls_um is not None else "y (um)")
    return ax


def cell_view(view, tracks=None, *, max_tracks=80, min_points=10, ax=None):
    """The cell (or pair) as seen, with the co-moving trajectories on it (the paper's Fig. 1a).

    Parameters
    ----------
    view : ComovingView
        The median of the frames in the cells' co-moving frame (``Analysis.results["view"]``):
        the cells sharp, the tracers averaged out.
    tracks : DataFrame, optional
        Linked tracers (``frame, x, y, particle``, px), drawn in the view's frame.
    max_tracks : int
        The longest tracks in view are drawn, up to this many.
    """
    w, h = float(view.x_um[-1] - view.x_um[0]), float(view.y_um[-1] - view.y_um[0])
    ax = _axes(ax, figsize=_figsize(w, h, extra_in=(0.0, 0.9)))
    img = view.image
    finite = img[np.isfinite(img)]
    lo, hi = (np.percentile(finite, [0.5, 99.5]) if finite.size else (0, 1))
    ax.imshow(img, cmap="gray", extent=view.extent_um, vmin=lo, vmax=hi, interpolation="nearest", zorder=1)
    if tracks is not None and len(tracks):
        tv = view.tracks(tracks)
        sizes = tv.groupby("particle").size()
        keep = sizes[sizes >= min_points].sort_values(ascending=False).index[:max_tracks]
        import matplotlib as mpl

        colors = mpl.colormaps["turbo"](np.linspace(0.05, 0.95, max(len(keep), 1)))
        for c, (_, g) in zip(colors, _tracks(tv[tv["particle"].isin(keep)].sort_values("frame"), "particle")):
            ax.plot(g["x_view_um"], g["y_view_um"], "-", color=c, lw=0.8, alpha=0.9, zorder=2)
    _view_frame(ax, view, outlines=True, color="#ff4040")
    return ax


def comoving_flow(flow, view=None, *, min_count=3, streamlines=True, density=1.2, vmax=None, ax=None):
    """The co-moving flow map as streamlines over the speed (the paper's Figs. 1c and 3).

    Parameters
    ----------
    flow : FlowMap
        Binned PTV velocities in the co-moving frame (e.g. ``view.flow(tracks)``).
    view : ComovingView, optional
        Its walls and cell outlines are drawn and the axes cropped to it.
    min_count : int
        Bins with fewer samples are left blank and hatched (no velocity shown there).
    """
    import matplotlib as mpl

    xe, ye = flow.x_edges_um, flow.y_edges_um
    ax = _axes(ax, figsize=_figsize(xe[-1] - xe[0], ye[-1] - ye[0], extra_in=(1.2, 0.9)))
    enough = flow.count >= min_count
    vx = np.where(enough, flow.vx_mean, np.nan)
    vy = np.where(enough, flow.vy_mean, np.nan)
    speed = np.ma.masked_invalid(np.hypot(vx, vy))
    # the blank (too few samples) bins: hatched, under the (transparent where masked) speed
    ax.add_patch(mpl.patches.Rectangle((xe[0], ye[0]), xe[-1] - xe[0], ye[-1] - ye[0], facecolor="white",
                                       edgecolor="0.7", hatch="////", lw=0, zorder=0,
                                       label=f"fewer than {min_count} samples"))
    top = vmax if vmax is not None else (float(np.percentile(speed.compressed(), 98)) if speed.count() else 1.0)
    mesh = ax.pcolormesh(xe, ye, speed, cmap="viridis", shading="flat", vmin=0, vmax=top, zorder=1)
    ax.figure.colorbar(mesh, ax=ax, label="|v - v_cell| (mm/s)", shrink=0.9, pad=0.01)
    xc, yc = flow.x_centres_um, flow.y_centres_um
    if streamlines and enough.sum() >= 4 and len(xc) > 1 and len(yc) > 1:
        u = np.ma.masked_invalid(vx)
        v = np.ma.masked_invalid(vy)
        ax.streamplot(xc, yc, u, v, color="w", density=density, linewidth=0.8, arrowsize=0.8, zorder=2,
                      broken_streamlines=True)
    if view is not None:
        _view_frame(ax, view, outlines=True, color="#ff4040")
    else:
        ax.set_xlim(xe[0], xe[-1])
        ax.set_ylim(ye[-1], ye[0])
        ax.set_aspect("equal", adjustable="box")
        ax.set_xlabel("x_rel (um)")
        ax.set_ylabel("y_rel (um)")
    ax.legend(loc="upper right", fontsize="x-small", framealpha=0.8).set_zorder(6)
    return ax


def _tracks(tracks, id):
    for pid, g in tracks.groupby(id, sort=False):
        yield pid, g


def trajectories(tracks, *, background=None, x="x_um", y="y_um", id="particle", um_per_px=None,
                 origin_um=(0.0, 0.0), max_tracks=200, view=None, ax=None, **line_kw):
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
    view : ComovingView, optional
        Tracks in its frame (``x_view_um, y_view_um``): its walls and cell outlines are
        drawn and the axes cropped to it.
    """
    if ax is None:
        if view is not None:
            size = _figsize(view.x_um[-1] - view.x_um[0], view.y_um[-1] - view.y_um[0], extra_in=(0.0, 0.9))
        elif background is not None and um_per_px is not None:
            size = _figsize(background.shape[1], background.shape[0], extra_in=(0.0, 0.9))
        else:
            size = (7, 3)
        ax = _axes(None, figsize=size)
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
    for _, g in _tracks(tracks[tracks[id].isin(keep)], id):
        ax.plot(g[x], g[y], **kw)
    if view is not None:
        return _view_frame(ax, view, color="#d62728")
    ax.set_xlabel(f"{x} (um)" if not x.endswith("_um") else x.replace("_um", " (um)"))
    ax.set_ylabel(f"{y} (um)" if not y.endswith("_um") else y.replace("_um", " (um)"))
    if background is not None:
        ax.set_aspect("equal", adjustable="box")
    else:
        ax.set_aspect("equal", adjustable="datalim")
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


def orbits(tracks, periods=None, *, x="x_gap_um", y="y_gap_um", id="particle", view=None, ax=None):
    """Trajectories of trapped tracers about the gap centre of a pair, labelled with periods.

    With ``view`` (a ComovingView, e.g. ``view.gap()``) the tracks are drawn in its frame
    over the median image of the pair, with the walls and the cells' outlines.
    """
    if view is not None:
        w, h = float(view.x_um[-1] - view.x_um[0]), float(view.y_um[-1] - view.y_um[0])
        ax = _axes(ax, figsize=_figsize(w, h, width_in=6.0, extra_in=(2.2, 0.9)))
        img = view.image
        finite = img[np.isfinite(img)]
        lo, hi = (np.percentile(finite, [0.5, 99.5]) if finite.size else (0, 1))
        ax.imshow(img, cmap="gray", extent=view.extent_um, vmin=lo, vmax=hi, alpha=0.6, zorder=1)
        tracks = view.tracks(tracks)
        x, y = "x_view_um", "y_view_um"
    else:
        ax = _axes(ax, figsize=(5, 4))
    period = {} if periods is None else dict(zip(periods["particle"], periods["period_s"]))
    for pid, g in _tracks(tracks.sort_values("frame") if "frame" in tracks else tracks, id):
        p = period.get(pid, np.nan)
        label = f"{pid}: T = {p * 1e3:.2f} ms" if np.isfinite(p) else None
        ax.plot(g[x], g[y], "-", lw=0.9, label=label, zorder=2)
    if view is not None:
        _view_frame(ax, view, color="k")
        if period:
            ax.legend(fontsize="x-small", loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)
        return ax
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


def flow_map(flow, *, min_count=3, streamlines=True, view=None, ax=None):
    """A binned co-moving velocity field (FlowMap): speed in colour, streamlines over it.

    The same figure as :func:`comoving_flow` (bins with fewer than ``min_count`` samples
    hatched, equal aspect, a figure sized to the map).
    """
    return comoving_flow(flow, view, min_count=min_count, streamlines=streamlines, ax=ax)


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


def background(image, *, walls=None, labels=None, detections=None, frame=None, mirrored=False, transposed=False,
               ax=None):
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
    transposed : bool
        The pipeline saw the video transposed (a channel running down the image, rows
        as x): said in the title.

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
    turned = [w for w, on in (("transposed: the channel runs down the video", transposed),
                                ("mirrored: flow towards -x" if not transposed else "mirrored: flow towards the top",
                                 mirrored)) if on]
    if turned:
        title += " (" + "; ".join(turned) + ")"
    ax.set_title(title, fontsize=8)
    ax.set_xlim(-0.5, n - 0.5)
    ax.set_ylim(m - 0.5, -0.5)
    ax.set_aspect("equal")
    ax.set_xlabel("x (px)")
    ax.set_ylabel("y (px)")
    return ax
