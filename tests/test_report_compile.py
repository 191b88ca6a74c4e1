"""The first run's compilation step (ptv._compile) and the main job without numba.

Since issue 14 every kernel the README's main job calls is compiled at install time
(Cython): nothing is left for the first run to compile, ``ensure_compiled`` returns at
once (no "compiling kernels (first run only)" step) and neither ``ptv analyze`` nor
``analyze_video`` imports numba at all (it cost 0.4-0.6 s of every run to import, and
its kernels' loading more).  The step's machinery still works for kernels passed to it.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest


HERE = Path(__file__).resolve().parent
CLUSTER = HERE.parents[0] / "sample_videos" / "cluster.avi"


def _python(code, *args, env=None):
    proc = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True,
                          cwd=str(HERE), env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout.splitlines()[-1])


def test_nothing_is_left_to_compile_and_numba_is_not_imported():
    out = _python("import json, sys, ptv, ptv.pipeline, ptv.cli, ptv._compile as C\n"
                  "t = C.ensure_compiled()\n"
                  "print(json.dumps({'t': t, 'n': len(C.KERNELS), 'numba': 'numba' in sys.modules}))")
    assert out == {"t": 0.0, "n": 0, "numba": False}


# the job through the command line in a fresh process (an earlier test of this pytest
# process may have imported numba); it must reach the paths whose kernels only some
# scenes call: the split of windows hiding a second spot (dark spots under the Gaussian
# model: its scan and its refit)
_JOB = """
import json, sys, tempfile
import ptv.detect._fits as fits
from ptv.cli import main

reached = {"scan": 0, "refit": 0}
scan, refit = fits.split_scan, fits._refine_frames
def counted_scan(*a, **kw):
    reached["scan"] += int(kw["check"].any())
    return scan(*a, **kw)
def counted_refit(*a, **kw):
    reached["refit"] += 1
    return refit(*a, **kw)
fits.split_scan, fits._refine_frames = counted_scan, counted_refit
with tempfile.TemporaryDirectory() as out:
    code = main(["analyze", sys.argv[1], "-q", "-o", out])
    steps = json.load(open(out + "/summary.json"))["timings_s"]
print(json.dumps({"code": code, "numba": sorted(m for m in sys.modules if m.split(".")[0] == "numba")[:5],
                  "reached": reached, "compile_s": steps["compile_s"]}))
"""


@pytest.mark.slow
def test_ptv_analyze_runs_without_numba():
    out = _python(_JOB, CLUSTER, env=dict(os.environ, PTV_QUIET="1", MPLBACKEND="Agg"))
    assert out["code"] == 0
    assert out["numba"] == []  # not one numba module imported
    assert out["compile_s"] == 0.0
    # the split ran (its chi-square/scan passes and a refit): its kernels were called
    assert out["reached"]["scan"] >= 2 and out["reached"]["refit"] >= 1, out["reached"]


_OWN = """
import json, sys
import ptv._compile as C
table = [("_numba_kernel:scaled_sum", 0.1, "(Array(float64, 1, 'C'), float64)")]
disp = C._dispatcher(table[0][0])
args = tuple(C._signature(table[0][2]))
before = C._cached(disp, args)
t = C.ensure_compiled(kernels=table, processes=int(sys.argv[1]))
print(json.dumps({"before": before, "t": t, "after": C._cached(disp, args),
                  "loaded": args in disp.overloads, "none": C._cached(object(), ())}))
"""


@pytest.mark.parametrize("processes", [1, 2])
def test_ensure_compiled_still_compiles_the_kernels_it_is_given(tmp_path, processes):
    # an empty cache: compiled (in workers with processes=2), written to the cache and
    # loaded; a second fresh process finds it cached and compiles nothing
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path))
    first = _python(_OWN, processes, env=env)
    assert first["before"] is False and first["t"] > 0.0 and first["after"] is True and first["loaded"]
    assert first["none"] is None  # no numba cache: "cannot tell", not a guess
    second = _python(_OWN, processes, env=env)
    assert second["before"] is True and second["t"] == 0.0 and second["loaded"]
