"""The detection's kernels compiled at install time (Cython) against the numba kernels they replace.

``tests/data/native_detect.npz`` holds calls of the numba kernels of h/integ (44d1252):
their inputs, outputs and array arguments after the call (written by
``tests/data/make_native_detect.py``: calls of the README's main job on 80 frames of
the cluster sample, of bench_foreign's base, 16-bit, fluorescence and few-photons looks,
of the tests' split and dense Poisson scenes (the Gaussian and Poisson noise models,
``fit_sigma``, ``refine="fast"``, ``polarity="auto"``), and edge cases: one window,
all-zero, unweighted and saturated windows, n_iter 0 and 1, candidates at the image's
corners, 8/16-bit, int16 and float images, NaN coordinates, plateaus).  Each is replayed
on the compiled kernel of the same name and must give the same values bit for bit (NaN
where NaN, the sign of zeros included) and the same dtypes: +, -, *, / and sqrt in the
same order are the same IEEE operations, and exp and erfc are glibc's for both (numba
calls libm's ``exp`` and ``erfc``, as the C code does), so no tolerance is needed.
"""

import importlib
import json
import sys
from pathlib import Path

import numpy as np
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_native_kernels import replay  # noqa: E402  (the same replay and comparison)

DATA = Path(__file__).resolve().parent / "data" / "native_detect.npz"
PORTED = ["ptv.detect._mle:_mle_kernel", "ptv.detect._mle:_split_kernel", "ptv.detect._mle:_erf_parts",
          "ptv.detect._refine:_start_kernel", "ptv.detect._refine:_segment_close_kernel",
          "ptv.detect._centroid:_moments_kernel", "ptv.detect._centroid:_centroid_kernel",
          "ptv.detect._candidates:_is_extremum", "ptv.detect._candidates:_minus_mean",
          "ptv.detect._candidates:_excess"]


def _calls():
    with np.load(DATA) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays.pop("meta")))
    return meta, arrays


META, ARRAYS = _calls()


def test_the_recorded_calls_cover_every_ported_kernel():
    # a kernel missing here would be compared with nothing
    assert sorted({c["kernel"] for c in META}) == sorted(PORTED)
    for key in PORTED:
        assert sum(c["kernel"] == key for c in META) >= 5, key


@pytest.mark.parametrize("key", PORTED)
def test_compiled_kernel_equals_numbas_outputs(key):
    module, name = key.split(":")
    fn = getattr(importlib.import_module(module), name)
    assert type(fn).__name__ in ("cython_function_or_method", "fused_cython_function"), key
    assert replay(fn, key, META, ARRAYS) >= 5


def test_the_detection_modules_do_not_import_numba():
    import subprocess

    code = ("import sys, ptv.detect._candidates, ptv.detect._refine, ptv.detect._mle, ptv.detect._centroid;"
            "print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         cwd=str(DATA.parent))
    assert out.stdout.strip() == "False"
