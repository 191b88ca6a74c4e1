"""The split's refit is local: only the new spots and the candidates whose windows touch
theirs are refitted (issue 15: on dense frames the full refit of ~217 windows for one or
two splits cost a fifth of the frame's time).

Frames rendered with numpy alone (tests/_camera.py): pure Poisson counts, isolated spots
and two close pairs (one candidate each, split by the score test).
"""

import numpy as np
from scipy.spatial import cKDTree

from ptv import locate_tracers

from _camera import camera, spots_image

SHAPE = (96, 384)


def _scene(rng):
    pairs = np.array([[60.3, 30.6], [64.3, 31.2], [250.7, 60.2], [254.4, 62.1]])  # 4.0 and 4.2 px apart
    pts = []
    while len(pts) < 40:
        p = rng.uniform([8, 8], [SHAPE[1] - 8, SHAPE[0] - 8])
        if all(np.hypot(*(p - q)) >= 12.0 for q in pts) and np.min(np.hypot(*(pairs - p).T)) >= 12.0:
            pts.append(p)
    xy = np.concatenate([pairs, np.array(pts)])
    counts = np.r_[[6000.0] * 4, np.exp(rng.uniform(np.log(1000), np.log(8000), len(pts)))]
    return camera(10.0 + spots_image(SHAPE, xy, counts, 1.4), rng), xy, pairs


def test_split_refits_only_the_neighbourhood_of_the_new_spots():
    rng = np.random.default_rng(11)
    img, xy, pairs = _scene(rng)
    whole = locate_tracers(img, 7)
    single = locate_tracers(img, 7, split=False)
    assert whole.attrs["noise"] == "poisson"
    assert whole.attrs["n_split"] >= 2
    # both spots of each pair are found: the split works (4 px apart, 6000 counts each:
    # the CRB is ~0.03 px; 0.5 px allows for the pair's joint-fit correlation)
    d, _ = cKDTree(whole[["x", "y"]].to_numpy()).query(pairs)
    assert np.all(d < 0.5), d
    # the spots farther than two window widths (2 x 11 px) from either pair were not
    # refitted: bit-identical to the frame without splitting
    far = np.min(np.hypot(*(single[["x", "y"]].to_numpy()[:, None, :] - pairs[None]).T), axis=0) > 22.0
    assert far.sum() >= 30
    key = single[["x", "y"]].to_numpy()[far]
    d, j = cKDTree(whole[["x", "y"]].to_numpy()).query(key)
    assert np.all(d == 0.0)
    cols = ["x", "y", "signal", "ep"]
    assert np.array_equal(whole[cols].to_numpy()[j], single[cols].to_numpy()[far])
