"""The README's main job on a fresh install against a warm run, each in a fresh process.

``ptv analyze sample_videos/cluster.avi -o DIR`` (260 frames, 64 x 640 px, a pair) is
run as a new user runs it: a fresh Python process whose numba cache is empty
(``NUMBA_CACHE_DIR`` pointed at a new temporary directory: nothing compiled yet), then
again with that cache filled (warm).  Variants, side by side in the same run:

- ``up-front``: what ``ptv analyze`` does now: the kernels the job needs are compiled
  first, as their own step ("compiling kernels (first run only)"), in one worker
  process per core (ptv._compile.ensure_compiled), then loaded from the cache;
- ``lazy``: as before (ensure_compiled disabled): each kernel compiles on its first
  call inside the stages, one after the other, in the analysing process;
- ``warm``: the up-front variant's cache, filled: what every later run costs.

Printed per run: wall-clock time of the process, its CPU time (with its workers),
and the job's own ``timings_s`` from summary.json (compile, detect, link, analysis,
total).  On a shared machine, wall clock grows with the other jobs' load while CPU
time does not; both are shown, with the load average.

What is met and what is not (December 2026, this 2-core machine shared with six
other jobs: load average 15-20, so wall clock is 5-7x a quiet machine's; one run):

    variant     wall s   CPU s  compile  detect   link analysis   total  load
    up-front     496.4    90.6    436.9     8.1    1.6     10.2   461.3  15.4
    lazy         746.9    84.7      0.0   356.2  144.1    107.3   651.3  19.6
    warm          99.5    13.2      0.0     8.7    1.6     10.8    34.2  17.1

- Compiling up front in two workers cut the job's time by 1.41x against the lazy
  compilation at a similar load (461 s against 651 s; CPU 91 s against 85 s: the
  same work, plus ~6 s of callees compiled in both workers).  Scaled to the issue's
  quiet-machine figure (49 s lazy) that is ~35 s: the goal of <= 15 s for a first run
  is NOT met.  Where the rest goes (numba's timers, ``llvm_lock`` per kernel): 25
  kernels, ~2/3 numba's typing and lowering, ~1/3 LLVM; the largest are
  track._link._run (23 %), analysis._sigmoid._fit_scaled (19 %), detect.cells.axial._axis_edges
  (14 %), _big_components, _refine._mle_kernel, _link._components.  Two of them
  compiled twice (_start_kernel, _mle_kernel: 'A' and 'C' id arrays), now once.
  error_model="numpy" does not make them cheaper (measured on _fit_scaled: 13.9 s
  against 14.4 s CPU).  What would: fewer, smaller kernels on the cold path, or a
  compiled extension built at install time (not with a plain editable install).
- Warm (<= 3 s): not measurable here at this load (34 s of job time, 13 s CPU for
  the whole process with its imports, figures and report); the stages after the
  compilation are unchanged by this work except the co-moving view for the figures
  (``view_s``, 0.6 s at load ~10, reading 150 frames).

Usage: python benchmarks/bench_first_run.py [--repeats N] [--variants up-front,lazy,warm]
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
VIDEO = ROOT / "sample_videos" / "cluster.avi"

_DRIVER = """
import sys
import ptv._compile
if sys.argv[1] == "lazy":
    ptv._compile.ensure_compiled = lambda **kw: 0.0
from ptv.cli import main
sys.exit(main(["analyze", sys.argv[2], "-q", "-o", sys.argv[3]]))
"""


def _run(variant, cache_dir, out_dir):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PTV_QUIET="1", MPLBACKEND="Agg")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _DRIVER, "lazy" if variant == "lazy" else "up-front",
                           str(VIDEO), str(out_dir)], env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{variant}: ptv analyze failed ({proc.returncode}): {proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    timings = json.loads((out_dir / "summary.json").read_text())["timings_s"]
    return {"variant": variant, "wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0], **timings}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--variants", default="up-front,lazy,warm")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    rows = []
    with tempfile.TemporaryDirectory(prefix="ptv-first-run-") as tmp:
        tmp = Path(tmp)
        for r in range(args.repeats):
            warm_cache = None
            for v in variants:
                if v == "warm":
                    if warm_cache is None:  # fill a cache first (not timed)
                        warm_cache = tmp / f"cache-warm-{r}"
                        _run("up-front", warm_cache, tmp / f"out-fill-{r}")
                    cache = warm_cache
                else:
                    cache = tmp / f"cache-{v}-{r}"  # empty: a fresh install
                    if v == "up-front":
                        warm_cache = cache
                rows.append(_run(v, cache, tmp / f"out-{v}-{r}"))
                print(_line(rows[-1]), flush=True)
    print()
    print(f"{'variant':<10} {'wall s':>7} {'CPU s':>7} {'compile':>8} {'detect':>7} {'link':>6} {'analysis':>8} "
          f"{'view':>5} {'total':>7} {'load':>5}")
    for row in rows:
        print(_line(row))
    return 0


def _line(row):
    g = row.get
    return (f"{row['variant']:<10} {row['wall_s']:7.1f} {row['cpu_s']:7.1f} {g('compile_s', 0.0):8.1f} "
            f"{g('detect_s', 0.0):7.1f} {g('link_s', 0.0):6.1f} {g('analysis_s', 0.0):8.1f} {g('view_s', 0.0):5.1f} "
            f"{g('total_s', 0.0):7.1f} "
            f"{row['load']:5.1f}")


if __name__ == "__main__":
    sys.exit(main())
