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

Met (24 December 2026, 10:51-10:53 UTC, main e85591d, this machine quiet, load 0.8-1.2;
``--variants up-front,warm --versus <56b9958, numba's kernels> --repeats 2``, run from
/tmp): since every kernel of the main job is Cython built by ``pip install``, the first
run compiles nothing and imports no numba:

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    up-front           9.5     9.5      0.0     2.1    0.1      0.7   0.1     4.0   0.8
    warm               6.7     7.0      0.0     1.3    0.1      0.6   0.1     2.6   0.9
    old up-front      24.8    41.1     16.3     1.3    0.1      0.7   0.1    19.1   1.1
    old warm           9.6     9.9      0.0     1.4    0.1      0.8   0.1     3.2   1.1
    old up-front      27.7    44.9     17.2     1.4    0.1      0.7   0.1    20.0   1.2
    old warm           9.5     9.8      0.0     1.5    0.1      0.8   0.1     3.4   1.2
    up-front           7.7     8.0      0.0     1.5    0.1      0.6   0.1     2.9   1.2
    warm               7.6     7.9      0.0     1.4    0.1      0.7   0.1     2.8   1.2

First run 4.0 / 2.9 s of job time (goal <= 15 s; the first row's detect 2.1 s is the
page cache's: the fresh build's shared objects read from disk once), against 19.1 / 20.0
s before; warm 2.6 / 2.8 s (goal <= 3 s) against 3.2 / 3.4 s; the whole warm process
6.7-7.6 s against 9.5-9.6 s (numba's import and cache loading gone).

What is met and what is not (23 December 2026, this 2-core machine quiet, load 1.1-1.4;
"before": the code of af56ec9 run from a copy with PYTHONPATH, **from a directory
other than the repository's**, or ``python -c`` imports the checkout in the current
directory; before and after alternated, two runs each):

    variant     wall s   CPU s  compile  detect   link analysis  view   total  load
    before       29.9    49.0     21.2     0.9    0.1      0.9   0.1    24.4   1.2
    after        24.6    38.2     15.7     1.0    0.2      1.0   0.1    19.2   1.3
    before       33.7    53.8     23.7     1.4    0.1      0.9   0.1    28.1   1.4
    after        25.5    41.2     16.9     0.9    0.2      0.8   0.1    20.2   1.4
    lazy         36.4    36.6      0.0    17.5    4.4      5.2   0.1    30.2   1.1
    warm          7.6     7.9      0.0     0.8    0.1      0.8   0.1     2.6   1.0

- First run (goal <= 15 s of job time): 19.2-20.2 s, NOT met; 0.72-0.79x the time
  before (compile 15.7-16.9 s against 21.2-23.7 s).  The main job's kernels compiled
  one after the other in one process (``numba.core.event`` timers): 35.3 s of CPU
  before, 26.5 s after.  What went: numba's shape-error path (the str/unicode
  machinery, ~3 s per process) pulled in by array slice copies inside kernels
  (``a[:n] = b[:n]``, ``p_in[:] = p``: now element loops); one specialisation per
  literal constant argument of an inner njit call (``f(x, 1)`` and ``f(x, -1)``,
  ``True``/``False`` flags, a ``nact = 0`` reaching a call: ``_nb_outer_edge``,
  ``_nb_rim_shift``, ``_pairs``, ``_predict``, ``_projected``, ``_first_at_least``
  each compiled twice; now ``np.int64(...)``/``np.bool_(...)``); a stable
  ``np.argsort(kind="mergesort")`` of a few peaks (1.5 s; now an insertion sort).
  Results bit-identical (tests/test_cells_kernels.py, the sigmoid and linker tests).
  What is left: the bodies of _fit_scaled/_polish (4.3 s), _mle_kernel (4.4 s),
  _axis_edges (4.4 s), _run (3.2 s), _big_components (2.7 s); LLVM's optimisation
  level does not matter (NUMBA_OPT=1: -3 %).  The 15 s need either smaller kernels
  on the cold path or code compiled at install time.
- Warm (goal <= 3 s): 2.6 s of job time (7.6 s for the whole process with its
  imports, figures and report): met.
- Up-front compilation in two workers against lazy compilation in the stages:
  19.2-20.2 s against 30.2 s.

Later the same day (h/perf, load 7-12 from other jobs: wall clock is meaningless, CPU
time inflated ~1.4x; old = fc1d0d5, ``--versus /tmp/perf/main --variants up-front,warm
--repeats 2``, old and new taking turns):

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    old up-front      95.1    43.0     73.2     1.9    0.4      1.7   0.2    80.5   7.2
    old up-front      97.5    41.7     75.6     2.6    0.7      2.5   0.3    84.5   7.6
    up-front          99.8    39.8     78.9     2.6    0.3      2.3   0.3    86.8   8.2
    old warm          17.5     8.7      0.0     2.0    0.2      1.6   0.2     5.9   6.9
    warm              21.2     8.9      0.0     2.4    0.2      2.5   0.4     7.4   8.2

(the first round's new rows are left out: the sources were edited during it, which
invalidated its cache).  CPU of the first run 0.93-0.95x; the goal (<= 15 s of job time)
could not be measured on that machine and is not expected to be met: what changed is
small.  Changes, outputs bit-identical: _mle_kernel's steps and covariance pass in one
loop (one call site of _neighbour_light/_fisher for LLVM to inline: its compile CPU
0.82-0.91x with numpy's allocation functions already compiled); no np.full, np.arange,
np.ones, np.array([...]), array expression or slice copy left in the main job's kernels
(numba compiles each such function once per process and signature: 122 -> 91 functions
compiled for the whole table in one process); the cache probe reads the index (each
kernel was loaded twice; warm step's CPU 0.92x); one task per kernel, longest first.
``--kernels --versus /tmp/perf/main --repeats 2`` (the whole table, one process per
side and run): 24.4-28.4 s against 30.1-37.0 s, best of 2 0.81x (_mle_kernel 0.63x,
_fit_scaled 0.68x, _axis_edges 0.87x, _big_components 0.83x, _run 0.92x) at load ~7;
an earlier run at load ~12, before the segment edits, gave 1.06x (32.1 against 30.3):
on this machine the gain lies somewhere between nothing and a fifth.  The rest is the
kernels' own bodies.  Ways on, not taken: compiling in the background while the video is
read and the background estimated (the stages waiting only for their own kernels: needs
ptv.pipeline), or smaller kernels on the cold path (_fit_scaled/_polish inline
_projected at four call sites, _axis_edges two edge searches: folding the latter into
one call site gave nothing measurable).

Per kernel: ``--kernels [--versus DIR] [--repeats N]`` compiles each kernel of
ptv._compile.KERNELS in one fresh process with an empty cache, in the table's order,
and prints the CPU seconds of each (and the ratio to DIR's package).

Usage: python benchmarks/bench_first_run.py [--repeats N] [--variants up-front,lazy,warm]
       [--versus DIR] [--kernels]

The merged code of that evening against fc1d0d5, load 0.8-1.4 (the other jobs
stopped; this machine now runs fc1d0d5's first run in 23.7-24.9 s against 19.2-20.2 s
in the quiet table above, so absolute times are ~20 % slower than then; ``--versus
/tmp/perf/main --variants up-front,warm --repeats 2``, taking turns):

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    up-front          24.3    38.8     14.5     1.3    0.3      0.9   0.2    18.2   0.8
    warm               8.8     9.1      0.0     0.9    0.1      0.8   0.1     2.8   0.9
    old up-front      31.1    46.9     20.1     1.6    0.3      1.0   0.1    24.9   1.1
    old warm           9.8    10.1      0.0     1.2    0.1      1.1   0.1     3.5   1.1
    old up-front      30.2    47.6     19.5     1.1    0.2      0.9   0.1    23.7   1.3
    old warm          11.7    12.0      0.0     1.5    0.2      1.5   0.2     4.8   1.2
    up-front          28.8    46.8     18.0     1.4    0.3      1.3   0.2    22.4   1.4
    warm              10.5    10.8      0.0     1.3    0.1      0.9   0.1     3.3   1.3

First run 0.73-0.95x the old one's job time (compile 0.72-0.92x): 18.2-22.4 s, the
15 s goal NOT met; warm 2.8-3.3 s against the old 3.5-4.8 s in the same run.

24 December, 00:20-00:56 UTC ("perf" helper; the tracers' split for dark spots under the
Gaussian model had made the warm job 3.5-5.8 s): the machine at load 9-12 from other
jobs, so wall clock and the stages' timings are meaningless here (``--variants
up-front,warm --repeats 2 --versus /tmp/perf/main``, old = 0cbc7e1: warm job 9.7-27.7 s
old, 10.7-13.4 s new); CPU time of the whole process, old against new: first run
47.3-48.5 s against 48.7-49.3 s, warm 9.9-11.2 s against 9.5-11.8 s.  Measured instead
in one process per side (``analyze_video(cluster.avi, processes=1)`` warm, CPU time,
best of 3, the three sides taking turns twice; HEAD = 94e0adb, the split per frame):

    side              locate_block CPU s    whole analyze_video CPU s
    0cbc7e1 (old)        0.40  0.46              2.29  2.43
    94e0adb (HEAD)       0.99  0.92              2.93  2.73
    new                  0.56  0.53              2.49  2.42

The detection's regression cut by 3/4 (the split of a block's frames in one call per
pass; the failed fits' second chance as its own refit; the refits' stall rule per
window), bench_foreign's recall and link precision equal to HEAD's.  Warm on a quiet
machine not measured tonight: 0cbc7e1's 2.6 s scaled by the job CPU ratio (1.00-1.09)
gives 2.6-2.8 s, under the 3 s goal if that scaling holds.  First run unchanged (the
split's kernel without np.arange/np.zeros: not measurable at this load): the 15 s goal
NOT met.

24 December, 02:35-03:40 UTC ("perf" helper, against main 4a177d9 = "old" here; the
machine at load 8-10 from the other helpers all night, so wall clock and the stages'
timings are several times a quiet machine's and noisy; ``--variants up-front,warm
--versus <4a177d9> --repeats 1``):

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    up-front         111.7    47.0     91.9     2.8    0.3      1.4   0.3    97.8   8.1
    warm              19.1     9.3      0.0     2.6    0.3      1.4   0.3     6.4   7.8
    old up-front     131.9    52.9    100.4     4.2    0.4      3.0   0.6   110.1   8.9
    old warm          38.0    15.0      0.0     5.1    0.5      3.7   0.6    14.2   8.9

What had grown in the warm job since 0cbc7e1 (cProfile of ``analyze_video(cluster.avi,
processes=1)``, one process per side, the cache warm): the detection's refits of split
windows (``_fits._split_frames``: 17 MLE calls against 7), the cells' faint and dark
parts, more tracks (76 against 65: more orbit fits), and two serial steps with a cause
of their own, both cut, results bit-identical (summary.json's numbers and the tracks'
hash of the sample; bench_foreign base, dust-10, train-3 rows the same):
- the background step's noise pass (``_noise._clipped_pass``, 0.045 -> 0.19 s): its new
  kept-sample test used a short-circuit ``and``, which stopped the loop from
  vectorizing; with ``&`` it is 8x faster (144 -> 18 ms for 200 frames of 64 x 640);
- the orbit fits (``train_analysis``, the largest serial stage): scipy's ellipeinc on
  513 nodes computed again for the Jacobian at the point just evaluated, the nodes'
  sin/cos per call, and the frequency grid's normal equations by einsum's plain loops
  (now batched matmul, 3-6x faster): train_analysis 0.73-0.80 s CPU against 0.88-0.95.
Whole job in one process, CPU s, best of 3, sides taking turns four times: new 2.34-2.89
against old 2.63-3.61 (median ~0.88x).  On a quiet machine old was 2.9-3.2 s (brief of
this session): with ~0.88x the warm job would be ~2.6-2.8 s, the 2.7 s margin NOT shown
(not measurable here); the 3 s goal likely met.  The process around the job (warm CLI
run, CPU s, in-process marks): imports and the parser 1.8-2.2 (ptv.synth and ptv.bim
for their subcommands' options are 0.1 of it; the rest numpy, scipy, pandas, numba,
matplotlib, which the job needs), the job 3.0-3.8, the figures 3.1-4.1, report.html
0.01: nothing drawn twice; the figures' time is mostly matplotlib's streamplot (two
flow maps: every streamline ends on a blank bin, and matplotlib's interpolation does
that through numpy.ma scalar arithmetic, ~60 % of its time) and constrained layout;
both left (the same pictures wanted).
First run: NOT met, and not reachable by scheduling on 2 cores: the up-front step
keeps both cores busy with the kernels' compilation (~27-31 s CPU for ~15 s), so
overlapping the background step with it (way b) saves at most half that step (~0.3 s);
every kernel of the table is called by the cluster job (none to leave for later, way
c); what is left is compile CPU in the kernels' bodies (see above), in modules of other
helpers today (the sigmoid, the cells' axial edges and components, the linker) besides
_mle's.  ptv/detect/_refine.py split into _refine (windows, starts, pairs; re-exports),
_mle (MLE fit, split scan) and _centroid; tests/test_report_compile.py still fails when
a moved kernel (_centroid:_moments_kernel) is left out of the table (checked).

24 December, 05:30-06:40 UTC ("perf" helper, against main 95758b5 = "old"; load 7-9 from
the other helpers, so wall clock and the stages' timings are ~3x a quiet machine's;
``--variants warm --versus <95758b5> --repeats 2``, taking turns):

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    warm              23.8    11.8      0.0     3.6    0.3      1.7   0.3     8.5   7.7
    old warm          25.8    10.1      0.0     6.0    0.3      1.8   0.3    10.7   8.8
    old warm          31.8    12.3      0.0     6.8    0.4      2.2   0.4    13.1   8.6
    warm              29.1    11.0      0.0     4.3    0.4      2.2   0.4     9.8   8.3

Job time 0.75-0.79x the old one's (detect 0.60-0.63x; the process's CPU, with its
imports and figures, is noise at this load).  In one process (``analyze_video(cluster.avi,
processes=1)`` warm, three calls per side, the sides taking turns twice): CPU 2.71-3.49 s
against 3.67-4.81 s (~0.72x); n_tracks 77, d_RBC 9.917 um, period 0.04618 s, 8,803 track
positions both.  What went:
- the split's second spots on cells: of the 3,317 the split kept on the sample, 3,286 lay
  on an accepted cell (near_label > 0) and were dropped with it (counted stage by stage:
  none by the 0.5 sigma rule, the channel mask or the stale filter); the split's joint
  refit of them and their neighbours was nearly all of the split's cost.  Now no window
  whose candidate lies on a blob (``locate_block(near=)``'s label > 0) is split, and its
  frame still counts as one that found a second spot for the failed fits' second chance
  (without that: bench_foreign v3-T20 recall 0.953 -> 0.949, train-3 0.974 -> 0.972).
  Second spots tried on the sample 7,233 -> 30 (the 30 kept off the cells both ways).
  bench_foreign recall / link precision, old -> new: base 0.982 / 0.991 -> 0.983 / 0.991,
  fluorescence 0.964 / 0.953 -> 0.966 / 0.955, d6-T25 0.933 / 0.984 -> 0.932 / 0.984,
  v3-T20 0.953 / 0.986 -> 0.953 / 0.986, dust-10 0.979 / 0.984 -> 0.979 / 0.983, train-3
  0.974 / 0.974 -> 0.973 / 0.974 (walls, polarity, cells, d_RBC the same; orbits 11 -> 12,
  12 -> 11, 11 -> 12, 16, 14 -> 12, 8; periods within 0.1 %);
- the ring-fragment filter (``_rings._ring_fragments``): its screen a gather over the disc
  at the candidates instead of an erosion of the whole frame, flat indices, and the rows
  that fail a test left out of the next ones: 0.55-0.69x its CPU on the sample's 260
  frames, the same flags (0 of 22,175 candidates there; 1,142 of 1,850 on the rings frames
  of tests/test_rings_fragments.py, either polarity, diameters 5 and 7).
The warm goal: the lead's quiet 4.0-4.3 s scaled by ~0.72-0.79 gives ~2.9-3.4 s: the 3 s
goal likely only just met and the 2.7 s margin NOT met (not measurable here).  What is
left (cProfile at load 8, shares of the job): the cells' segmentation ~22 %, the orbit
fits ~15 % (six Levenberg-Marquardt starts per orbit), the candidates' filter ~8 %, the
ring filter ~5-8 %, the MLE fits ~5 %, the gap calibration ~8 %.  First run: not
touched (no kernel added or changed).

24 December, 09:41-09:43 UTC ("native-c" helper, h/native-c against h/integ 44d1252 =
"old", whose last seven numba kernels, the tracers' detection, compiled on the first run;
the machine shared with two other helpers, load 2.3-3.1, so wall clock runs ~1.0-1.3x
the CPU; ``--variants up-front,warm --versus <44d1252, built> --repeats 2``, taking turns):

    variant         wall s   CPU s  compile  detect   link analysis  view   total  load
    up-front           8.0     8.0      0.0     1.5    0.1      0.6   0.1     3.0   2.3
    warm               7.6     7.5      0.0     1.5    0.1      0.6   0.1     2.9   2.3
    old up-front      25.4    25.2     15.2     1.6    0.1      0.8   0.1    18.6   2.8
    old warm          10.2    10.0      0.0     1.6    0.1      0.7   0.1     3.4   2.8
    old up-front      22.5    22.2     12.0     1.5    0.1      0.6   0.1    15.0   3.1
    old warm          10.4    10.2      0.0     2.0    0.1      0.6   0.1     3.7   3.0
    up-front           8.3     8.2      0.0     1.4    0.1      0.7   0.1     3.0   2.8
    warm               8.8     8.7      0.0     1.7    0.1      0.7   0.1     3.3   2.8

- First run (goal <= 15 s of job time): 3.0 s, met (old 15.0-18.6 s, of which 12.0-15.2 s
  compiling): nothing is compiled any more (ptv._compile.KERNELS empty, no "compiling
  kernels (first run only)" step), the first run is a warm run.
- Warm (goal <= 3 s): job time 2.9-3.3 s against old 3.4-3.7 s in the same run: on the
  goal at this load, NOT shown below it with margin.  The whole CLI process: 7.6-8.8 s
  wall, 7.5-8.7 s CPU against 10.2-10.4 s and 10.0-10.2 s (0.75-0.85x): the process no
  longer imports numba (ptv.cli built every subcommand's parser, ``simulate``'s imported
  ptv.bim and numba) nor scipy.stats and scipy.signal (0.6-0.9 s: two Theil-Sen lines and
  the Savitzky-Golay coefficients, now ptv._theil and _derivative._savgol_deriv1, the same
  doubles), and loads no cached kernels.
- Outputs: tracks.parquet, cells.parquet and summary.json (timings aside) of the sample
  equal to old's; the ported kernels bit-identical to numba's on 494 recorded calls
  (tests/test_native_detect.py).
- ``lazy`` and ``--kernels`` have nothing left to measure for the main job (no kernel in
  the table); they stay for a kernel that comes back to it.

For the lead, on a quiet machine, one command (old = main before the merge):
``git -C /work/main archive <old> | tar -x -C /tmp/old && python
benchmarks/bench_first_run.py --variants up-front,warm --versus /tmp/old --repeats 2``.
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


# --kernels: each kernel of ptv._compile.KERNELS compiled in one fresh process, in the
# table's order (callees compiled by an earlier kernel are not paid twice, as in a
# worker), CPU seconds each (process time around Dispatcher.compile)
_KERNEL_DRIVER = """
import json, sys, time
import numba
numba.njit(lambda x: x + 1)(1.0)  # numba's own first-compile set-up, not any kernel's
import ptv._compile as C
out = {}
for key, _, sig in C.KERNELS:
    t = time.process_time()
    C._dispatcher(key).compile(C._signature(sig))
    out[key] = time.process_time() - t
print(json.dumps(out))
"""


def _env(cache_dir, root):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), PTV_QUIET="1", MPLBACKEND="Agg")
    if root is not None:  # an older copy of the package (--versus): first on the path
        env["PYTHONPATH"] = str(root)
    return env


def _run(variant, cache_dir, out_dir, root=None, label=None):
    env = _env(cache_dir, root)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    # cwd: a directory without a package (``python -c`` imports from the cwd first)
    proc = subprocess.run([sys.executable, "-c", _DRIVER, "lazy" if variant == "lazy" else "up-front",
                           str(VIDEO), str(out_dir)], env=env, capture_output=True, text=True,
                          cwd=str(out_dir.parent))
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{variant}: ptv analyze failed ({proc.returncode}): {proc.stderr[-2000:]}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    timings = json.loads((out_dir / "summary.json").read_text())["timings_s"]
    return {"variant": label or variant, "wall_s": wall, "cpu_s": cpu, "load": os.getloadavg()[0], **timings}


def _kernel_times(cache_dir, root, cwd):
    proc = subprocess.run([sys.executable, "-c", _KERNEL_DRIVER], env=_env(cache_dir, root), capture_output=True,
                          text=True, cwd=str(cwd))
    if proc.returncode != 0:
        raise SystemExit(f"--kernels failed: {proc.stderr[-2000:]}")
    return json.loads(proc.stdout.splitlines()[-1])


def kernels(args, tmp):
    """Per-kernel compile CPU, this package and (``--versus``) the older one, alternated."""
    sides = [("new", None)] + ([("old", Path(args.versus).resolve())] if args.versus else [])
    runs = {name: [] for name, _ in sides}
    for r in range(args.repeats):
        for name, root in sides[::-1] if r % 2 else sides:  # taking turns: a burst of load hits both
            runs[name].append(_kernel_times(tmp / f"kcache-{name}-{r}", root, tmp))
            print(f"{name} run {r + 1}: {sum(runs[name][-1].values()):.1f} s", flush=True)
    keys = list(runs["new"][0])
    best = {name: {k: min(run.get(k, float("nan")) for run in rs) for k in keys} for name, rs in runs.items()}
    print(f"\nCPU s to compile each kernel of ptv._compile.KERNELS in one fresh process (best of {args.repeats})\n")
    hdr = f"{'kernel':48s} " + " ".join(f"{name:>7s}" for name, _ in sides) + ("  new/old" if args.versus else "")
    print(hdr)
    for k in keys:
        line = f"{k:48s} " + " ".join(f"{best[name][k]:7.2f}" for name, _ in sides)
        if args.versus:
            line += f"  {best['new'][k] / best['old'][k]:7.2f}" if best["old"][k] > 0 else "      -"
        print(line)
    tot = {name: sum(best[name].values()) for name, _ in sides}
    print(f"{'total':48s} " + " ".join(f"{tot[name]:7.2f}" for name, _ in sides)
          + (f"  {tot['new'] / tot['old']:7.2f}" if args.versus else ""))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--variants", default="up-front,lazy,warm")
    ap.add_argument("--versus", metavar="DIR", help="also run the ptv package in DIR (an older copy, e.g. "
                    "git archive <commit> | tar -x -C DIR), taking turns with this one")
    ap.add_argument("--kernels", action="store_true", help="per-kernel compile CPU instead of the job")
    args = ap.parse_args(argv)
    variants = args.variants.split(",")
    rows = []
    with tempfile.TemporaryDirectory(prefix="ptv-first-run-") as tmp:
        tmp = Path(tmp)
        if args.kernels:
            return kernels(args, tmp)
        sides = [("", None)] + ([("old ", Path(args.versus).resolve())] if args.versus else [])
        for r in range(args.repeats):
            for side, root in sides[::-1] if r % 2 else sides:
                warm_cache = None
                tag = side.strip() or "new"
                for v in variants:
                    if v == "warm":
                        if warm_cache is None:  # fill a cache first (not timed)
                            warm_cache = tmp / f"cache-{tag}-warm-{r}"
                            _run("up-front", warm_cache, tmp / f"out-{tag}-fill-{r}", root)
                        cache = warm_cache
                    else:
                        cache = tmp / f"cache-{tag}-{v}-{r}"  # empty: a fresh install
                        if v == "up-front":
                            warm_cache = cache
                    out = tmp / f"out-{tag}-{v}-{r}"
                    out.mkdir()
                    rows.append(_run(v, cache, out / "run", root, label=side + v))
                    print(_line(rows[-1]), flush=True)
    print()
    print(f"{'variant':<14} {'wall s':>7} {'CPU s':>7} {'compile':>8} {'detect':>7} {'link':>6} {'analysis':>8} "
          f"{'view':>5} {'total':>7} {'load':>5}")
    for row in rows:
        print(_line(row))
    return 0


def _line(row):
    g = row.get
    return (f"{row['variant']:<14} {row['wall_s']:7.1f} {row['cpu_s']:7.1f} {g('compile_s', 0.0):8.1f} "
            f"{g('detect_s', 0.0):7.1f} {g('link_s', 0.0):6.1f} {g('analysis_s', 0.0):8.1f} {g('view_s', 0.0):5.1f} "
            f"{g('total_s', 0.0):7.1f} "
            f"{row['load']:5.1f}")


if __name__ == "__main__":
    sys.exit(main())
