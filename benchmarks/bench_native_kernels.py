"""The kernels compiled at install time (Cython) against the numba ones they replaced, warm.

Two measures, each in fresh processes, this package and an older copy (``--versus DIR``:
the numba kernels, their cache filled by a first untimed call) taking turns:

- ``kernels``: each kernel on the calls recorded in tests/data/native_kernels.npz (the
  main job's calls on reduced data and the edge cases; ``--data``: another recording, e.g.
  tests/data/native_detect.npz, the detection's kernels), ``--calls`` times over; CPU
  seconds per kernel (process time; the first call of each, numba's loading, untimed);
- ``job``: ``analyze_video(cluster.avi, processes=1)`` in one process, its CPU time (the
  job called once untimed first: imports, caches, numba's loading), ``--repeats`` calls.

Usage: python benchmarks/bench_native_kernels.py --versus DIR [--rounds 3] [--calls 20] [--what kernels,job]
       [--data tests/data/native_detect.npz]
(run it from outside any repository directory: ``python -c`` imports the cwd's checkout).
"""

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "tests" / "data" / "native_kernels.npz"
VIDEO = ROOT / "sample_videos" / "cluster.avi"

_KERNELS = """
import importlib, json, sys, time
import numpy as np
sys.path.insert(0, sys.argv[3])
from test_native_kernels import _arg
with np.load(sys.argv[1]) as z:
    arrays = {k: z[k] for k in z.files}
meta = json.loads(str(arrays.pop("meta")))
reps = int(sys.argv[2])
out = {}
for key in sorted({c["kernel"] for c in meta}):
    module, name = key.split(":")
    fn = getattr(importlib.import_module(module), name)
    calls = [[None if k == "x" else _arg(k, arrays[c["in"][j]], c["readonly"][j]) for j, k in enumerate(c["args"])]
             for c in meta if c["kernel"] == key]
    for args in calls:
        fn(*args)  # numba: loaded from its cache (compiled on the untimed warm-up run)
    t = time.process_time()
    for _ in range(reps):
        for args in calls:
            fn(*args)
    out[key] = time.process_time() - t
print(json.dumps(out))
"""

_JOB = """
import json, sys, time
from ptv.pipeline import analyze_video
analyze_video(sys.argv[1], processes=1)
out = []
for _ in range(int(sys.argv[2])):
    t = time.process_time()
    analyze_video(sys.argv[1], processes=1)
    out.append(time.process_time() - t)
print(json.dumps(out))
"""


def _run(code, args, root, cwd):
    env = dict(os.environ, PTV_QUIET="1", MPLBACKEND="Agg")
    if root is not None:
        env["PYTHONPATH"] = str(root)
    else:
        env.pop("PYTHONPATH", None)
    proc = subprocess.run([sys.executable, "-c", code, *args], env=env, capture_output=True, text=True, cwd=cwd)
    if proc.returncode != 0:
        raise SystemExit(proc.stderr[-3000:])
    return json.loads(proc.stdout.splitlines()[-1])


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--versus", required=True, metavar="DIR")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--calls", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=1, help="job calls per process")
    ap.add_argument("--what", default="kernels,job")
    ap.add_argument("--data", default=str(DATA), help="the recorded calls (default tests/data/native_kernels.npz; "
                    "the detection's: tests/data/native_detect.npz)")
    args = ap.parse_args(argv)
    what = args.what.split(",")
    cwd = str(Path(args.versus).resolve().parent)
    sides = [("new", None), ("old", Path(args.versus).resolve())]
    tests = str(ROOT / "tests")
    if "kernels" in what:
        for _name, root in sides:  # warm-up: numba's cache filled for the old side
            _run(_KERNELS, [args.data, "1", tests], root, cwd)
    kern = {n: [] for n, _ in sides}
    job = {n: [] for n, _ in sides}
    for r in range(args.rounds):
        for name, root in sides[::-1] if r % 2 else sides:
            if "kernels" in what:
                kern[name].append(_run(_KERNELS, [args.data, str(args.calls), tests], root, cwd))
            if "job" in what:
                job[name] += _run(_JOB, [str(VIDEO), str(args.repeats)], root, cwd)
            print(f"round {r + 1} {name} done (load {os.getloadavg()[0]:.1f})", flush=True)
    if "kernels" in what:
        print(f"\nCPU s per kernel, {args.calls} x the recorded calls, each round (new | old), load "
              f"{os.getloadavg()[0]:.1f}\n")
        for key in kern["new"][0]:
            nw = [k[key] for k in kern["new"]]
            od = [k[key] for k in kern["old"]]
            print(f"{key:46s} " + " ".join(f"{v:6.3f}" for v in nw) + " | " + " ".join(f"{v:6.3f}" for v in od)
                  + f"   best new/old {min(nw) / min(od):5.2f}")
        tn = [sum(k.values()) for k in kern["new"]]
        to = [sum(k.values()) for k in kern["old"]]
        print(f"{'total':46s} " + " ".join(f"{v:6.3f}" for v in tn) + " | " + " ".join(f"{v:6.3f}" for v in to)
              + f"   best new/old {min(tn) / min(to):5.2f}")
    if "job" in what:
        print("\nwarm analyze_video(cluster.avi, processes=1), CPU s per call (new | old)")
        print(" ".join(f"{v:.2f}" for v in job["new"]) + " | " + " ".join(f"{v:.2f}" for v in job["old"])
              + f"   best new/old {min(job['new']) / min(job['old']):.2f}")


if __name__ == "__main__":
    main()
