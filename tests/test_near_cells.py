"""Tracers next to a cell's surface are kept; the cell's dark rim gives no detections.

Scenes drawn here (as in test_cells_detect: 5x oversampled, pixel-integrated): an
elliptic cell with a dark rim line over a grey body between two channel walls, and
dark tracer spots placed on the outward normal of the outline at known distances, so
that the distance of each tracer from the outline is exact.  Detection runs the way
``ptv.analyze_video`` does it: ``detect_cells_block`` with the pipeline's margin for
the near-label images, ``locate_block`` over the channel, then the on-cell filter.
"""

import sys

import numpy as np
import pytest
from scipy import ndimage, spatial

from ptv.detect import find_walls, locate_block
from ptv.detect._background import Background
from ptv.detect.cells import BODY_PX, cell_bodies, detect_cells_block, near_labels
from ptv._cell_stage import _CellStage, _on_accepted_cell

OS = 5
ROWS, COLS = 64, 240
AXIS = (ROWS - 1) / 2
LEVEL = 150.0
NOISE = 2.0
UM_PER_PX = 0.25
SPOT_SIGMA = 0.6  # px: an in-focus 250 nm tracer at 60x (the samples' sigma_px is 0.5-0.7)
CELLS = ((70.0, 10.0, 18.0), (170.0, 10.0, 18.0))  # (x centre, semi-axis x, semi-axis y), px
DISTANCES_UM = (1.25, 1.75, 2.5)


def _background_image():
    y = np.arange(ROWS)[:, None]
    d = np.abs(y - AXIS) - 26.0 + 0 * np.arange(COLS)[None, :]
    level = np.where(d > 0, 0.85, 1.0) * LEVEL
    return level * (1 - 0.5 * np.exp(-0.5 * (d / 1.3) ** 2))


def _cells_contrast():
    fy = (np.arange(ROWS * OS) + 0.5) / OS - 0.5
    fx = (np.arange(COLS * OS) + 0.5) / OS - 0.5
    X, Y = np.meshgrid(fx, fy)
    inside = np.zeros(X.shape, bool)
    for xc, a, b in CELLS:
        inside |= ((X - xc) / a) ** 2 + ((Y - AXIS) / b) ** 2 <= 1
    d_edge = np.where(inside, ndimage.distance_transform_edt(inside), ndimage.distance_transform_edt(~inside)) / OS
    c = 0.2 * inside + 0.4 * np.exp(-0.5 * d_edge**2)
    return np.clip(c, 0, 0.95).reshape(ROWS, OS, COLS, OS).mean(axis=(1, 3))


def _tracers(rng, n_per_cell):
    """Spot centres (px) on the outward normals of the cells' outlines, and their distances (um)."""
    xy, dist = [], []
    for xc, a, b in CELLS:
        # anywhere around the outline, but at least 1.5 um (6 px) from the walls (26 px
        # from the axis): the walls' dark lines hide tracers on their own
        t = rng.uniform(0, 2 * np.pi, 8 * n_per_cell)
        d_um = rng.choice(DISTANCES_UM, t.size)
        px, py = a * np.cos(t), b * np.sin(t)
        nx, ny = b * np.cos(t), a * np.sin(t)  # outward normal of the ellipse at (px, py)
        nrm = np.hypot(nx, ny)
        p = np.column_stack([xc + px + nx / nrm * d_um / UM_PER_PX, AXIS + py + ny / nrm * d_um / UM_PER_PX])
        ok = np.abs(p[:, 1] - AXIS) <= 20.0
        xy.append(p[ok][:n_per_cell])
        dist.append(d_um[ok][:n_per_cell])
    return np.concatenate(xy), np.concatenate(dist)


def _frame(bg, cells, spots, rng):
    """One frame: the cells, and dark Gaussian spots (peak contrast 0.6) at ``spots``."""
    y, x = np.mgrid[0:ROWS, 0:COLS]
    c = cells.copy()
    for sx, sy in spots:
        c = 1 - (1 - c) * (1 - 0.6 * np.exp(-((x - sx) ** 2 + (y - sy) ** 2) / (2 * SPOT_SIGMA**2)))
    f = bg * (1 - c) + rng.normal(0, NOISE, bg.shape)
    return np.clip(np.rint(f), 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(4)
    bg = _background_image()
    cells = _cells_contrast()
    frames, truth = [], []
    for k in range(12):
        # 6 tracers per cell and frame, at least 4 px apart (separate spots)
        while True:
            xy, d = _tracers(rng, 6)
            if len(xy) == 12 and spatial.cKDTree(xy).query(xy, k=2)[0][:, 1].min() > 4.0:
                break
        frames.append(_frame(bg, cells, xy, rng))
        truth.append(np.column_stack([np.full(len(xy), k), xy, d]))
    model = Background(image=bg.astype(np.float32), sigma=np.full(bg.shape, NOISE, np.float32),
                       frames_used=np.arange(1))
    walls = find_walls(model, um_per_px=UM_PER_PX, channel_width_um=52 * UM_PER_PX, warn=False)
    return np.array(frames), model, walls, np.concatenate(truth)


def _detect(scene, body_px):
    frames, model, walls, _ = scene
    cells, _, near = detect_cells_block(frames, model, walls, margin_px=_CellStage.margin_px, body_px=body_px,
                                        um_per_px=UM_PER_PX, flow_direction="+x")
    inside = walls.inside(frames.shape[1:], margin_px=1.0)
    feats, _, _ = locate_block(frames, 5, polarity="dark", mask=inside, sigma=SPOT_SIGMA, near=near)
    return cells, feats[~_on_accepted_cell(feats, cells)]


def _recall_and_false(feats, truth):
    found = np.zeros(len(truth), bool)
    false = 0
    for k in np.unique(truth[:, 0]):
        t = truth[truth[:, 0] == k]
        f = feats[feats["frame"] == k][["x", "y"]].to_numpy()
        if len(f) == 0:
            continue
        found[truth[:, 0] == k] = spatial.cKDTree(f).query(t[:, 1:3])[0] <= 1.0
        false += int(np.count_nonzero(spatial.cKDTree(t[:, 1:3]).query(f)[0] > 1.0))
    return found, false


def test_tracers_next_to_a_cell_are_kept_and_its_rim_gives_none(scene):
    truth = scene[3]
    cells, feats = _detect(scene, BODY_PX)
    # both cells found in every frame (a tracer on the axis next to a rim can make the
    # cell split in two parts: more rows, each an accepted cell)
    assert all((np.abs(cells.x[cells.frame == k].to_numpy()[:, None] - [70, 170]) < 15).any(0).all()
               for k in range(len(scene[0])))
    found, false = _recall_and_false(feats, truth)
    d = truth[:, 3]
    # The rim line (1 px sigma, 0.4) and the mask's threshold reach ~2.5 px (0.6 um)
    # beyond the outline, the margin 1 px more: a spot 1.75 um (7 px) or more from the
    # outline lies 3.5 px beyond the masked zone.  Alone (no cell) such spots, at SNR
    # 0.6 * 150 / 2 = 45, are all found (the test below finds every one of them with
    # the filter off); the ~100 here may lose a few whose bump is wider than the disc
    # (this seed: 0.95): 0.9 leaves 2 binomial sd (0.022 for 98 at 0.95) for changes
    # of the scene's noise, while the masks as segmented give 0.6 (test below).
    far = d >= 1.75
    assert found[far].mean() >= 0.9, found[far].mean()
    # No detection that is not a tracer: the rim and the body give none (every spot
    # here is a tracer or a cell, so any detection > 1 px from a tracer is on a cell).
    assert false == 0


def test_without_the_body_opening_the_bumps_hide_the_tracers(scene, monkeypatch):
    """The same scene with the mask as segmented (body_px=0), and with no filter."""
    import ptv.detect.cells.detect as cells_detect

    truth = scene[3]
    far = truth[:, 3] >= 1.75
    # the cell's image alone (no opening) keeps them too: a bump's own pixels are the
    # spot's, whose contrast reaches the cell's only in its core (this seed: 0.97)
    # (at half the peak: the default, a quarter, takes a touching spot's core into the
    # cell's image, this seed 0.60; see _IMAGE_FRACTION for why the default is lower)
    with monkeypatch.context() as m:
        m.setattr(cells_detect, "_IMAGE_FRACTION", 0.5)
        image_only, _ = _recall_and_false(_detect(scene, 0.0)[1], truth)
    assert image_only[far].mean() >= 0.9, image_only[far].mean()
    # the bumps grown over touching spots hide those spots: the test above fails on
    # the masks as segmented (the threshold's label, no opening; this seed: 0.37 at
    # 1.75 um, 0.84 at 2.5 um, 0.6 of all; 0.75 is more than 3 binomial sd, 0.05, above)
    with monkeypatch.context() as m:
        m.setattr(cells_detect, "_IMAGE_FRACTION", 0.0)
        old, _ = _recall_and_false(_detect(scene, 0.0)[1], truth)
    assert old[far].mean() < 0.75, old[far].mean()
    # the detector itself finds every spot of the scene, on the rim or not, but those
    # squeezed between a wall's dark line and a cell's rim: the bright gaps on either
    # side of such a spot read as the centre of a defocus ring whose point it would be
    # (ptv.detect._rings._ring_fragments, issue 15's ring points: link precision on
    # bench_robustness's tracers-rings 0.795 -> 0.966); this seed: 3 of 144, each 8.6 px
    # from a wall (1.75 um from the rim).  A known cost, left for a ring rule that tells
    # a ring from two parallel lines.  What the on-cell filter drops is all else it loses.
    monkeypatch.setattr(sys.modules[__name__], "_on_accepted_cell", lambda f, c: np.zeros(len(f), bool))
    every, false = _recall_and_false(_detect(scene, BODY_PX)[1], truth)
    wall_gap = np.abs(np.abs(truth[:, 2] - AXIS) - 26.0) <= 9.0  # within 9 px of a wall's line
    assert every[~wall_gap].all()
    # this seed: 19 of the 22 within 9 px of a wall found; 0.85 allows no more than those 3 lost
    assert every[wall_gap].mean() >= 0.85, every[wall_gap].mean()
    assert false > 100  # the rims' detections, which the filter removes


def test_cell_bodies_removes_a_bump_and_keeps_the_body():
    lab = np.zeros((40, 60), np.int32)
    yy, xx = np.mgrid[0:40, 0:60]
    body = ((xx - 30) / 14.0) ** 2 + ((yy - 20) / 10.0) ** 2 <= 1
    bump = (xx - 30) ** 2 + (yy - 31) ** 2 <= 2.5**2  # a spot of radius 2.5 px on the outline
    lab[body | bump] = 1
    part = (xx + 4) ** 2 + (yy - 20) ** 2 <= 8**2  # a cell cut by the image border: 5 px of it in view
    lab[part] = 2
    out = cell_bodies(lab, 3)
    # the bump is removed (a disc of radius 3 does not fit into a bump of radius 2.5)
    # except for the fillets where it joins the body: discs inside the body cover them
    # up to 1 px outside its outline (a disc of radius 3 in the ellipse, moved 1 px
    # outwards, still has most of its area inside the ellipse or the bump)
    outside = ndimage.distance_transform_edt(~body)
    assert not (out[bump & (outside > 1.0)] == 1).any()
    # the body's pixels are kept: a disc of radius 3 fits around each of them, the
    # ellipse's curvature radius being >= 10^2 / 14 = 7.1 px > 3, except for lone
    # pixels of the digitized outline (the two tips on the long axis: one pixel each)
    lost = body & (out != 1)
    assert lost.sum() <= 2 and (ndimage.distance_transform_edt(body)[lost] <= 1.0).all()
    # the partial cell is only 5 px wide in view (a disc of diameter 7 does not fit in
    # it: opened as it is, it would vanish) but keeps its pixels, continued beyond the
    # border; the few it loses are digitization corners on its outline (the tip of the
    # arc, the ends of the border chord), within 1 px of the background
    lost = part & (out != 2)
    assert lost.sum() <= 0.2 * part.sum()
    assert (ndimage.distance_transform_edt(part)[lost] <= 1.0).all()
    assert lab[bump & ~body].all()  # the caller's array is not changed
    # near labels measured from the body: a pixel 2 px beyond the bump's tip (row 33) is near the mask, 5 px from the body
    assert near_labels(lab, 2.0)[35, 30] == 1
    assert near_labels(lab, 2.0, body_px=3)[35, 30] == 0
    assert near_labels(lab, 2.0, body_px=3)[31, 30] == 1  # 1 px beyond the body: near


# --- the cell's image, not the threshold's reach (issue 15) --------------------------
# A cell whose rim's tail reaches far into the plasma (the rim line 2.5 px sigma: a
# defocused edge, or tests/_foreign.py's rim at the sides, 0.5 um): the segmentation's
# threshold (5 sigma, contrast floor 1.5 %) follows the tail to ~6.5 px (0.4 exp(-d^2 /
# 2 2.5^2) = 0.015 at d = 6.4 px), while the cell's image (contrast >= half its peak)
# ends ~2 px beyond the outline and the tracers' footprint 2 px further.
WIDE = dict(rim=0.4, rim_px=2.5)
WIDE_D_PX = 5.5  # the spots' centres beyond the outline: past the image and footprint, inside the threshold's reach


def _wide_cell():
    """(contrast, inside): one elliptic cell with a wide rim, and its true silhouette (px grid)."""
    fy = (np.arange(ROWS * OS) + 0.5) / OS - 0.5
    fx = (np.arange(COLS * OS) + 0.5) / OS - 0.5
    X, Y = np.meshgrid(fx, fy)
    xc, a, b = CELLS[0]
    inside = ((X - xc) / a) ** 2 + ((Y - AXIS) / b) ** 2 <= 1
    d_edge = np.where(inside, ndimage.distance_transform_edt(inside), ndimage.distance_transform_edt(~inside)) / OS
    c = 0.2 * inside + WIDE["rim"] * np.exp(-0.5 * (d_edge / WIDE["rim_px"]) ** 2)
    mean = np.clip(c, 0, 0.95).reshape(ROWS, OS, COLS, OS).mean(axis=(1, 3))
    return mean, inside.reshape(ROWS, OS, COLS, OS).mean(axis=(1, 3)) > 0.5


@pytest.fixture(scope="module")
def wide_scene():
    rng = np.random.default_rng(5)
    bg = _background_image()
    cell, inside = _wide_cell()
    xc, a, b = CELLS[0]
    frames, truth = [], []
    for k in range(8):
        t = rng.uniform(0, 2 * np.pi, 40)
        px, py = a * np.cos(t), b * np.sin(t)
        nx, ny = b * np.cos(t), a * np.sin(t)
        nrm = np.hypot(nx, ny)
        xy = np.column_stack([xc + px + nx / nrm * WIDE_D_PX, AXIS + py + ny / nrm * WIDE_D_PX])
        xy = xy[np.abs(xy[:, 1] - AXIS) <= 18.0]  # away from the walls' lines
        keep = [0]
        for i in range(1, len(xy)):
            if np.hypot(*(xy[keep] - xy[i]).T).min() > 5.0 and len(keep) < 6:
                keep.append(i)
        xy = xy[keep]
        frames.append(_frame(bg, cell, xy, rng))
        truth.append(np.column_stack([np.full(len(xy), k), xy, np.full(len(xy), WIDE_D_PX * UM_PER_PX)]))
    model = Background(image=bg.astype(np.float32), sigma=np.full(bg.shape, NOISE, np.float32),
                       frames_used=np.arange(1))
    walls = find_walls(model, um_per_px=UM_PER_PX, channel_width_um=52 * UM_PER_PX, warn=False)
    return np.array(frames), model, walls, np.concatenate(truth), inside


def test_the_mask_is_the_cells_image_not_the_thresholds_reach(wide_scene, monkeypatch):
    import ptv.detect.cells.detect as cells_detect

    frames, model, walls, truth, inside = wide_scene
    beyond = ndimage.distance_transform_edt(~inside)  # px from the true silhouette
    reach, kept = {}, {}
    # the mechanism at half the peak (the default is a quarter: a cell seen through a
    # shallow depth of field keeps its faint part in its image, at the cost of most of
    # this gain on a wide rim's tail; _IMAGE_FRACTION), and the default between the two
    half, default = 0.5, cells_detect._IMAGE_FRACTION
    for frac in (0.0, half, default):
        monkeypatch.setattr(cells_detect, "_IMAGE_FRACTION", frac)
        _, _, near = detect_cells_block(frames, model, walls, margin_px=_CellStage.margin_px, body_px=BODY_PX,
                                        um_per_px=UM_PER_PX, flow_direction="+x")
        reach[frac] = max(float(beyond[near[k] > 0].max()) for k in range(len(frames)))
        # the whole silhouette stays masked but for its outermost pixel (digitization)
        assert all((near[k][inside & (ndimage.distance_transform_edt(inside) > 1.0)] > 0).all()
                   for k in range(len(frames)))
        found, false = _recall_and_false(_detect(wide_scene[:4], BODY_PX)[1], truth)
        kept[frac] = found.mean()
        # no detection on the cell or its rim's tail in either case (every spot drawn is
        # a tracer, so a detection > 1 px from all of them lies on the cell)
        assert false == 0, (frac, false)
    # the threshold's label reaches the tail (6.4 px for the contrast floor, smoothed
    # over 1 px and opened: 9 px on this seed); the image: half the peak (~0.55) at 1.9
    # px, the smoothing (1 px) and the spots' footprint (2 px) -> ~4.5 px, 5.0 on the
    # pixel grid on this seed: it must stay short of the spots' 5.5 px
    assert reach[0.0] > 7.0, reach
    assert reach[half] < WIDE_D_PX, reach
    assert reach[half] <= reach[default] <= reach[0.0], reach
    # the spots at 5.5 px (1.4 um), all dropped by the threshold's label (0.0 on this
    # seed), are kept now (0.96 of 48): each alone at SNR 45 is always found, 0.9
    # leaves room for the few whose rounded centre falls on the image's last pixel
    assert kept[0.0] < 0.5, kept
    assert kept[half] >= 0.9, kept
    assert kept[0.0] <= kept[default] <= kept[half], kept


def test_a_cluster_of_bright_tracers_masks_nothing_a_bright_cell_stays_whole(monkeypatch):
    """A blob without a dark part (bench_foreign's fluorescence: the trapped tracers' bright
    spots in the gap, segmented as one blob of 290-490 px and set aside as no cell) gave
    its whole label to the near-label image, and its tracers were dropped (8.7 % of the
    in-focus tracers 1.5-3 um from the cells, benchmarks/bench_cell_mask.py); its image,
    the spots' cores, does not survive the body's opening.  A bright cell keeps its body."""
    import ptv.detect.cells.detect as cells_detect
    from ptv.detect.cells.masks import _near_from_parts

    yy, xx = np.mgrid[0:60, 0:60]
    rng = np.random.default_rng(2)
    centres = [(30 + 9 * np.cos(t), 30 + 9 * np.sin(t)) for t in np.linspace(0, 2 * np.pi, 7)[:-1]] + [(30, 30)]
    cluster = -sum(0.6 * np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / (2 * 0.8**2)) for cx, cy in centres)
    disc = -0.3 / (1 + np.exp(np.hypot(xx - 30, yy - 30) - 14.0))  # a bright cell, radius 14 px
    blob = np.hypot(xx - 30, yy - 30) <= 14.0  # the component the segmentation gives either
    by, bx = np.nonzero(blob)

    def body(signed):
        signed = (signed + rng.normal(0, 0.005, signed.shape)).astype(np.float32)
        (obj, y, x), = cells_detect._dark_parts([(1, by, bx)], signed, 1.0)
        out = np.zeros(signed.shape, np.int32)
        _near_from_parts([(obj, y, x)], 0.0, BODY_PX, out)
        return out > 0

    core = np.hypot(xx - 30, yy - 30) <= 13.0
    assert not body(cluster).any()  # the spots' cores (radius ~1.5 px) are narrower than the 4 px disc
    assert body(disc)[core].all()  # the bright cell: its whole image, 1 px inside its outline
    monkeypatch.setattr(cells_detect, "_IMAGE_FRACTION", 0.0)
    assert body(cluster)[core].all()  # before: the cluster's whole blob masked its tracers


def test_fluorescence_trapped_tracers_are_not_masked_as_a_blob(tmp_path):
    """tests/_foreign.py's fluorescence look (bench_foreign's case), 120 frames: the trapped
    tracers, bright and crowded in the gap, were segmented as one bright blob, set aside
    as no cell, and every detection in it was dropped.  Now the blob (the other sign
    than the dark cells) masks nothing and a bright blob's image is its spots' cores."""
    import warnings

    from _foreign import ForeignScene, render

    import ptv
    from ptv.io import write_avi

    s = ForeignScene(mode="fluorescence", wall="none", photons=300.0, level=0.3, n_frames=120)
    frames, truth = render(s)
    write_avi(tmp_path / "v.avi", iter(frames), fps=s.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = ptv.analyze_video(ptv.open_video(tmp_path / "v.avi", fps=s.fps, um_per_px=s.um_per_px), processes=1)
    tr = truth["tracers"]
    want = tr[tr["trapped"] & tr["visible"] & (tr["z_um"].abs() < 1.0)]
    pts = {int(f): g[["x", "y"]].to_numpy() for f, g in res.tracks.groupby("frame")}
    hit = [len(pts.get(int(f), ())) > 0 and spatial.cKDTree(pts[int(f)]).query(g[["x", "y"]].to_numpy())[0] <= 1.0
           for f, g in want.groupby("frame")]
    found = float(np.mean(np.concatenate([np.atleast_1d(h) for h in hit])))
    # 1440 in-focus trapped samples: found 0.80 now, 0.67 on main 95758b5 (the blob's
    # mask); the rest are lost to overlapping spots and the detector's threshold at 300
    # photons (bench_recall_loss's classes).  0.75 lies 2.5 binomial sd of 12 tracers
    # followed for 120 frames (~0.02, the samples of one tracer correlated) from either
    assert found >= 0.75, found


# --- a cell's faint part against a rim's tail (issue 15) ----------------------------
# A cell seen through a shallow depth of field (ptv.synth's "section" look): the part of
# the body in the focal slab dark, the rest faint (here a dark crescent at the front,
# 0.6, and the body behind it at 0.2, a third of the peak, blurred over 1.5 px).  At half
# the peak the faint part lies outside the cell's image and its texture gave tracers
# (bench_robustness's cells-section, link precision 0.910); a quarter took it in, and a
# rim's tail with it (the test above).  The image is the core at half the peak and the
# faint part's thick regions (opened by a disc of ``_FAINT_OPEN_PX``).


def _section_cell():
    """(contrast, faint): one elliptic cell, its front crescent dark and its body faint,
    and the faint part's pixels at least 2 px inside the outline (px grid)."""
    fy = (np.arange(ROWS * OS) + 0.5) / OS - 0.5
    fx = (np.arange(COLS * OS) + 0.5) / OS - 0.5
    X, Y = np.meshgrid(fx, fy)
    xc, a, b = CELLS[0]
    r = np.sqrt(((X - xc) / a) ** 2 + ((Y - AXIS) / b) ** 2)
    inside = r <= 1
    crescent = inside & (X > xc + 3.0)  # the cup's front wall in the focal slab
    c = ndimage.gaussian_filter(0.2 * inside, 1.5 * OS) + 0.4 * crescent
    mean = np.clip(c, 0, 0.95).reshape(ROWS, OS, COLS, OS).mean(axis=(1, 3))
    d_in = ndimage.distance_transform_edt(inside.reshape(ROWS, OS, COLS, OS).mean(axis=(1, 3)) > 0.5)
    xs = np.arange(COLS)[None, :]
    return mean, (d_in > 2.0) & (xs < xc + 1.0)


def test_a_cells_faint_part_is_in_its_image_a_rims_tail_is_not(wide_scene, monkeypatch):
    import ptv.detect.cells.detect as cells_detect

    rng = np.random.default_rng(6)
    frames, model, walls = wide_scene[:3]
    cell, faint = _section_cell()
    bg = model.image.astype(float)
    section = np.array([np.clip(np.rint(bg * (1 - cell) + rng.normal(0, NOISE, bg.shape)), 0, 255).astype(np.uint8)
                        for _ in range(3)])

    def masked(frac, open_px):
        monkeypatch.setattr(cells_detect, "_IMAGE_FRACTION", frac)
        monkeypatch.setattr(cells_detect, "_FAINT_OPEN_PX", open_px)
        _, _, near = detect_cells_block(section, model, walls, margin_px=_CellStage.margin_px, body_px=BODY_PX,
                                        um_per_px=UM_PER_PX, flow_direction="+x")
        return np.mean([(near[k][faint] > 0).mean() for k in range(len(section))])

    # the faint part (218 px): at half the peak (0.3) outside the image (this seed:
    # none of it masked; 0.6 leaves room for the crescent's grown edge); at a quarter, and with the
    # faint part's thick regions, all of it (1.0: nothing but noise could take a pixel
    # 2 px inside the outline out, and the noise is 1.3 % against the 5 % margin over
    # a quarter of the peak)
    thick = 2  # (the opening measured on the matrices; off by default, see _FAINT_OPEN_PX)
    assert masked(0.5, 0) < 0.6
    assert masked(0.25, 0) == 1.0
    assert masked(cells_detect._IMAGE_FRACTION, thick) == 1.0
    # and the wide rim's tail (the test above) stays out: the spots at 5.5 px beyond the
    # outline are kept as at half the peak (0.96 of 48 on this seed; 0.9 as there), and
    # not at a quarter with the whole faint part (this seed 0.0)
    kept = {}
    for open_px in (0, thick):
        monkeypatch.setattr(cells_detect, "_FAINT_OPEN_PX", open_px)
        kept[open_px] = _recall_and_false(_detect(wide_scene[:4], BODY_PX)[1], wide_scene[3])[0].mean()
    assert kept[thick] >= 0.9, kept
    assert kept[0] < 0.5, kept
