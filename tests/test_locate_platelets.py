"""A real fluorescence recording: platelets in a mouse mesenteric vessel (intravital
microscopy, red channel; tests/data/platelets-in-vivo, see ATTRIBUTION.md), against
flowcatchR's own platelet detections on the same frames.

flowcatchR is another tool, not ground truth: it thresholds and labels blobs, so the
two lists differ where a blob is faint, large or two touching platelets. The test
holds what the two agree on (measured on frames 0-7: 132 ptv detections, 134 of
flowcatchR's; 0.81 of ptv's within 2 px of one of flowcatchR's, 0.80 the other way;
over all 20 frames 0.84 and 0.80 at diameter 7, 0.89 and 0.77 at 9).
"""

from pathlib import Path

import numpy as np
import pandas as pd
import tifffile
from scipy.spatial import cKDTree

from ptv.detect import locate_tracers

DATA = Path(__file__).parent / "data" / "platelets-in-vivo"


def test_platelets_match_flowcatchr_both_ways():
    frames = tifffile.imread(DATA / "red_0-7.tif")
    ref = pd.read_csv(DATA / "candidate_platelets_flowcatchR_0-7.csv")
    assert frames.shape == (8, 131, 271)
    ours_near = theirs_near = n_ours = n_theirs = 0
    for f, frame in enumerate(frames):
        df = locate_tracers(frame, 7)  # polarity "auto": bright platelets on a dark vessel
        assert df.attrs["polarity"] == "bright"
        ours = df[["x", "y"]].to_numpy()
        theirs = ref.loc[ref.frame == f, ["cx", "cy"]].to_numpy() - 1.0  # flowcatchR: 1-based
        d, _ = cKDTree(theirs).query(ours, distance_upper_bound=2.0)
        ours_near += int(np.isfinite(d).sum())
        d, _ = cKDTree(ours).query(theirs, distance_upper_bound=2.0)
        theirs_near += int(np.isfinite(d).sum())
        n_ours += len(ours)
        n_theirs += len(theirs)
    # about as many detections as flowcatchR's (132 against 134 measured)
    assert 0.85 * n_theirs <= n_ours <= 1.15 * n_theirs, (n_ours, n_theirs)
    # agreement within 2 px, both ways: measured 0.81 and 0.80 (~130 blobs each, a
    # binomial sd of 0.035): 0.74 is two sd below, so a detector that lost a tenth of
    # the platelets or added a tenth of spurious spots fails
    assert ours_near / n_ours >= 0.74, ours_near / n_ours
    assert theirs_near / n_theirs >= 0.74, theirs_near / n_theirs
