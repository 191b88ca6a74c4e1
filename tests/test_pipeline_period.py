"""The pair's period end to end (issue 15): ptv.synth pair videos at d = 6, 10, 16 um, 540 frames.

Small frames (80 x 416 px) hold the pair for 540 frames only at a slow cell speed
(1 mm/s); the vortex is given the period of a pair at 3.64 mm/s (Eq. 1 with the
paper's v_t, ``vortex_period_s``), so that the 540 frames hold 0.8-1.5 turns as on
footage at the paper's speeds. The tracks are taken as analysed and degraded (13 % of
the positions dropped and a cut every 40 frames on average: fragments of a tenth of a
turn, as a detector of recall 0.87 and a linker with memory 3 leave them), and the
period must hold on both.
"""

import numpy as np
import pytest

from ptv import analyze_video
from ptv.analysis import pair_analysis
from ptv.synth import cell_axis_extent, make_scene, write_synthetic
from ptv.synth._flow import period_law_estimate
from ptv.synth._optics import Optics

SHAPE = (80, 416)


def _degrade(tracks, rng, *, drop=0.13, cut_every=40):
    keep = rng.random(len(tracks)) >= drop
    out = tracks[keep].sort_values(["particle", "frame"], kind="stable").copy()
    ids = out["particle"].to_numpy()
    new_track = np.r_[True, ids[1:] != ids[:-1]]
    out["particle"] = np.cumsum(new_track | (rng.random(len(out)) < 1.0 / cut_every))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("d_um", [6.0, 10.0, 16.0])
def test_period_of_a_pair_video_from_whole_and_broken_tracks(tmp_path, d_um):
    T = period_law_estimate(d_um, 3.64)
    probe = make_scene("cluster", d_rbc_um=d_um, v_rbc_mm_s=1.0, frame_shape=SHAPE)
    trail, lead = probe.cells
    cell_x = cell_axis_extent(lead)[1] - cell_axis_extent(trail)[0] + 1.0  # the pair starts in view
    scene = make_scene("cluster", d_rbc_um=d_um, v_rbc_mm_s=1.0, frame_shape=SHAPE, cell_x_um=cell_x,
                       trapped_tracers=6, vortex_period_s=T, optics=Optics(flicker=0.03))
    paths = write_synthetic(tmp_path / "pair.avi", scene, 540, seed=int(d_um))
    a = analyze_video(paths["video"], processes=1)
    s = a.summary
    assert s["d_rbc_um"] == pytest.approx(d_um, abs=0.3)
    # the goal: 5 % from the orbits seen in 540 frames. Measured: +0.46 %, +0.04 %,
    # -1.81 % at d = 6, 10, 16 um on 3-7 orbits (stderr 0.8-3.9 %); from the degraded
    # tracks +0.46 %, -0.08 %, -1.38 % on 2-8 orbits
    assert s["period_s"] == pytest.approx(T, rel=0.05), a.results["orbits"].to_string()
    assert s["n_orbits_used"] >= 2 and abs(s["period_s"] - T) < 3 * s["period_stderr_s"]
    assert sum(o["used"] for o in s["orbits"]) == s["n_orbits_used"]
    broken = pair_analysis(_degrade(a.tracks, np.random.default_rng(int(d_um))), s["d_rbc_um"])["period"]
    assert broken.period_s == pytest.approx(T, rel=0.05), broken
