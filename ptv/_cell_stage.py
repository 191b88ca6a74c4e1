"""The pipeline's cell stage: background, walls, cells segmented chunk by chunk, and the tracer
detections on accepted cells (moved from ptv/pipeline.py)."""

import math

import numpy as np
import pandas as pd


def _accepted_labels(cell_table):
    """The ``(frame, label)`` pairs of the blobs accepted as cells."""
    if len(cell_table) == 0 or "label" not in cell_table:
        return set()
    return set(zip(cell_table["frame"].to_numpy(np.int64).tolist(), cell_table["label"].to_numpy(np.int64).tolist()))


def _on_accepted_cell(feats, cells, whole=None):
    """True for features whose nearest segmented blob (within the margin) is an accepted cell.

    ``cells``: the cell table, or its :func:`_accepted_labels` (computed once for many
    chunks of features): a feature on a cell's image (a positive near label; not its
    halo or the threshold's fringe beyond its image, negative) is on the cell.
    ``whole``: ``(frame, label)`` of blobs whose every pixel drops a feature (a
    defocused dark tracer's rings: no position in them is usable), negative or not.
    """
    near = feats["near_label"].fillna(0).to_numpy(np.int64)
    accepted = cells if isinstance(cells, set) else _accepted_labels(cells)
    if not accepted and not whole:
        return np.zeros(len(feats), bool)
    frames = feats["frame"].to_numpy(np.int64).tolist()
    on = np.fromiter(((f, l) in accepted for f, l in zip(frames, near.tolist())), bool, len(feats)) & (near > 0)
    if whole:
        on |= np.fromiter(((f, l) in whole for f, l in zip(frames, np.abs(near).tolist())), bool, len(feats)) & (near != 0)
    return on


def _off_cell_parts(features, accepted, whole=None):
    """The chunks' feature tables with rows to keep, ``[(table, keep)]``, and an empty table.

    ``keep`` is False for the features on an accepted cell or anywhere on a blob of
    ``whole`` (:func:`_on_accepted_cell`).
    Chunks without a kept row are let go; the empty table (zero rows, the columns
    without ``near_label``) is the first such chunk's, or None.  ``features`` is
    emptied.
    """
    parts, empty = [], None
    for i, f in enumerate(features):
        features[i] = None
        if len(f) == 0:
            continue
        keep = ~_on_accepted_cell(f, accepted, whole) if "near_label" in f else np.ones(len(f), bool)
        if keep.any():
            parts.append((f, keep))
        elif empty is None:
            empty = f.iloc[:0].drop(columns="near_label", errors="ignore")
    features.clear()
    return parts, empty


def _empty_cells():
    return pd.DataFrame({"frame": pd.Series(dtype=np.int64), "cell": pd.Series(dtype=np.int64),
                         "x": pd.Series(dtype=float), "y": pd.Series(dtype=float)})


def _motion(cell_table, acq):
    from ptv.track import cell_motion

    if len(cell_table) == 0:
        return pd.DataFrame(columns=["x0", "vx", "y0", "vy", "first_frame", "last_frame", "v_mm_s"])
    return cell_motion(cell_table, fps=acq.fps, um_per_px=acq.um_per_px)


def _cell_prior(motion):
    """First-step predictor: the velocity (px/frame) of the nearest cell in view, else none."""
    if len(motion) == 0:
        return None
    x0, vx = motion["x0"].to_numpy(), motion["vx"].to_numpy()
    vy = motion["vy"].to_numpy()
    lo, hi = motion["first_frame"].to_numpy(), motion["last_frame"].to_numpy()

    def prior(xy, frame):
        xc = x0 + vx * frame
        d = np.abs(xy[:, :1] - xc[None, :])
        d[:, (frame < lo) | (frame > hi)] = np.inf
        k = np.argmin(d, axis=1)
        ok = np.isfinite(d[np.arange(len(xy)), k])
        out = np.zeros_like(xy)
        out[ok, 0], out[ok, 1] = vx[k[ok]], vy[k[ok]]
        return out

    return prior


def _walls_out_of_view(motion, *, min_share=0.25, edge_level=0.25):
    """Whether the frame lies inside a channel whose walls are out of view, and cells pass.

    Things move over the whole height of the image (the occupancy of the four outermost
    rows at each edge reaches ``edge_level`` times that of the busiest row: inside a
    channel the flow reaches every row, beyond a wall nothing moves; the outermost row
    itself sees little, the detection's own border) and a cell-sized
    dark blob moves in at least ``min_share`` of the sampled frames (cells pass through
    the view; a few tracers alone do not make such blobs).
    """
    if motion is None or not motion.n_frames or motion.blob_frames < min_share * motion.n_frames:
        return False
    rows = np.asarray(motion.occupancy, float).mean(axis=1)
    if rows.size < 8 or not rows.max() > 0:
        return False
    edge = min(rows[:4].max(), rows[-4:].max())
    return bool(edge >= edge_level * rows.max())


class _CellStage:
    """Background model, channel walls and cell segmentation, fed chunk by chunk.

    The background is a temporal median over at most 200 frames spread over the video
    (read before the main pass); each frame's cells are segmented in the main pass and
    their pixels, grown by ``margin_px``, are masked for the tracer detector (tracers
    just outside a cell's surface are kept: candidates are masked, not the pixels the
    fit uses).  Outside the channel walls nothing is detected.
    """

    # 1 px beyond each cell's body (its mask opened by a disc of _cells.BODY_PX, without
    # the bumps of touching tracers): the thresholded mask already covers the dark rim
    # (0.5 um beyond the outline); benchmarks/bench_near_cells.py measures no rim
    # detection on the samples down to 0 px, and the tracers 1-2 um from a cell
    # recovered from 0.78 to 0.85 going from 2 px to 1 px (issue 4); the body alone (0 px):
    # the blob's body already reaches ~0.5 um beyond the cell's outline, and in-focus
    # recall 1-1.5 um from the outline on bench_robustness's baseline pair rose from 0.54
    # to 0.76 from 1 px to 0 px, link precision unchanged (0.996; issue 15)
    margin_px = 0.0
    min_area_um2 = 10.0
    min_travel_um = 2.0
    min_speed_mm_s = 0.2
    min_area_ratio = 0.6
    # a short track's blob under this fraction of the contrast of the cells seen longest is
    # no cell (see finish)
    min_contrast_ratio = 0.25
    min_wall_um = 1.0
    # with the walls out of view (cells looked for over the whole frame on the motion's
    # word alone) a cell must be advected through the view: followed over at least this
    # many frames and as far as its own size (the 1 um beads of tests/data/bulk-water.mov,
    # diffusing, gave a "cell" of 5 frames linked across bead clusters, 38 um apart)
    out_of_view = False
    out_of_view_min_frames = 20
    out_of_view_min_travel_um = 6.0

    def __init__(self, video, acq, walls=None):
        from ptv.detect import estimate_background, find_walls, motion_map

        self.acq = acq
        self.bg = estimate_background(video, n_frames=200)
        self.background = self.bg.image
        self.notes, self.warnings, self.motion = [], [], None
        self.d_range_um = None  # (lo, hi) when d_RBC is only bounded (the rear surface not seen)
        kw = dict(um_per_px=acq.um_per_px, channel_width_um=acq.channel_width_um, warn=False)
        if walls is None:
            # the background's edges; where two pairs look alike, the band where things
            # move in the background's frames decides (read only then)
            walls = find_walls(self.bg, frames=video, **kw)
            if not self._plausible(walls):
                # no walls in the background: the motion band, and whether cell-sized dark
                # blobs move (then the user is told to give the walls)
                px = 0.5 * self.min_area_um2 / acq.um_per_px**2
                self.motion = motion_map(video, self.bg, min_blob_px=px)
                retry = find_walls(self.bg, motion=self.motion, **kw)
                walls = retry if self._plausible(retry) or not walls else walls
        # walls are used only when they look like a straight channel along x of about the
        # stated width: a tilt of more than 5 degrees or a width 15% off is no channel
        # (beads on a slide give chance "walls"); the user's walls are taken as given
        self.walls_reason = walls.reason if not walls else (
            f"walls tilted {walls.tilt_deg:.1f} deg, width {walls.width_px:.1f} px")
        plausible = self._plausible(walls)
        self.found = walls
        self.walls = walls if plausible else None
        self.inside = walls.inside(self.bg.shape, margin_px=1.0) if plausible else None
        if plausible and walls.source == "motion":
            self.warnings.append(f"channel walls from the band where things move only (to about "
                                 f"{walls.uncertainty_px:.0f} px; none seen in the background); pass --walls "
                                 "TOP BOTTOM for exact ones")
        # red blood cells are analysed in a channel: without one, dark blobs are beads or
        # dirt, and no cell detection runs (the scene is tracers only)
        self.active = plausible
        if not plausible and self.motion is not None and self.motion.blob_frames:
            # the walls can be out of view only if the frame is no taller than the channel
            # is wide (a frame 168 um tall of beads diffusing on a slide is no view inside
            # a 12 um channel, however its blobs move)
            height_um = self.bg.shape[0] * acq.um_per_px
            fits = height_um <= 1.15 * (acq.channel_width_um or 12.0)
            if fits and _walls_out_of_view(self.motion):
                # the frame is inside the channel (things move over its whole height) and
                # cell-sized dark blobs move in most frames: the cells are detected over
                # the whole frame, its middle row taken for the channel axis (nose, rear
                # and the mirror symmetry of the shape class are measured about it)
                self.active = True
                self.out_of_view = True
                self.warnings.append(f"no channel walls in view: {self.walls_reason}; cells detected over the "
                                     f"whole frame (cell-sized dark blobs move in {self.motion.blob_frames} of "
                                     f"{self.motion.n_frames} sampled frames), the middle row taken for the "
                                     "channel axis (shape class and d_rbc_um assume it); pass --walls TOP BOTTOM")
            else:
                self.warnings.append(f"no channel walls found: {self.walls_reason}; pass --walls TOP BOTTOM "
                                     f"(cell-sized dark blobs move in {self.motion.blob_frames} of "
                                     f"{self.motion.n_frames} sampled frames)")
        # the model the cells are segmented on (a dim integer video's: de-quantized)
        from ptv.detect.cells.segment import cell_background

        self.cell_bg = cell_background(video, self.bg) if self.active else self.bg
        self._wall_delta, self._gain_px = self._wall_band() if plausible else (None, None)
        self.detections = []
        self.tracks = None
        self.defocused = set()  # (frame, label) of moving blobs too small for cells
        self.defocused_other_sign = set()  # the same, of the other sign than the cells' contrast
        self.cells_sign = 0.0  # the sign of the cells' contrast (> 0: darker than the background)

    # The band along each wall (px inside it, and everything beyond it) where the static
    # scene is taken out of the frames the tracer detector sees (:meth:`flatten`): a wall's
    # dark line and halo (ptv.synth's "line" walls: 2-5 px into the channel) in a spot's
    # fit window, which models a flat background, pulled the fit of a tracer within 1 um of
    # a wall onto the wall (2.3-4.4 px), where the channel mask dropped it, and the wall's
    # own candidate, 2 px away, suppressed the tracer's: on a bim-flow croissant video
    # (benchmarks/bench_track_loss.py) no tracer within 1 um of a wall was found (0 of
    # 1129 samples within 1 um of focus); with the band flattened, 1.00 within 1 px
    wall_band_px = 10.0

    def _wall_band(self):
        """The static scene's departure from the channel's level in the wall band (float32,
        0 elsewhere), and the channel core's pixels the frames' gain is measured on."""
        static = np.asarray(self.bg.image, np.float32)
        core = self.walls.inside(static.shape, margin_px=self.wall_band_px)
        if core.sum() < 16:
            return None, None
        # the channel's own level where the band is, column by column (the lamp's gradient
        # along the channel, vignetting: one level for the whole frame left a step between
        # the flattened band and the core, and false tracers along it: bench_robustness's
        # gradient-30 link precision 0.998 -> 0.751), smoothed over 15 columns
        from scipy.ndimage import uniform_filter1d

        col = np.where(core, static, np.nan)
        seen = core.any(axis=0)
        level = np.full(static.shape[1], float(np.median(static[core])), np.float32)
        if seen.any():
            med = np.nanmedian(col[:, seen], axis=0)
            level = np.interp(np.arange(static.shape[1]), np.flatnonzero(seen), med).astype(np.float32)
            level = uniform_filter1d(level, 15, mode="nearest")
        band = ~core
        ps, sg = getattr(self.bg, "pixel_sigma", None), getattr(self.bg, "sigma", None)
        if ps is not None and sg is not None:
            # only a static scene that is static: where the band's pixels inside the channel
            # are noisier over time than their level predicts (the median of the variance
            # ratio, averaged over ~1.5 px, over 1.2: an H.264 video's walls, whose block
            # artefacts change frame to frame) nothing is flattened (the croissant video:
            # 1.07; a 30-frame duct video: 1.01).  Flattened, those gave
            # false tracers (link precision 0.842 -> 0.708 on bench_robustness's h264-crf23);
            # flattening only the quiet pixels left steps between them (0.9998 -> 0.756 on
            # bench_track_loss's croissant video): all or nothing
            import cv2

            r2 = (np.asarray(ps, np.float32) / np.maximum(np.asarray(sg, np.float32), 1e-6)) ** 2
            r2 = cv2.GaussianBlur(r2, (0, 0), 1.5, borderType=cv2.BORDER_REFLECT)
            near_wall = band & self.walls.inside(static.shape, margin_px=0.0)
            if near_wall.any() and float(np.median(r2[near_wall])) > 1.2:
                return None, None
        delta = np.where(band, static - level[None, :], 0.0).astype(np.float32)
        idx = np.flatnonzero(core.ravel())[::7]
        return delta, (idx, np.maximum(static.ravel()[idx], 1e-6))

    def exposed_only(self, block):
        """``block`` with its frames that are no exposure of the scene (blank, or their
        level off the background's by over 2x: ``ptv.detect._background.exposed``) replaced
        by the background (no cells in them), and a bool array of those frames."""
        from ptv.detect._background import exposed

        if not hasattr(self, "_level"):
            self._level = float(np.median(self.bg.image[::4, ::4]))
        ok = exposed(block, self._level)
        if ok.all():
            return block, ~ok
        out = np.array(block, copy=True)
        bg = self.bg.image
        if np.issubdtype(out.dtype, np.integer):
            info = np.iinfo(out.dtype)
            bg = np.clip(np.rint(bg), info.min, info.max)
        out[~ok] = bg.astype(out.dtype)
        return out, ~ok

    def flatten(self, frames):
        """``frames`` (a block, or one frame) with the static scene of the wall band taken
        out (scaled by each frame's gain, its median ratio to the background in the channel's
        core), in their dtype (integers rounded and clipped); unchanged without walls."""
        if self._wall_delta is None or frames is None:
            return frames
        arr = np.asarray(frames)
        one = arr.ndim == 2
        arr = arr[None] if one else arr
        idx, ref = self._gain_px
        out = np.empty_like(arr)
        integer = np.issubdtype(arr.dtype, np.integer)
        lo, hi = (np.iinfo(arr.dtype).min, np.iinfo(arr.dtype).max) if integer else (None, None)
        for k in range(len(arr)):
            g = float(np.median(arr[k].ravel()[idx] / ref))
            v = arr[k].astype(np.float32) - (g if math.isfinite(g) and g > 0 else 1.0) * self._wall_delta
            out[k] = np.clip(np.rint(v), lo, hi) if integer else v
        return out[0] if one else out

    def _plausible(self, walls):
        um = self.acq.um_per_px
        return bool(walls) and (walls.source == "user" or (abs(walls.tilt_deg) <= 5.0 and (
            walls.um_per_px_from_width is None or abs(walls.um_per_px_from_width / um - 1) <= 0.15)))

    def walls_summary(self, n_cols, flow_direction):
        """``walls_px`` of summary.json, in the video's own columns (x = 0 its first column;
        for a channel running down the image, the walls' columns at row 0)."""
        walls = self.walls if self.walls is not None else self.found
        if walls and flow_direction in ("-x", "-y"):
            walls = walls.mirrored(n_cols)
        out = walls.summary()
        if self.walls is None and walls:  # found, but not taken
            out = {**{k: None for k in out}, "reason": f"not used: {self.walls_reason}"}
        return out

    def snapshot(self, video, cell_table, parts):
        """What figures/background.png draws: the background, the walls and channel mask,
        and one frame's cell outlines (its labels, segmented again) and tracer detections.

        The frame is the one with the most accepted cells (the middle one of those);
        without cells the middle frame.  One frame is read again: nothing of the pass
        is kept for this.
        """
        from ptv.detect import detect_cells

        n = len(video)
        if n == 0:
            return {}
        if len(cell_table):
            counts = cell_table.groupby("frame").size()
            best = counts[counts == counts.max()].index.to_numpy()
            k = int(best[len(best) // 2])
        else:
            k = n // 2
        labels = None
        if self.active:
            _, labels = detect_cells(np.asarray(video[k]), self.cell_bg, self.walls, frame_index=k,
                                     um_per_px=self.acq.um_per_px, flow_direction="+x")
        det = [f.loc[keep & (f["frame"].to_numpy() == k), ["x", "y"]] for f, keep in parts]
        det = pd.concat(det, ignore_index=True) if det else pd.DataFrame(columns=["x", "y"])
        return {"image": self.background, "walls": self.walls, "labels": labels, "detections": det,
                "frame": k, "mirrored": self.acq.flow_direction in ("-x", "-y"),
                "transposed": self.acq.flow_direction in ("+y", "-y")}

    def segment(self, start, block):
        """Segment the cells of a block: its cell detections, detection masks and near-label images.

        The masks exclude only what lies outside a plausible channel.  Cells are masked
        after the pass, once it is known which blobs are cells: ``near[k]`` holds, per
        pixel, the label of the blob within ``margin_px`` (0 where none), so that each
        tracer detection can be tied to the blob under it.  The detections are the
        caller's to keep (in ``detections``): this may run in a worker process.
        """
        from ptv.detect import detect_cells_block

        if not self.active:
            return None, [None] * len(block), None
        cells, _, near = detect_cells_block(block, self.cell_bg, self.walls, start=start, margin_px=self.margin_px,
                                            um_per_px=self.acq.um_per_px, flow_direction="+x")
        return cells, [self.inside] * len(block), near

    # blobs of at least this projected area are left out of the tracers' local mean (a red
    # cell's is 30-50 um^2; bright-field rings of tracers, segmented as blobs, 6-22 um^2,
    # which, left out, made their ring pixels significant: link precision 0.86)
    exclude_min_area_um2 = 25.0

    def exclusion(self, near, masks):
        """Per frame the pixels left out of the tracer detector's local mean: the cell-sized
        blobs of ``near`` and the pixels outside the channel (``masks``), or None."""
        min_px = self.exclude_min_area_um2 / self.acq.um_per_px**2
        out = []
        for k in range(len(near)):
            lab = np.abs(near[k])  # (a cell's halo has the negative of its label: left out too)
            counts = np.bincount(lab.ravel())
            big = counts >= min_px
            big[0] = False
            # a look-up table by label (np.isin sorted the frame's labels: 3x the time)
            ex = big[lab] if big.any() else np.zeros(lab.shape, bool)
            if masks[k] is not None:
                ex |= ~masks[k]
            out.append(ex)
        return out

    def core(self, diameter):
        """The channel without a band of max(8 px, 1.5 diameters) along the walls (or None)."""
        if self.inside is None:
            return None
        return self.walls.inside(self.bg.shape, margin_px=max(8.0, 1.5 * diameter))

    def finish(self, video=None):
        from ptv.track import finish_tracks

        if not self.active:
            self.notes.append(f"no channel walls found ({self.walls_reason}): tracers only, no cell detection")
        if not self.detections:
            self._warn_unseen(video)
            return _empty_cells(), []
        detections, self.detections = pd.concat(self.detections, ignore_index=True), []  # the chunks' let go
        self.tracks = finish_tracks(detections, um_per_px=self.acq.um_per_px,
                                    fps=self.acq.fps, flow_direction="+x",
                                    background=self.bg, walls=self.walls)
        summary = self.tracks.summary
        good = summary[summary["v_success"]]
        # A red blood cell in a capillary flow is big and moves: at least 10 um^2 in
        # projection (a cell is 30-50 um^2; a 1 um bead with its halo, 1-5 um^2), at
        # least min_speed_mm_s (cells in capillaries move at 0.5-10 mm/s; Brownian beads
        # and dirt at ~0) and at least 2 um along the channel while in view.  Dark blobs
        # that fail (beads, dirt, a cell stuck to the wall) are not analysed as cells.
        fps, um = self.acq.fps, self.acq.um_per_px
        area_um2 = self.tracks.cells.groupby("cell")["area"].median().reindex(good["cell"]).to_numpy() * um**2
        travel_um = np.abs(good["v_mm_s"].to_numpy()) * 1e3 * (good["last_frame"] - good["first_frame"]).to_numpy() / fps
        speed = np.abs(good["v_mm_s"].to_numpy())
        moving = (speed >= self.min_speed_mm_s) & (speed > 5 * good["v_stderr_mm_s"].to_numpy())
        blobs = int(np.count_nonzero(area_um2 >= 0.5 * self.min_area_um2))  # cell-sized, if small
        keep = (area_um2 >= self.min_area_um2) & (travel_um >= self.min_travel_um) & moving
        if self.walls is not None and not self.out_of_view and math.isfinite(getattr(self.walls, "width_px", math.nan)):
            # a red cell's centroid lies at least min_wall_um from a wall: its projection
            # is over 2 um across (a slipper, the narrowest, 3.3 um); a blob whose
            # centroid is nearer is the wall's line or blocks along it (H.264 at crf 25:
            # a "slipper" 0.4 um from the wall, 0.9 mm/s, against croissants at 3.0)
            half = 0.5 * float(self.walls.width_px) * um
            keep &= ~(np.abs(good["offset_y_um"].to_numpy(float)) > half - self.min_wall_um)  # (NaN: kept)
        if self.out_of_view:
            span = (good["last_frame"] - good["first_frame"]).to_numpy() + 1
            keep &= (span >= self.out_of_view_min_frames) & (travel_um >= self.out_of_view_min_travel_um)
        # The red cells of one video are alike in size (their volumes spread by ~13 %,
        # a croissant's and a slipper's outlines by less than 1.4x): a moving blob under
        # 0.6 of the largest one's area (on its complete frames) is no cell (the defocus
        # rings of tracers, 0.3-0.5 of a cell, moving with the plasma or trapped between
        # the cells)
        whole = self.tracks.cells[~self.tracks.cells["merged"] & ~self.tracks.cells["partial"]]
        area_whole = whole.groupby("cell")["area"].median().reindex(good["cell"]).to_numpy() * um**2
        area_whole = np.where(np.isfinite(area_whole), area_whole, area_um2)
        if keep.any():
            # the largest cell among the tracks seen whole in at least half as many frames
            # as the one seen longest: a cell merged with the blocks of a compressed video
            # for a few frames (H.264 at crf 28: 2,900 px against 1,200, a track of 8-18
            # frames against 500) is no reference, and the two cells were then dropped
            n_whole = whole.groupby("cell").size().reindex(good["cell"]).fillna(0).to_numpy(float)
            seen = keep & (n_whole >= 0.5 * float(np.max(n_whole[keep])))
            ref = float(np.max(area_whole[seen] if seen.any() else area_whole[keep]))
            small = area_whole < self.min_area_ratio * ref
            # a short track over 1 / min_area_ratio of that cell's area is no one cell
            # either (a cell with compression blocks or dirt joined to it; its frames'
            # tracer detections are dropped, as on a cell)
            large = keep & ~seen & (area_whole > ref / self.min_area_ratio)
            # nor a short track of a blob under a quarter of their contrast (H.264 at crf
            # 28: a streak of blocks 2.5 um wide along a wall, contrast 0.017 against the
            # cells' 0.16, area 1.1 times theirs, moving at half their speed)
            con = whole.groupby("cell")["contrast"].median().reindex(good["cell"]).to_numpy(float)
            con_ref = float(np.nanmedian(con[seen])) if seen.any() else float("nan")
            large |= keep & ~seen & (con < self.min_contrast_ratio * con_ref)
            # the blobs of the other sign than the cells' (bright among dark cells) are
            # kept apart (masked_whole): where the tracers have their sign they are the
            # tracers (fluorescence's, in focus, crowded in the gap into one blob)
            opposite = np.isfinite(con) & (np.sign(con) == -np.sign(con_ref))
            self.cells_sign = float(np.sign(con_ref)) if np.isfinite(con_ref) else 0.0
            if large.any():
                self.notes.append(f"{int(np.count_nonzero(large))} short tracks of moving dark blobs over "
                                  f"{1 / self.min_area_ratio:.3g} times the area, or under {self.min_contrast_ratio:g} "
                                  "of the contrast, of the cells seen longest not taken for cells (a cell joined by "
                                  "other dark blobs, compression blocks, dirt)")
                # their tracer detections are dropped, but not those on a blob of the other
                # sign at least a cell's size: that is no defocused tracer's bright centre
                # (0.3-0.5 of a cell) but the background's error where slow cells kept the
                # median dark (bench_foreign's few-photons at 180 frames, cells at 1 mm/s:
                # a bright blob of 0.94 of a cell over the gap for 60 frames, and the gap's
                # trapped tracers went with it: in-focus recall 0.806, theirs 0.53 in those
                # frames; tests/test_cells_bright_blob.py)
                mask = large & ~(opposite & ~small)
                self._set_aside(good["cell"][mask], opposite[mask])
                keep &= ~large
            if (keep & small).any():
                self.notes.append(f"{int(np.count_nonzero(keep & small))} moving dark blobs under "
                                  f"{self.min_area_ratio:g} of the largest cell's area not taken for cells "
                                  "(defocused tracers)")
                # a defocused tracer's rings give no usable position (the in-focus ones
                # are small spots, not cell-sized blobs): its detections are dropped, as
                # on a cell
                self._set_aside(good["cell"][keep & small], opposite[keep & small])
            keep &= ~small
        good = good[keep]
        if blobs and not len(good):
            self.warnings.append(f"no cells found: {blobs} cell-sized dark blobs tracked in the channel, none big "
                                 "and moving "
                                 f"like a red cell (>= {self.min_area_um2:g} um^2, >= {self.min_speed_mm_s:g} mm/s, "
                                 f">= {self.min_travel_um:g} um in view)")
        elif not len(good):
            self._warn_unseen(video)
        records = [{"cell": int(r.cell), "v_mm_s": float(r.v_mm_s), "shape": str(r.shape),
                    "confidence": float(r.confidence), "v_stderr_mm_s": float(r.v_stderr_mm_s)}
                   for r in good.itertuples()]
        cells = self.tracks.cells[self.tracks.cells["cell"].isin(good["cell"])].copy()
        if "edges" in cells and (cells["edges"] == "track mean").any():
            faint = sorted(int(c) for c in cells.loc[cells["edges"] == "track mean", "cell"].unique())
            self.warnings.append(f"cells {faint} too faint for an edge in one frame: their nose and tail are those of "
                                 "the mean profile along their straight-line motion (a steady cell assumed), and "
                                 "d_rbc_um rests on it: less certain than from cells seen in every frame")
        longest = self.longest_pair()
        if longest is not None:
            lead = int(longest["lead"])
            row = summary[summary["cell"] == lead]
            if len(row) and row["shape"].iloc[0] == "croissant" and row["rear_method"].iloc[0] == "outline (flat body)":
                self.notes.append("d_rbc_um ends at the rear outline of the leading croissant: its body's contrast is "
                                  "uniform along the axis (no hole of a cup behind it), so its concave rear outline is "
                                  "taken for its rear surface")
            if len(row) and row["shape"].iloc[0] == "croissant" and row["rear_method"].iloc[0] == "outline":
                # the rear surface of a croissant is the bottom of its dimple, inside the
                # outline; where it does not show (a dark rim only, no body contrast; a
                # compressed video's smoothing), d_RBC ends at the outline: a lower bound.
                # The rear surface lies between the rear outline and the nose: the gap is at
                # most the cell's axial length larger (not less the cup's front wall: on
                # ptv.bim's croissant the dimple's bottom is 2.3 um inside a 3.1 um length)
                d = self.gap_um()
                length = float(row["length_um"].iloc[0])
                if d is not None and math.isfinite(length):
                    hi = d + length
                    self.d_range_um = (d, hi)
                    self.warnings.append(
                        f"d_rbc_um {d:.2f} um ends at the outline of the leading croissant: its rear surface (the "
                        "bottom of its dimple) is not seen in this look; the true gap lies between "
                        f"{d:.2f} and {hi:.2f} um (the rear surface lies inside its {length:.1f} um axial length)")
                else:
                    self.warnings.append("d_rbc_um ends at the outline of the leading croissant, where no dimple was "
                                         "seen inside it: the gap may be larger, by up to the cell's axial length")
        return cells, records

    def _set_aside(self, cells, opposite):
        """Add the (frame, label) of the blobs ``cells`` (not cells) to the masked sets:
        ``defocused``, or ``defocused_other_sign`` where ``opposite`` (their contrast of
        the other sign than the cells')."""
        cells, opposite = np.asarray(cells), np.asarray(opposite, bool)
        for sel, target in ((~opposite, self.defocused), (opposite, self.defocused_other_sign)):
            rows = self.tracks.cells[self.tracks.cells["cell"].isin(cells[sel])]
            target |= set(zip(rows["frame"].to_numpy(np.int64).tolist(), rows["label"].to_numpy(np.int64).tolist()))

    def masked_whole(self, polarity):
        """The (frame, label) of the blobs whose every pixel drops a tracer detection:
        those set aside as no cells (defocused tracers' rings, cells joined by other
        blobs), but for those of the other sign than the cells' when the tracers have
        that sign (``polarity`` "bright" among dark cells: fluorescence, where the
        trapped tracers crowded in the gap were one bright blob; bench_foreign's
        fluorescence: 8.7 % of the in-focus tracers 1.5-3 um from the cells dropped in
        it, ``benchmarks/bench_cell_mask.py``).  In bright field a bright blob among dark
        cells and dark tracers is a defocused tracer's bright centre or a halo: masked
        (bench_robustness's tracers-rings: link precision 0.96 with, 0.64 without)."""
        tracer_sign = {"dark": 1.0, "bright": -1.0}.get(polarity, 0.0)
        if tracer_sign and tracer_sign == -self.cells_sign:
            return set(self.defocused)
        return self.defocused | self.defocused_other_sign

    def _warn_unseen(self, video):
        """With the cell stage active but no cell reported: warn when dark cell-sized blobs
        pass through the channel in the background's sampled frames (smoothed over a
        cell's scale: cells too faint for the segmentation show there)."""
        if not self.active or video is None:
            return
        from ptv.detect.cells.segment import moving_blobs

        um = self.acq.um_per_px
        ins = self.walls.inside(self.bg.shape, margin_px=3.0) if self.walls is not None else None
        n_blob, n_seen = moving_blobs(video, self.cell_bg, ins, min_area_px=self.min_area_um2 / um**2,
                                      smooth_px=max(1.0, 1.0 / um))
        # a cell passes the view in a fraction of the frames; a few frames with a blob
        # (a clump of tracers, dirt drifting) are no cells
        if n_seen and n_blob >= max(3, 0.2 * n_seen):
            self.warnings.append(f"no cells found, but dark cell-sized blobs pass through the channel in {n_blob} of "
                                 f"{n_seen} sampled frames (seen smoothed over 1 um): cells too faint or unlike "
                                 "what the segmentation finds?")

    def longest_pair(self):
        """The row of the pair seen longest (``trail, lead, n_frames, d_mean_um``, ...):
        the pair whose d_RBC, orbits and view summary.json gives; None without pairs."""
        if self.tracks is None or len(self.tracks.pairs) == 0:
            return None
        return self.tracks.pairs.sort_values("n_frames", ascending=False).iloc[0]

    def gap_um(self):
        """Mean interior gap d_RBC (um) of the pair seen longest, or None."""
        longest = self.longest_pair()
        if longest is None:
            return None
        d = float(longest["d_mean_um"])
        return d if math.isfinite(d) else None
