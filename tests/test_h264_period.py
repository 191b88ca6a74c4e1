"""The period of a pair in an H.264 video (tests/data/h264-crf23-pair.mp4, x264's default
quality): the codec's skipped blocks make tracer images jump back and forth, and short
tracks of that jitter fit half a turn of a 2 ms "orbit".  Eight of them outvoted two
tracers seen over two whole turns, and the period came out at 2.0 ms for the true 30 ms
(-93 %, with only a note that orbits were rejected).  Orbits faster than the pair's
vortex allows (ptv.analysis._scene.fastest_period_s) are no longer orbits of the pair.
"""

import warnings
from pathlib import Path

import pytest

import ptv

VIDEO = Path(__file__).parent / "data" / "h264-crf23-pair.mp4"


def test_a_compressed_pairs_period_is_the_orbits_not_the_codecs_jitter():
    video = ptv.open_video(VIDEO, fps=9000.0, um_per_px=0.228, channel_width_um=12.0, channel_depth_um=10.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        s = ptv.analyze_video(video, processes=1).summary
    # the goal: within 5 % of the truth (measured +0.1 %: 30.03 ms from the two
    # tracers seen over both turns)
    assert s["period_s"] == pytest.approx(0.030, rel=0.05), s["notes"]
    assert s["d_rbc_um"] == pytest.approx(10.0, abs=0.3)  # (measured 9.79)
    # what was set aside is said, and the video's compression too
    assert any("faster" in n or "shorter than the pair's vortex allows" in n for n in s["notes"]), s["notes"]
    assert any("H.264" in n for n in s["notes"]), s["notes"]
    used = [o for o in s["orbits"] if o.get("used")]
    assert used and all(o["period_s"] > 0.02 for o in used), s["orbits"]
