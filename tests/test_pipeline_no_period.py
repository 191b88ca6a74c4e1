"""A pair whose tracers between the cells give no period says why (summary.json's
period_note and notes), rather than a bare null."""

import warnings

import ptv
from _foreign import ForeignScene, render
from ptv.io import write_avi


def test_touching_cells_say_why_there_is_no_period(tmp_path):
    # a pair 1 um apart: the few tracers in the gap are seen for ~1.5 ms each (13-14
    # frames), far too little of a turn for an orbit's period
    scene = ForeignScene(d_um=1.0, period_s=0.012, n_trapped=4, n_frames=240)
    frames, _ = render(scene)
    path = tmp_path / "touch.avi"
    write_avi(path, list(frames), fps=scene.fps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = ptv.analyze_video(ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px), processes=1).summary
    assert s["scene"] == "pair" and abs(s["d_rbc_um"] - 1.0) < 0.3
    assert s["period_s"] is None
    note = s["period_note"]
    assert note.startswith("no period: ") and "track(s) between the cells" in note
    assert note in s["notes"]
    assert int(note.split(" among the ")[1].split(" ")[0]) >= 1
