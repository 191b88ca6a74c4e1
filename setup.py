"""Compiled kernels built at install time (issue 14: the first run must not compile them)."""
from Cython.Build import cythonize
from setuptools import Extension, setup

_DIRECTIVES = {"boundscheck": False, "wraparound": False, "cdivision": True,
               "initializedcheck": False, "language_level": 3}
EXTENSIONS = [
    # native-a (detection, cells)
    # native-b (linker, sigmoid): no FMA contraction either (the numba kernels' IEEE arithmetic)
    *(Extension(name, [name.replace(".", "/") + ".pyx"], extra_compile_args=["-ffp-contract=off"])
      for name in ("ptv.track._link_cy", "ptv.analysis._sigmoid_cy")),
]
setup(ext_modules=cythonize(EXTENSIONS, compiler_directives=_DIRECTIVES))
