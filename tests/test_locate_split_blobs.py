"""No split on a blob: ``locate_block(near=...)`` tries no second spot in a window whose
candidate lies on a blob (``near > 0``: a cell and its margin, whose detections
``ptv.analyze_video`` drops afterwards), and splits elsewhere as without ``near``.

Frames of tests/test_locate_split_gaussian.py (8 pairs of dark tracers 2.5 px apart among
16 lone ones, 96 x 512 px, the Gaussian noise model), six in one block.
"""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from ptv.detect import locate_block
from test_locate_split_gaussian import SIGMA, VAR
from test_locate_split_gaussian import _frame as _pair_frame

HALF = 256  # px: the blob covers x < HALF


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(3)
    frames = [_pair_frame(rng, 2.5) for _ in range(6)]
    block = np.stack([f[0] for f in frames])
    kw = dict(noise="gaussian", read_noise=np.sqrt(VAR), sigma=SIGMA, polarity="dark")
    return block, [f[1] for f in frames], kw


def _pair_hits(df, pairs, left):
    """Pair tracers of the given half found by a detection within 1 px."""
    hit = 0
    for k, p in enumerate(pairs):
        d = df[df["frame"] == k][["x", "y"]].to_numpy()
        near, _ = cKDTree(d).query(p[(p[:, 0] < HALF) == left], distance_upper_bound=1.0)
        hit += int(np.isfinite(near).sum())
    return hit


def test_no_blob_changes_nothing(scene):
    block, _, kw = scene
    plain, _, _ = locate_block(block, 5, **kw)
    zeros, _, _ = locate_block(block, 5, near=np.zeros(block.shape, np.int32), **kw)
    cols = ["frame", "x", "y", "mass"]
    np.testing.assert_array_equal(plain[cols].to_numpy(), zeros[cols].to_numpy())


def test_windows_on_a_blob_are_not_split(scene):
    block, pairs, kw = scene
    near = np.zeros(block.shape, np.int32)
    near[:, :, :HALF] = 1
    split, _, _ = locate_block(block, 5, **kw)
    blob, _, _ = locate_block(block, 5, near=near, **kw)
    unsplit, _, _ = locate_block(block, 5, split=False, **kw)
    # on the blob, the pairs' tracers found are those without any split (measured 25 of
    # 60, against 53 of 60 split): one detection between the two tracers of a pair
    assert _pair_hits(blob, pairs, True) == _pair_hits(unsplit, pairs, True)
    assert _pair_hits(split, pairs, True) >= _pair_hits(unsplit, pairs, True) + 15
    # off the blob everything as without near (no candidate there is a neighbour of one
    # on the blob: the frame's spots are 19 px apart)
    right = ["x", "y", "mass"]
    np.testing.assert_array_equal(split[split["x"] >= HALF][right].to_numpy(),
                                  blob[blob["x"] >= HALF][right].to_numpy())
