"""The vortex behind a slipper, found by the pipeline where the truth's tracers loop.

ptv.synth's slipper carries a rear recirculation (a bump in its stream function
behind the tail, ``KinematicFlow(rear_vortex=3)``); its tracers at every depth loop
there.  The reversal region of ``ptv.analyze_video`` must lie where the true tracks
loop (reversal_region of the truth's exact co-moving tracks, twice reversing, within
1.5 channel widths behind the cell), not spread over tracks far behind the cell that
reverse once by noise or a wrong link.
"""

import numpy as np
import pandas as pd
import pytest

from ptv.analysis import reversal_region


@pytest.fixture(scope="module")
def slipper(tmp_path_factory):
    from ptv import analyze_video
    from ptv.synth import make_scene, write_synthetic

    folder = tmp_path_factory.mktemp("slipper")
    path = folder / "slipper.avi"
    scene = make_scene("slipper", tracers_in_view=80)
    write_synthetic(path, scene, 600, seed=3)
    res = analyze_video(path, processes=1)
    cells = pd.read_parquet(folder / "slipper.cells.parquet").set_index("frame")
    truth = pd.read_parquet(folder / "slipper.tracers.parquet")
    um = res.summary["um_per_px"]
    truth = truth.assign(x_rel_um=(truth["x"] - cells.loc[truth["frame"], "x"].to_numpy()) * um,
                         y_rel_um=(truth["y"] - cells.loc[truth["frame"], "y"].to_numpy()) * um)
    truth = truth.sort_values(["particle", "frame"])
    # exact positions: the central difference is the co-moving velocity (mm/s)
    truth["vx_rel_mm_s"] = truth.groupby("particle")["x_rel_um"].transform(
        lambda s: np.gradient(s.to_numpy()) if len(s) > 1 else np.nan) * res.summary["fps"] * 1e-3
    return res, truth


def test_the_rear_vortex_is_where_the_true_tracers_loop(slipper):
    res, truth = slipper
    assert [c["shape"] for c in res.summary["cells"]] == ["slipper"]
    true_region = reversal_region(truth, x_min_um=-18.0, min_reversals=2, threshold_mm_s=0.05)
    assert true_region, "the rendered slipper has no looping tracers"
    found = res.results["reversal"]
    assert found, found.reason
    # within the truth's loops (their extent at every depth), up to 1 um: the measured
    # positions' noise and the co-moving reference (the measured centroid, 0.1-0.3 um
    # from the rendered one) are a fraction of that
    (tx0, tx1), (ty0, ty1) = true_region.x_range_um, true_region.y_range_um
    (fx0, fx1), (fy0, fy1) = found.x_range_um, found.y_range_um
    assert tx0 - 1.0 <= fx0 <= fx1 <= tx1 + 1.0, (found, true_region)
    assert ty0 - 1.0 <= fy0 <= fy1 <= ty1 + 1.0, (found, true_region)
    summary = res.summary["reversal"]
    assert summary["success"] and summary["x_range_um"][0] >= -18.0
