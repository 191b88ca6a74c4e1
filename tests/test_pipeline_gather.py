"""analyze_video's memory-saving steps give what the plain pandas calls give.

The chunks' feature tables gathered as pandas.concat then a row filter; the sigmoid
fits in batches of whole tracks as one sigmoid_fits call.
"""

import numpy as np
import pandas as pd

from ptv.analysis import sigmoid, sigmoid_fits
from ptv.analysis._scene import _sigmoid_table
from ptv._cell_stage import _off_cell_parts
from ptv.pipeline import _gather


def _chunk(rng, frames, near=True):
    n = len(frames)
    f = pd.DataFrame({"x": rng.uniform(0, 100, n), "y": rng.uniform(0, 20, n), "mass": rng.uniform(1, 9, n),
                      "frame": np.asarray(frames, np.int64)})
    if near:
        f["near_label"] = rng.integers(0, 3, n)
    return f


def _reference(chunks, accepted, rows):
    """What analyze_video did before: filter each chunk, concat (ignore_index), then [rows]."""
    kept = []
    for f in chunks:
        on = np.array([(a, b) in accepted and b > 0 for a, b in zip(f["frame"], f["near_label"])], bool)
        kept.append(f[~on].drop(columns="near_label"))
    return pd.concat(kept, ignore_index=True)[rows]


def test_gather_equals_concat_then_filter():
    rng = np.random.default_rng(0)
    chunks = [_chunk(rng, np.repeat(np.arange(k, k + 4), 5)) for k in (0, 4, 8)]
    chunks.insert(1, _chunk(rng, []))  # a chunk without features
    accepted = {(0, 1), (5, 2), (9, 1)}
    parts, empty = _off_cell_parts([f.copy() for f in chunks], accepted)
    assert empty is None and len(parts) == 3
    n = sum(int(keep.sum()) for _, keep in parts)
    rows = rng.uniform(size=n) < 0.6
    got = _gather(parts, rows)
    pd.testing.assert_frame_equal(got, _reference(chunks, accepted, rows))
    assert parts == []  # every chunk let go


def test_gather_chunks_with_other_columns_fall_back_to_concat():
    rng = np.random.default_rng(1)
    a, b = _chunk(rng, [0, 0, 1]), _chunk(rng, [2, 3, 3])
    b["ep"] = 0.1  # a column the first chunk lacks: NaN there, as pandas.concat gives
    parts, _ = _off_cell_parts([a.copy(), b.copy()], set())
    rows = np.array([True, False, True, True, True, False])
    expected = pd.concat([a, b], ignore_index=True).drop(columns="near_label")[rows]
    pd.testing.assert_frame_equal(_gather(parts, rows), expected)


def test_off_cell_parts_keeps_an_empty_table_when_nothing_is_left():
    rng = np.random.default_rng(2)
    f = _chunk(rng, [0, 0])
    f["near_label"] = 1
    parts, empty = _off_cell_parts([f.copy()], {(0, 1)})
    assert parts == [] and len(empty) == 0 and list(empty.columns) == ["x", "y", "mass", "frame"]


def test_sigmoid_table_in_batches_is_one_call():
    # 12 tracks of 40-80 frames, interleaved in time as the pipeline's tracks are (rows
    # in frame order, ids in order of first appearance), velocities a logistic step
    # plus seeded noise; batches of ~100 rows (2 tracks or so) against one call
    rng = np.random.default_rng(4)
    rows = []
    for pid in range(12):
        n = int(rng.integers(40, 81))
        frames = 5 * pid + np.arange(n)
        t = frames / 9000.0
        v = sigmoid(t, -1.0, 2.0 + 0.1 * pid, t[n // 2], 8 / 9000.0) + rng.normal(0, 0.05, n)
        rows.append(pd.DataFrame({"frame": frames, "particle": pid, "t_s": t, "vx_rel_mm_s": v}))
    tracks = pd.concat(rows).sort_values("frame", kind="stable").reset_index(drop=True)
    mask = (tracks["particle"] % 5 != 3).to_numpy()  # not every track is a candidate
    expected = sigmoid_fits(tracks[mask], t="t_s", v="vx_rel_mm_s", id="particle")
    got = _sigmoid_table(tracks, mask, batch_rows=100)
    assert expected["success"].all() and len(expected) == 10  # well-determined fits
    # each track is fitted alone: the same table (the fits of clean steps are
    # reproducible to rounding; 1e-9 relative leaves MINPACK's last bits free)
    pd.testing.assert_frame_equal(got, expected, check_exact=False, rtol=1e-9)


def test_a_blob_masked_whole_drops_on_its_fringe_an_accepted_cell_on_its_image_only():
    """Near labels: positive on a blob's image, negative on its halo or the threshold's
    fringe beyond its image.  An accepted cell drops the features on its image only; a
    blob set aside as a defocused tracer (``whole``) drops them on every pixel of it."""
    from ptv._cell_stage import _on_accepted_cell

    f = pd.DataFrame({"frame": [0, 0, 0, 0, 0, 1], "x": np.arange(6.0), "y": 0.0,
                      "near_label": [2, -2, 3, -3, 0, 3]})
    on = _on_accepted_cell(f, {(0, 2)}, whole={(0, 3)})
    assert on.tolist() == [True, False, True, True, False, False]
    assert _on_accepted_cell(f, {(0, 2)}).tolist() == [True, False, False, False, False, False]
    assert _on_accepted_cell(f, set(), whole={(1, 3)}).tolist() == [False] * 5 + [True]


def test_blobs_of_the_tracers_sign_among_cells_of_the_other_are_not_masked():
    """Fluorescence (bright tracers, dark cells): a bright blob set aside as no cell is the
    tracers themselves, crowded; in bright field (dark tracers, dark cells) a bright blob
    is a defocused tracer's centre or a halo, masked as before."""
    from ptv._cell_stage import _CellStage

    stage = object.__new__(_CellStage)  # the sets finish() fills, without a video
    stage.defocused, stage.defocused_other_sign, stage.cells_sign = {(0, 1)}, {(0, 2)}, 1.0
    assert stage.masked_whole("bright") == {(0, 1)}
    assert stage.masked_whole("dark") == {(0, 1), (0, 2)}
    stage.cells_sign = 0.0  # no cell to say which sign they have: everything set aside is masked
    assert stage.masked_whole("bright") == {(0, 1), (0, 2)}
