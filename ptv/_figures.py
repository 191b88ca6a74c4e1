"""The figures of one analysis, as PNG files (``Analysis.save`` writes them to DIR/figures/).

Orchestration only: what is drawn is in :mod:`ptv.plot`; this decides which figures a
scene has, their crops and bins, and their captions (which :mod:`ptv.report` prints).
"""

__all__ = ["save_figures"]

# bins of the flow maps (um): the whole view, and the gap of a pair (trapped tracers stay
# there for the whole video: finer bins are filled)
FLOW_BIN_UM = 1.0
GAP_BIN_UM = 0.5
MIN_COUNT = 3  # samples a bin needs to show a velocity


def save_figures(analysis, folder, *, dpi=120):
    """Draw the figures the scene of ``analysis`` has into ``folder`` (created).

    Returns ``{file name: caption}``, in the order a reader should see them.
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from ptv import plot

    folder.mkdir(parents=True, exist_ok=True)
    s = analysis.summary
    tracks, results = analysis.tracks, analysis.results
    view = results.get("view")
    saved = {}

    def save(ax, name, caption, title=None):
        if title:
            ax.set_title(title, fontsize="medium")
        ax.figure.savefig(folder / name, dpi=dpi)
        plt.close(ax.figure)
        saved[name] = caption

    pair = view is not None and view.kind == "pair"
    if view is not None:
        ax = plot.cell_view(view, tracks if len(tracks) else None)
        what = "pair" if pair else "cell"
        save(ax, "cell_view.png",
             f"The {what} as seen (Fig. 1a): the median of {view.n_frames} frames in the co-moving frame of the "
             f"{what} (the cells sharp, the tracers averaged out), the tracer trajectories in that frame on it, "
             "the channel walls (grey) and the cells' outlines (red).",
             title=f"the {what} in its co-moving frame, with the tracer trajectories")
        if len(tracks) and {"vx_mm_s", "vy_mm_s"} <= set(tracks.columns):
            flow = view.flow(tracks, bin_um=FLOW_BIN_UM)
            ax = plot.comoving_flow(flow, view, min_count=MIN_COUNT)
            save(ax, "flow_map.png",
                 f"Co-moving flow map (Figs. 1c and 3): PTV velocities relative to the {what}, binned in "
                 f"{FLOW_BIN_UM:g} um bins, speed in colour with streamlines; hatched bins hold fewer than "
                 f"{MIN_COUNT} samples.",
                 title=f"flow around the {what} in its co-moving frame")
            if pair:
                gap = view.gap()
                if gap is not None:
                    flow = gap.flow(tracks, bin_um=GAP_BIN_UM)
                    ax = plot.comoving_flow(flow, gap, min_count=MIN_COUNT, density=1.6)
                    save(ax, "gap_flow.png",
                         f"The flow between the two cells (Fig. 3): {GAP_BIN_UM:g} um bins; the two vortices "
                         "(the cross-section of the toroidal vortex trapped in the gap) turn in opposite senses "
                         "above and below the axis.",
                         title="the vortices between the cells")
    sig = results.get("sigmoid_fits")
    if sig:
        ax = plot.relative_velocity(tracks, sig)
        save(ax, "relative_velocity.png",
             "v_r,x(t) of the tracers passing the cell (Fig. 2b), each centred on its fitted transition, with the "
             "sigmoid fits (lines).",
             title="relative velocity of tracers passing the cell, with sigmoid fits")
    orbits = results.get("orbits")
    if orbits is not None and len(orbits):
        trapped = tracks[tracks["particle"].isin(orbits["particle"])]
        ok = orbits[orbits["success"]]
        gap = view.gap() if pair else None
        ax = plot.orbits(trapped, ok, view=gap)
        period = s.get("period_s")
        text = f"; T = {1e3 * period:.3g} ms (median of the orbits seen over half a turn)" if period else ""
        save(ax, "orbits.png",
             f"Orbits of the tracers trapped between the cells, with their periods{text}.",
             title="tracers trapped between the cells")
    law = results.get("period_law")
    if law is not None and law:
        ax = plot.period_law(law.d_um, law.T_s, law)
        save(ax, "period_law.png", "Orbit period T against the gap d_RBC, with the fitted law (Eq. 1).")
    if len(tracks):
        comoving = view is not None and "x_rel_um" in tracks and tracks["x_rel_um"].notna().any()
        if comoving:
            ax = plot.trajectories(view.tracks(tracks), x="x_view_um", y="y_view_um", view=view)
            title = "tracer trajectories in the co-moving frame"
        else:
            ax = plot.trajectories(tracks, background=analysis.background, um_per_px=s["um_per_px"])
            title = "tracer trajectories (lab frame)"
        save(ax, "trajectories.png", "The longest tracer trajectories" + (
            " in the co-moving frame, with the walls and the cells' outlines." if comoving
            else " in the lab frame, over the background image."), title=title)
    if len(analysis.cells):
        ax = plot.cell_positions(analysis.cells, fps=s["fps"])
        save(ax, "cells.png", "The cells' centroids along the channel against time.",
             title="cell positions")
    diagnostics = getattr(analysis, "diagnostics", None) or {}
    if diagnostics.get("image") is not None:
        save(plot.background(**diagnostics), "background.png",
             "What ptv found in the background: the background image with the channel walls, the channel mask, "
             "the cells' outlines of one frame and that frame's tracer detections.")
    return saved
