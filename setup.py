"""Compiled kernels built at install time (issue 14: the first run must not compile them)."""
import os

from Cython.Build import cythonize
from setuptools import Extension, setup

_DIRECTIVES = {"boundscheck": False, "wraparound": False, "cdivision": True,
               "initializedcheck": False, "language_level": 3}
# IEEE arithmetic as numba's: no contraction of a * b + c into one FMA, which gcc does by
# default where the target has FMA (aarch64)
_MODULES = (
    # detection, cells
    "ptv.detect.cells._axial_cy", "ptv.detect.cells._segment_cy", "ptv.detect.cells._measure_cy",
    "ptv.detect._background_cy",
    # tracers: candidates, windows and starts, MLE fit and split, centroid and moments
    "ptv.detect._candidates_cy", "ptv.detect._refine_cy", "ptv.detect._mle_cy", "ptv.detect._centroid_cy",
    # linker, sigmoid
    "ptv.track._link_cy", "ptv.analysis._sigmoid_cy",
)
EXTENSIONS = [Extension(name, [name.replace(".", "/") + ".pyx"], extra_compile_args=["-ffp-contract=off"])
              for name in _MODULES]
# translated and compiled on every core (one after the other took 2 min of each install)
_JOBS = max(1, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1))
setup(ext_modules=cythonize(EXTENSIONS, compiler_directives=_DIRECTIVES, nthreads=_JOBS),
      options={"build_ext": {"parallel": _JOBS}})
