"""Compiling the numba kernels of the main job once, in parallel, on the first run.

Since issue 14 the main job has none: its kernels are compiled at install time (Cython,
setup.py), :data:`KERNELS` is empty and :func:`ensure_compiled` returns at once, without
importing numba (the job no longer imports it at all; ptv.bim's solver still uses it,
and compiles its kernels on their first call).  The machinery stays for a kernel that
comes back to the job's path, and for callers that pass their own ``kernels``.

The kernels (``cache=True``) are compiled on their first call and the machine code is
cached beside the sources (or in ``NUMBA_CACHE_DIR``): every later run loads them in
milliseconds.  On a fresh install the first run of ``ptv analyze`` paid that
compilation, one kernel after the other inside the stages (about 45 s of 50 on the
cluster sample, 2 cores): nearly all of it numba's own typing and lowering (2/3) and
LLVM (1/3), in 25 kernels.  :func:`ensure_compiled` does it up front, as its own step
("compiling kernels (first run only)"), spread over worker processes (one per core):
one task per kernel, the longest first, each written to the cache by its worker and
loaded by this process while the workers go on.  A warm run reads the cache's index
and loads each kernel once (probing by loading read every kernel twice).

Compile time is mostly numba's typing and lowering of every function a kernel calls,
numpy's allocation and array functions included (each distinct ``np.zeros``,
``np.full``, ``np.arange``, ``np.array([...])``, array expression or slice copy is one
more function to compile, 0.1-0.5 s each on a cold process), and LLVM's optimisation
of the kernel with its callees inlined at every call site.  Hence the kernels allocate
with ``np.empty`` and fill by loops, and call their big helpers from one site.

The table below lists the kernels the main job (a pair video, 8-bit) calls and the
argument types it calls them with; a kernel called with other types (a 16-bit video,
another scene's kernels) still compiles on its first call, as before.
tests/test_report_compile.py checks that after :func:`ensure_compiled` the main job
compiles nothing more (the table and the call sites agree).
"""

import importlib
import multiprocessing
import time

__all__ = ["ensure_compiled", "KERNELS"]

# (module:function, weight (CPU s of compilation, callees included, measured one kernel per
# fresh process in December 2026: for balancing the workers), argument types as numba's repr)
KERNELS = [
    # none left: the main job's kernels are compiled at install time since issue 14 (Cython,
    # setup.py's _MODULES); the last seven (_mle_kernel 4.2, _split_kernel 2.0,
    # _start_kernel 0.8, _segment_close_kernel 0.5, _moments_kernel 0.3, _is_extremum 0.3,
    # _minus_mean 0.15 s) moved to ptv/detect/*_cy.pyx.  A numba kernel the job comes to
    # call again goes here, with its argument types
]


def _dispatcher(key):
    module, name = key.split(":")
    return getattr(importlib.import_module(module), name)


def _signature(text):
    import numba.core.types as nt

    return eval(text, {"__builtins__": {}}, vars(nt))  # numba's own type reprs, from the table above


def _cached(disp, args):
    """Whether numba's cache holds ``disp``'s overload for ``args`` (its index only: no
    machine code is read); None when that cannot be told (no cache, another numba)."""
    try:
        cache = disp._cache
        key = cache._index_key(args, disp.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:  # a NullCache (caching off) or numba's internals changed
        return None


def _load(key, sig):
    """Load ``key``'s overload for ``sig`` from the cache into this process; False when not cached.

    The probe reads the cache's index, and the code is loaded once (by
    ``Dispatcher.compile``, which finds it in the cache): probing by
    ``load_overload`` read and linked every kernel twice (the warm step's CPU now 0.92x:
    1.56-1.72 s against 1.68-1.93 s on the loaded machine, most of it imports and numba's set-up).
    """
    disp = _dispatcher(key)
    args = tuple(_signature(sig))
    if args in disp.overloads:
        return True
    cached = _cached(disp, args)
    if cached is None:
        cached = disp._cache.load_overload(args, disp.targetctx) is not None
    if not cached:
        return False
    disp.compile(args)  # from the cache, as a call would
    return True


def _compile(keys_and_sigs):
    """Worker: compile the given kernels (each writes its cache file)."""
    for key, sig in keys_and_sigs:
        _dispatcher(key).compile(_signature(sig))
    return len(keys_and_sigs)


def ensure_compiled(*, processes=None, kernels=None):
    """Load the main job's kernels from numba's cache, compiling the missing ones first.

    The missing kernels are compiled in ``processes`` worker processes (default: the
    cores available), shown as the progress step "compiling kernels (first run
    only)".  In a daemonic process (a batch worker) nothing is started: the kernels
    compile on their first call, as without this.  Returns the seconds spent
    compiling (0.0 when everything was cached).
    """
    from ptv._pool import _context, available_cores
    from ptv._progress import progress

    kernels = KERNELS if kernels is None else kernels
    if not kernels or multiprocessing.current_process().daemon:
        return 0.0  # nothing to compile (the main job, since issue 14): no numba import
    missing = [(key, w, sig) for key, w, sig in kernels if not _load(key, sig)]
    if not missing:
        return 0.0
    t0 = time.perf_counter()
    n = min(len(missing), processes or available_cores())
    bar = progress(total=len(missing), desc="compiling kernels (first run only)", unit="kernel")
    if n > 1:
        from concurrent.futures import ProcessPoolExecutor, as_completed

        import warnings

        with warnings.catch_warnings():  # forked workers compile only (see ptv._pool._submit)
            warnings.filterwarnings("ignore", message=".*fork\\(\\) may lead to deadlocks",
                                    category=DeprecationWarning)
            with ProcessPoolExecutor(n, mp_context=_context()) as pool:
                # one task per kernel, the longest first: a worker takes the next one when
                # it is free (no fixed shares by estimated weights), and this process
                # loads each compiled kernel while the workers go on
                futures = {pool.submit(_compile, [(key, sig)]): (key, sig)
                           for key, _, sig in sorted(missing, key=lambda r: -r[1])}
                still = []
                for f in as_completed(futures):
                    f.result()
                    if not _load(*futures[f]):
                        still.append(futures[f])
                    bar.update(1)
        # what could not be cached (an unwritable cache directory) is compiled here
        _compile(still)
    else:
        for key, _, sig in missing:
            _compile([(key, sig)])
            bar.update(1)
    bar.close()
    return time.perf_counter() - t0
