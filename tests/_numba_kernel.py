"""A numba kernel for tests/test_report_compile.py: ptv._compile's machinery on a kernel of
its own (the main job has none left to compile since issue 14)."""

import numba


@numba.njit(cache=True, nogil=True)
def scaled_sum(x, k):
    acc = 0.0
    for v in x:
        acc += k * v
    return acc
