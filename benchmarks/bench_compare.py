"""ptv compare: time and accuracy against a finer resolution (the speed/accuracy trade).

    python benchmarks/bench_compare.py [ANALYSIS_DIR] [--sizes 1.5 1.2 0.9]

ANALYSIS_DIR defaults to a fresh ``ptv analyze`` of sample_videos/cluster.avi.  For
each element size the whole comparison runs (solve, virtual tracers, field); the table
prints its time, the simulated period, the field's RMS difference from the
measurement, and the differences from the finest run (the error of the coarser ones).
"""

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("analysis", nargs="?")
    ap.add_argument("--sizes", type=float, nargs="+", default=[1.5, 1.2, 0.9])
    ap.add_argument("--max-seeds", type=int, default=8)
    args = ap.parse_args(argv)
    from ptv.compare import compare

    if args.analysis is None:
        from ptv.pipeline import analyze_video

        tmp = Path(tempfile.mkdtemp())
        analyze_video(ROOT / "sample_videos" / "cluster.avi", processes=1).save(tmp / "cluster", figures=False)
        args.analysis = tmp / "cluster"
    rows = []
    for h in sorted(args.sizes, reverse=True):
        t0 = time.perf_counter()
        c = compare(args.analysis, element_size_um=h, max_seeds=args.max_seeds)
        dt = time.perf_counter() - t0
        s = c.summary
        per = {o["particle"]: o["period_s"] for o in s["simulation"].get("orbits", [])}
        rows.append((h, s["simulation"]["n_unknowns"], dt, s["simulation"].get("period_s"),
                     s["simulation"]["mean_velocity_mm_s"], s["difference"].get("velocity_rms_rel"), per))
    fine = rows[-1]
    print(f"{'h um':>6} {'unknowns':>9} {'time s':>8} {'T_sim ms':>9} {'mean flow':>10} {'field RMS/v':>12} "
          f"{'max |dT|/T vs finest':>21} {'|d mean flow| vs finest':>24}")
    for h, n, dt, T, mean, rms, per in rows:
        common = set(per) & set(fine[6])
        dT = max((abs(per[p] - fine[6][p]) / fine[6][p] for p in common), default=np.nan)
        print(f"{h:6.2f} {n:9d} {dt:8.1f} {1e3 * (T or np.nan):9.2f} {mean:10.4f} {rms if rms is not None else np.nan:12.3f} "
              f"{dT:21.4f} {abs(mean - fine[4]) / fine[4]:24.5f}")
    print("goal: a pair comparison < 2 min at the default resolution")
    return 0


if __name__ == "__main__":
    sys.exit(main())
