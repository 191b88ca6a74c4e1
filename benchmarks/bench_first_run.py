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
          f"{'total':>7} {'load':>5}")
    for row in rows:
        print(_line(row))
    return 0


def _line(row):
    g = row.get
    return (f"{row['variant']:<10} {row['wall_s']:7.1f} {row['cpu_s']:7.1f} {g('compile_s', 0.0):8.1f} "
            f"{g('detect_s', 0.0):7.1f} {g('link_s', 0.0):6.1f} {g('analysis_s', 0.0):8.1f} {g('total_s', 0.0):7.1f} "
            f"{row['load']:5.1f}")


if __name__ == "__main__":
    sys.exit(main())
