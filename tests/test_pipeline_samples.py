"""analyze_video on the bundled synthetic sample videos, against their ground truth."""

import json

import numpy as np
import pandas as pd
import pytest

import ptv
from ptv.io import read_sidecar

SAMPLES = ["croissant", "slipper", "cluster"]


@pytest.fixture(scope="module", params=SAMPLES)
def analysed(request):
    from conftest import DATA

    path = DATA.parent.parent / "sample_videos" / f"{request.param}.avi"
    return request.param, path, ptv.analyze_video(path)


def test_cells_speed_and_shape(analysed):
    name, path, result = analysed
    truth = read_sidecar(path)["synthetic"]
    cells = result.summary["cells"]
    expected = 2 if name == "cluster" else 1
    assert len(cells) == expected
    for c in cells:
        # goal: v_RBC within 1% of the rendered speed
        assert c["v_mm_s"] == pytest.approx(truth["v_rbc_mm_s"], rel=0.01)
        assert c["shape"] == ("slipper" if name == "slipper" else "croissant")
    assert result.summary["v_rbc_mm_s"] == pytest.approx(truth["v_rbc_mm_s"], rel=0.01)


def test_pair_gap(analysed):
    name, path, result = analysed
    if name != "cluster":
        assert result.summary["d_rbc_um"] is None
        return
    # goal: d_RBC within 0.3 um of the rendered interior gap (nose of the trailing cell
    # to the rear surface of the leading one, on the axis)
    assert result.summary["d_rbc_um"] == pytest.approx(read_sidecar(path)["synthetic"]["d_rbc_um"], abs=0.3)


def test_tracks_in_comoving_frame_match_truth(analysed):
    name, path, result = analysed
    tracks = result.tracks
    for col in ("x_rel_um", "y_rel_um", "vx_rel_mm_s", "vy_rel_mm_s", "t_s", "x_um"):
        assert col in tracks
    truth = pd.read_parquet(path.with_suffix(".tracers.parquet"))
    from scipy.spatial import cKDTree

    # every tracked position lies on a true tracer: tracks are not noise
    d = []
    for f, g in tracks.groupby("frame"):
        t = truth[truth["frame"] == f]
        d.append(cKDTree(t[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy())[0])
    d = np.concatenate(d)
    # 1 px: a defocused dim spot is localized to a few tenths of a pixel; a position
    # farther than 1 px from every true tracer is a false detection
    assert np.mean(d < 1.0) >= 0.98, np.mean(d < 1.0)


def test_save_writes_design_outputs(analysed, tmp_path):
    name, path, result = analysed
    out = result.save(tmp_path / name)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_frames"] == len(ptv.open_video(path))
    assert set(summary) >= {"n_frames", "fps", "um_per_px", "cells", "v_rbc_mm_s", "d_rbc_um", "orbits", "period_s"}
    assert all(set(c) >= {"cell", "v_mm_s", "shape"} for c in summary["cells"])
    assert (out / "figures" / "trajectories.png").exists() and (out / "figures" / "cells.png").exists()
    back = pd.read_parquet(out / "tracks.parquet")
    assert len(back) == len(result.tracks)


def test_worker_processes_give_the_same_result():
    # the per-chunk detection of all chunks after the first runs in worker processes
    # with every input fixed: the outcome must be the very same tables and summary as
    # in one process, to the last bit (cluster.avi: 5 chunks of 64, 4 of them in workers)
    from conftest import DATA

    path = DATA.parent.parent / "sample_videos" / "cluster.avi"
    one, two = ptv.analyze_video(path, processes=1), ptv.analyze_video(path, processes=2)
    assert (one.summary["processes"], two.summary["processes"]) == (1, 2)
    assert len(two.tracks) > 1000 and len(two.cells) > 400  # a real scene, not an empty one
    pd.testing.assert_frame_equal(two.tracks, one.tracks)
    pd.testing.assert_frame_equal(two.cells, one.cells)
    a, b = dict(one.summary), dict(two.summary)
    for s in (a, b):
        del s["timings_s"], s["processes"]
    assert a == b


def _period_in_a_pool_worker(path):
    r = ptv.analyze_video(path, processes=2)
    return r.summary["processes"], r.summary["period_s"], len(r.tracks)


def test_a_daemonic_worker_runs_everything_itself():
    # a campaign analysed by a multiprocessing.Pool: its workers are daemonic and may not
    # start processes (multiprocessing raises AssertionError); the analysis then runs
    # in the worker itself, with the same result
    import multiprocessing

    from conftest import DATA

    path = DATA.parent.parent / "sample_videos" / "cluster.avi"
    with multiprocessing.get_context("fork").Pool(1) as pool:
        n_proc, period, n_rows = pool.apply(_period_in_a_pool_worker, (path,))
    here = ptv.analyze_video(path, processes=1)
    assert n_proc == 1
    assert (period, n_rows) == (here.summary["period_s"], len(here.tracks))


def test_bad_process_count_is_refused_before_any_work():
    from conftest import DATA

    path = DATA.parent.parent / "sample_videos" / "slipper.avi"
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ptv.errors.InputError, match="processes"):
            ptv.analyze_video(path, processes=bad)


def test_flow_towards_minus_x_gives_the_same_answers(tmp_path):
    # the croissant sample mirrored left-right, with flow_direction "-x" in its sidecar:
    # every number must be the same as for the original (x counts from the right edge)
    from conftest import DATA

    from ptv.io import write_avi, write_sidecar

    original = ptv.open_video(DATA.parent.parent / "sample_videos" / "croissant.avi")
    path = tmp_path / "mirrored.avi"
    write_avi(path, (f[:, ::-1] for f in original), fps=original.fps)
    write_sidecar(path, original.acquisition.replace(flow_direction="-x"))
    a, b = ptv.analyze_video(path), ptv.analyze_video(original)
    assert a.summary["cells"] == b.summary["cells"] and a.summary["cells"][0]["v_mm_s"] > 0
    np.testing.assert_allclose(a.cells[["x", "nose_x", "rear_x"]], b.cells[["x", "nose_x", "rear_x"]])
    pd.testing.assert_frame_equal(a.tracks.reset_index(drop=True), b.tracks.reset_index(drop=True))


def test_auto_polarity_finds_dark_tracers_in_bright_field():
    # the walls' dark lines and bright halos and the cells' rims must not decide the sign:
    # with polarity "auto" the bright-field sample gives what the sidecar's "dark" gives
    from conftest import DATA

    path = DATA.parent.parent / "sample_videos" / "croissant.avi"
    video = ptv.open_video(path)
    video.acquisition = video.acquisition.replace(tracer_polarity="auto")
    auto, dark = ptv.analyze_video(video), ptv.analyze_video(path)
    assert auto.summary["polarity"] == "dark"
    assert auto.summary["n_features"] == dark.summary["n_features"]
