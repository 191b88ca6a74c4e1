"""analyze_video's gathering of the chunks' feature tables: as pandas.concat, without its copies."""

import numpy as np
import pandas as pd

from ptv.pipeline import _gather, _off_cell_parts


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
