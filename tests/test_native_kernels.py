"""The kernels compiled at install time (Cython) against the numba kernels they replace.

``tests/data/native_kernels.npz`` holds calls of the numba kernels of main (56b9958):
their inputs, outputs and array arguments after the call (written by
``tests/data/make_native_kernels.py``: calls of the README's main job on 80 frames of
the cluster sample, and edge cases: empty and one-element inputs, NaNs, zero
backgrounds and sigmas, every dtype the pipeline passes).  Each is replayed on the
compiled kernel of the same name: the same values bit for bit (NaN where NaN, the sign
of zeros included) and the same dtypes, for +, -, *, / and libm in the same order are
the same IEEE operations.
"""

import importlib
import json
from pathlib import Path

import numpy as np
import pytest

DATA = Path(__file__).resolve().parent / "data" / "native_kernels.npz"


def _calls():
    with np.load(DATA) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    return meta, arrays


def _arg(kind, a, readonly):
    if kind == "a":
        a = a.copy()
        a.flags.writeable = not readonly
        return a
    if kind == "n":
        return a[()]  # the numpy scalar (np.float32, ...)
    return {"i": int, "f": float, "b": bool}[kind](a)


def _same(got, want, what):
    got = np.asarray(got)
    assert got.dtype == want.dtype or (got.dtype.kind == want.dtype.kind == "i" and got.ndim == 0), what
    assert got.shape == want.shape, what
    if want.dtype.kind == "f":
        assert np.array_equal(got, want, equal_nan=True), what
        assert np.array_equal(np.signbit(got), np.signbit(want)), what  # -0.0 stays -0.0
    else:
        assert np.array_equal(got, want), what


META, ARRAYS = _calls() if DATA.exists() else ([], {})
KERNELS = sorted({c["kernel"] for c in META})


def test_the_recorded_calls_cover_every_ported_kernel():
    # the main job's calls and the edge cases of each: a kernel missing here would be
    # compared with nothing
    assert DATA.exists()
    for key in KERNELS:
        n = sum(c["kernel"] == key for c in META)
        assert n >= 3, key
    assert len(KERNELS) == 17


def replay(fn, key, meta, arrays):
    """Replay the recorded calls of ``key`` on ``fn``: outputs and array arguments after
    the call as recorded (see :func:`_same`), output types as recorded.  Returns the
    number of calls replayed."""
    n = 0
    for i, call in enumerate(meta):
        if call["kernel"] != key:
            continue
        args = [None if kind == "x" else _arg(kind, arrays[call["in"][j]], call["readonly"][j])
                for j, kind in enumerate(call["args"])]
        out = fn(*args)
        outs = out if call["tuple"] else (out,)
        assert len(outs) == len(call["outs"]), (key, i)
        for j, (o, kind) in enumerate(zip(outs, call["outs"])):
            if kind == "x":
                assert o is None, (key, i, j)
                continue
            _same(o, arrays[call["out"][j]], (key, i, "out", j))
            if kind in "if":
                assert type(o) is {"i": int, "f": float}[kind], (key, i, j, type(o))
        for j, kind in enumerate(call["args"]):
            if kind == "a":
                _same(args[j], arrays[call["post"][j]], (key, i, "arg", j))
        n += 1
    return n


@pytest.mark.parametrize("key", KERNELS)
def test_compiled_kernel_equals_numbas_outputs(key):
    module, name = key.split(":")
    fn = getattr(importlib.import_module(module), name)
    assert type(fn).__name__ in ("cython_function_or_method", "fused_cython_function", "function"), key
    assert replay(fn, key, META, ARRAYS) >= 3
