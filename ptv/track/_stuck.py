"""Tracks that do not move: dirt on the optics, a sensor's dead pixels, beads stuck to a wall.

Real footage has them (bright-field dust, a CMOS sensor's dead or hot pixels, tracers
stuck to the PDMS); they look like tracers in every frame, so the detector finds them
and the linker joins them into long tracks that say "the plasma is at rest here".
Where the channel's walls are found, the pipeline does not subtract the static
background before detection (along the walls it made false tracers), so they must be
told apart after linking: a track whose positions stay within a fraction of a pixel of
their median for many frames.

A tracer carried by the flow moves (near a wall, where the flow is slowest, still
~0.07 px per frame: 4 px over 60 frames); one that diffuses freely (a 250 nm bead in
plasma at 37 C, D ~ 1.5 um^2/s) spreads by ~0.6 px per axis over 60 frames at 9000
frames/s and 0.23 um/px (its positions' 90th-percentile distance from their median
~0.6-0.7 px), and by far more at lower frame rates.  A static object's positions
scatter only by its localization error (0.05-0.15 px on the stand-in footage's dust
and dead pixels).  So: at least ``min_frames`` detections, and the 90th percentile of
their distances from the median position within ``max_spread_px`` (or three times the
track's median ``ep`` for faint objects).  Other tracks that stay at such a site (nine
in ten of their positions within ``site_radius_px``: fragments of it, broken where a
tracer passed over the object, or a noisier stretch of it) are static too.

No library does this on tracks: trackpy's filters (``filter_stubs``, ``filter_clusters``)
act on length and appearance, not on motion, so it is written here.
"""

import numpy as np
import pandas as pd

__all__ = ["recurring_sites", "stuck_rows", "stuck_tracks"]


def _wanders(xy, segments=4):
    """Whether a track's positions ``xy`` (n, 2, in frame order) drift more than its own
    jitter allows a static object.

    A static object's positions scatter about one point: the means of the track's
    quarters differ by ~sigma sqrt(2 / k) (k positions each, sigma its localization
    error, from the frame-to-frame differences, robustly).  A diffusing bead's quarters
    differ by its walk over a quarter of the track, many times more (x 18 at 60
    frames), and the four agreeing by chance is rare (measured: 0 of 1000 beads
    diffusing at D = 1.5 um^2/s, 9000 frames/s, over 60-200 frames).  Five standard
    errors (six pairs of quarters) and a floor of 0.03 px.
    """
    k = len(xy) // segments
    sigma = np.median(np.abs(np.diff(xy, axis=0)), axis=0) / 0.6745 / np.sqrt(2.0)
    means = np.array([xy[i * k:(i + 1) * k].mean(0) for i in range(segments)])
    spread = means.max(0) - means.min(0)
    return bool(np.any(spread > 5.0 * sigma * np.sqrt(2.0 / k) + 0.03))


def track_spread(tracks, max_spread_px):
    """Per track (indexed by ``particle``, in order of first appearance): ``n`` positions,
    ``x, y`` its median position, ``p90`` the 90th percentile of the distances from it
    and ``limit``, the spread a static object may have: ``max_spread_px`` or three
    times the track's median ``ep`` (when ``tracks`` has it), whichever is larger."""
    cols = ["particle", "x", "y"] + (["ep"] if "ep" in tracks else [])
    t = tracks[cols]
    g = t.groupby("particle", sort=False)
    centre = g[["x", "y"]].median()  # each track's median position
    med = centre.reindex(t["particle"].to_numpy())
    dist = np.hypot(t["x"].to_numpy() - med["x"].to_numpy(), t["y"].to_numpy() - med["y"].to_numpy())
    per = pd.DataFrame({"particle": t["particle"].to_numpy(), "d": dist}).groupby("particle", sort=False)["d"]
    stats = pd.DataFrame({"n": per.size(), "p90": per.quantile(0.9)})
    stats[["x", "y"]] = centre
    limit = np.full(len(stats), float(max_spread_px))
    if "ep" in t:
        ep = g["ep"].median().reindex(stats.index).to_numpy(float)
        limit = np.where(np.isfinite(ep), np.maximum(limit, 3.0 * ep), limit)
    stats["limit"] = limit
    return stats


def stuck_tracks(tracks, *, min_frames=60, max_spread_px=0.4, site_radius_px=0.7):
    """Ids of the tracks that do not move, and the sites they sit at.

    Parameters
    ----------
    tracks : DataFrame
        ``particle, frame, x, y`` (px), optionally ``ep`` (px).
    min_frames : int
        Detections a track needs to be judged static on its own.
    max_spread_px : float
        The 90th percentile of a static track's distances from its median position is
        below this, or below three times its median ``ep`` (px).
    site_radius_px : float
        Other tracks with nine in ten of their positions within this of a static
        track's median position are static as well.

    Returns
    -------
    ids : ndarray of int
        The static tracks' ids.
    sites : (k, 2) ndarray
        Median (x, y) of the static tracks that were long enough to be judged alone.
    """
    empty = (np.empty(0, np.int64), np.empty((0, 2)))
    if not len(tracks):
        return empty
    t = tracks[["particle", "x", "y"]]
    stats = track_spread(tracks, max_spread_px)
    limit = stats["limit"].to_numpy()
    static = (stats["n"].to_numpy() >= min_frames) & (stats["p90"].to_numpy() <= limit)
    if static.any():
        # the candidates' rows gathered once, in frame order per track
        cand = tracks.loc[tracks["particle"].isin(stats.index[static]), ["particle", "frame", "x", "y"]]
        cand = cand.sort_values(["particle", "frame"])
        moving = {pid: _wanders(g[["x", "y"]].to_numpy(float)) for pid, g in cand.groupby("particle", sort=False)}
        static[static] = [not moving[pid] for pid in stats.index[static]]
    sites = stats.loc[static, ["x", "y"]].to_numpy(float)
    ids = set(stats.index[static].tolist())
    if len(sites):
        from scipy.spatial import cKDTree

        rest = stats.index[~static]
        if len(rest):
            rows = t["particle"].isin(rest).to_numpy()
            d, _ = cKDTree(sites).query(t.loc[rows, ["x", "y"]].to_numpy(float))
            # nine in ten positions at the site (a tracer passing over it is at the site
            # for a few frames of its track only)
            near = pd.Series(d).groupby(t.loc[rows, "particle"].to_numpy()).quantile(0.9) <= site_radius_px
            ids.update(near.index[near.to_numpy()].tolist())
    return np.array(sorted(ids), np.int64), sites


def recurring_sites(tracks, *, bin_px=0.5, min_share=0.5, min_frames=60, min_span=0.5):
    """Points where detections recur through the video, whatever tracks they are in.

    A static object whose image the detector fits at one of two or three points (a speck
    wider than a tracer, fitted as one spot on either of its lobes or as two by the
    close-pair split: bench_foreign's dust-10, 0.8 px apart) makes tracks that jump
    between them, broken wherever a cell passes over it: none is long and still enough
    for :func:`stuck_tracks` (on dust-10 one speck gave 30 tracks of 2-105 frames, 400
    false positions in 540 frames).  Its point is occupied in most frames of the video,
    which the flow's tracers are not: the slowest (0.07 px per frame, near a wall) stay
    ~20 frames in a 1.5 px square, so a stream of them along one line occupies it for a
    third of the frames when they run 5 px apart, half at 3 px (their images then
    nearly touch).  So: the frames with a detection in each 3 x 3 block of ``bin_px``
    bins (1.5 px), counted once per frame, and a site where they number at least
    ``min_share`` of the video's frames (and ``min_frames``) spread over ``min_span`` of it
    (beads released together and diffusing stay there for their first frames only);
    each site at the mean of its block's detections, a block counted once (the local
    maximum of its neighbourhood).

    Returns ``(k, 2)`` site positions (x, y).
    """
    if not len(tracks):
        return np.empty((0, 2))
    f = tracks["frame"].to_numpy(np.int64)
    n_frames = int(f.max() - f.min() + 1)
    need = max(int(min_frames), int(np.ceil(min_share * n_frames)))
    if n_frames < need:
        return np.empty((0, 2))
    xy = tracks[["x", "y"]].to_numpy(float)
    ok = np.isfinite(xy).all(axis=1)
    f, xy = f[ok], xy[ok]
    ib = np.floor(xy / bin_px).astype(np.int64)
    # each detection in the 9 blocks it belongs to (its bin and the 8 around, as block centres)
    d = np.array([(a, b) for a in (-1, 0, 1) for b in (-1, 0, 1)], np.int64)
    bx = (ib[:, 0][:, None] + d[None, :, 0]).ravel()
    by = (ib[:, 1][:, None] + d[None, :, 1]).ravel()
    ff = np.repeat(f, len(d))
    key = pd.DataFrame({"bx": bx, "by": by, "f": ff}).drop_duplicates()
    g = key.groupby(["bx", "by"])["f"]
    stats = pd.DataFrame({"n": g.size(), "lo": g.min(), "hi": g.max()})
    stats = stats[(stats["n"] >= need) & (stats["hi"] - stats["lo"] + 1 >= min_span * n_frames)]
    if not len(stats):
        return np.empty((0, 2))
    # one site per neighbourhood: the blocks whose count is the largest within 1 bin
    n_at = stats["n"].to_dict()
    best = []
    for (cx, cy), n in n_at.items():
        if all(n_at.get((cx + a, cy + b), -1) <= n for a, b in d if (a, b) != (0, 0)) and not any(
                (cx + a, cy + b) in best for a, b in d):
            best.append((cx, cy))
    sites = []
    for cx, cy in best:
        inside = (np.abs(ib[:, 0] - cx) <= 1) & (np.abs(ib[:, 1] - cy) <= 1)
        sites.append(xy[inside].mean(axis=0))
    return np.array(sites, float)


def stuck_rows(tracks, *, site_radius_px=0.7, recurring_radius_px=1.0, **kw):
    """Rows of ``tracks`` that are static objects: the stuck tracks' rows and every other
    detection within ``site_radius_px`` of a stuck track's site (there the object and a
    tracer passing over it cannot be told apart, and a track that takes the object's
    detection for a frame makes a false link), and every detection within
    ``recurring_radius_px`` of a :func:`recurring_sites` point (an object fitted at
    points up to 0.8 px apart).

    Returns ``(mask, n_tracks)``: a boolean row mask and the number of stuck tracks
    (with those of a recurring site: nine in ten of their positions within its radius).
    """
    from scipy.spatial import cKDTree

    ids, sites = stuck_tracks(tracks, site_radius_px=site_radius_px, **kw)
    mask = tracks["particle"].isin(ids).to_numpy().copy()
    xy = tracks[["x", "y"]].to_numpy(float)
    if len(sites):
        d, _ = cKDTree(sites).query(xy)
        mask |= d <= site_radius_px
    n = len(ids)
    more = recurring_sites(tracks)
    if len(more) and len(sites):  # (the stuck tracks' own sites are cleared above)
        d, _ = cKDTree(sites).query(more)
        more = more[d > recurring_radius_px]
    if len(more):
        d, _ = cKDTree(more).query(xy)
        at = d <= recurring_radius_px
        # the tracks that were the object (nine in ten positions there), counted as stuck
        share = pd.Series(at).groupby(tracks["particle"].to_numpy()).mean()
        n += int(((share >= 0.9) & ~share.index.isin(ids)).sum())
        mask |= at
    return mask, n
