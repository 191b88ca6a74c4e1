"""Cell tracks on the committed sample videos (synthetic, with ground truth beside them)."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

import ptv
from ptv.io import read_sidecar
from ptv.track._cells import track_cells

SAMPLES = Path(__file__).resolve().parents[1] / "sample_videos"


def _load(name):
    path = SAMPLES / f"{name}.avi"
    if not path.exists():
        pytest.skip(f"sample video {path.name} not present")
    return path, pd.read_parquet(path.with_suffix(".cells.parquet")), read_sidecar(path)["synthetic"]


def _nose_errors(res, truth):
    c = res.cells[~res.cells.partial & ~res.cells.merged]
    out = []
    for f, g in truth.groupby("frame"):
        d = c[c.frame == f]
        for _, r in g.iterrows():
            if len(d):
                j = int(np.argmin(np.abs(d.x.to_numpy() - r.x)))
                if abs(d.x.iloc[j] - r.x) < 5:
                    out.append((d.nose_x.iloc[j] - r.nose_x, d.rear_x.iloc[j] - r.rear_x))
    return np.array(out)


@pytest.mark.parametrize("name", ["croissant", "slipper", "cluster"])
def test_sample_video_cells(name):
    path, truth, syn = _load(name)
    res = track_cells(ptv.open_video(path))
    true_shapes = sorted(truth.groupby("cell")["shape"].first())
    # The goal: the shape class right on the sample videos, with confidence.
    assert sorted(res.summary["shape"]) == true_shapes
    assert (res.summary.confidence > 0.9).all()
    # v_RBC within 1 % (the goal): tracks of 80-220 frames give ~0.01 %.
    assert np.allclose(res.summary.v_mm_s, syn["v_rbc_mm_s"], rtol=0.01)
    err = _nose_errors(res, truth)
    assert len(err) >= 0.9 * len(truth[truth.in_view])
    # The goal: nose and rear on the channel axis within 0.5 px (median; for the
    # croissants the rear is the bottom of the dimple, for the off-axis slipper the
    # outline where the axis row crosses it obliquely).  The median of the absolute
    # errors too, so that a bias cannot hide in a wide spread: croissants 0.1-0.3 px,
    # the slipper 0.4-0.45 px (its per-frame errors spread by 0.5-0.7 px).
    assert np.abs(np.median(err[:, 0])) < 0.5
    assert np.abs(np.median(err[:, 1])) < 0.5
    assert np.median(np.abs(err[:, 0])) < 0.5
    assert np.median(np.abs(err[:, 1])) < 0.5
    if name == "cluster":
        assert len(res.pairs) == 1
        p = res.pairs.iloc[0]
        assert p.d_mean_um == pytest.approx(syn["d_rbc_um"], abs=0.3)  # the goal, 0.3 um
        assert not p.changed  # the synthetic pair keeps its gap


def test_flow_towards_minus_x_on_the_mirrored_cluster():
    # The cluster sample mirrored left-right (np.fliplr of every frame): the cells flow
    # towards -x, and the truth mirrors as x -> (N - 1) - x.  detect_cells_block and
    # finish_tracks with flow_direction="-x" must find the same noses, dimples and gap
    # as on the original (the goals: 0.5 px, 0.3 um).
    from ptv.detect import estimate_background, find_walls
    from ptv.detect.cells import detect_cells_block
    from ptv.track import cell_edge_errors
    from ptv.track._cells import finish_tracks

    path, truth, syn = _load("cluster")
    video = ptv.open_video(path)
    frames = np.stack([np.fliplr(f) for f in video])
    n = frames.shape[2]
    mirrored = truth.copy()
    for c in ("x", "nose_x", "rear_x", "tail_x"):
        mirrored[c] = (n - 1) - truth[c]
    um, fps = video.um_per_px, video.fps
    bg = estimate_background(frames)
    walls = find_walls(bg, um_per_px=um)
    det, _, _ = detect_cells_block(frames, bg, walls, um_per_px=um, flow_direction="-x")
    res = finish_tracks(det, um_per_px=um, fps=fps, flow_direction="-x")
    assert sorted(res.summary["shape"]) == ["croissant", "croissant"]
    assert (res.summary.rear_method == "dimple").all()
    # v_mm_s is the velocity along x (negative here): within 1 % of -v_RBC (the goal).
    assert np.allclose(res.summary.v_mm_s, -syn["v_rbc_mm_s"], rtol=0.01)
    e = cell_edge_errors(res.cells, mirrored)
    assert len(e) >= 0.9 * len(truth[truth.in_view])
    # Nose downstream (towards -x) and the dimple upstream of it, each within 0.5 px
    # (median; on the original: +0.18 and -0.17 px, mirrored errors change sign).
    assert abs(e.dn.median()) < 0.5 and abs(e.dr.median()) < 0.5
    assert (res.cells.nose_x < res.cells.rear_x).mean() > 0.9  # the rear lies at larger x
    assert len(res.pairs) == 1
    assert res.pairs.d_mean_um.iloc[0] == pytest.approx(syn["d_rbc_um"], abs=0.3)  # the goal, 0.3 um
