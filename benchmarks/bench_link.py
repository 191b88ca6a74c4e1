"""Linking: ptv.track.link against trackpy.link on the same features.

Synthetic channel trajectories (80 x 1024 px, steps up to 8 px/frame, 5% missed
detections, position noise 0.1 px) at three densities.  Prints links/s and link
precision/recall against the true ids, for ptv (with a cell-velocity prior) and for
trackpy (plain, with a search range covering the largest step, and with its
NearestVelocityPredict predictor), measured in the same run.

    python benchmarks/bench_link.py [--frames 500]
    python benchmarks/bench_link.py --against OLD_DIR   # link_arrays of OLD_DIR/ptv against this one

24 December 2026 (h/linker against main 95758b5, ``--against``, load 8, two runs): the
pipeline's input of a croissant video (16075 positions, 500 frames), ids identical, 30.6
vs 40.2 ms and 43.5 vs 46.3 ms (old vs new, best of 5 each: 0.76x and 0.94x, the machine's
noise; the default path only checks that the ambiguity rule is off).  With
``ptv.track._link.AMBIGUITY = 1`` link_arrays takes 1.1-2.6x as long on bench_foreign's
inputs (``bench_switches.py``'s ms column: each ambiguous component solved once more per
link), still well under a second per 540-frame video.
"""

import argparse
import importlib.util
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from ptv.track import channel_trajectories, link, link_accuracy


def run(name, fn, feats):
    t = time.perf_counter()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            out = fn(feats.copy())
    except Exception as exc:  # trackpy's subnet search gives up in dense scenes
        return name, float("nan"), {"precision": float("nan"), "recall": float("nan")}, type(exc).__name__
    dt = time.perf_counter() - t
    acc = link_accuracy(out)
    return name, acc["n_found"] / dt, acc, ""


def against(old_dir, repeats=5):
    """link_arrays of ``old_dir``'s ptv against this one on the pipeline's input."""
    import ptv
    import ptv.track
    from ptv.synth import make_scene, write_synthetic
    from ptv.track import _link as new

    spec = importlib.util.spec_from_file_location("old_link", Path(old_dir) / "ptv/track/_link.py")
    old = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(old)
    calls = []

    def capture(frames, coords, search_range, **kw):
        calls.append((frames.copy(), coords.copy(), search_range, kw))
        return new.link_arrays(frames, coords, search_range, **kw)

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "scene.avi"
        write_synthetic(path, make_scene("croissant", frame_shape=(80, 1024), tracers_in_view=30), 500, seed=5)
        real, ptv.track.link_arrays = ptv.track.link_arrays, capture
        try:
            ptv.analyze_video(path, processes=1)
        finally:
            ptv.track.link_arrays = real
    (frames, coords, search_range, kw), = calls
    n_frames = len(np.unique(frames))
    best = {"old": np.inf, "new": np.inf}
    ids = {}
    for _ in range(repeats):
        for name, mod in (("old", old), ("new", new)):
            t = time.perf_counter()
            ids[name] = mod.link_arrays(frames, coords, search_range, **kw)
            best[name] = min(best[name], time.perf_counter() - t)
    same = np.array_equal(ids["old"], ids["new"])
    print(f"link_arrays on the pipeline's input: {len(frames)} positions in {n_frames} frames, "
          f"search range {search_range:.2f} px, memory {kw['memory']}, best of {repeats}")
    for name in ("old", "new"):
        print(f"  {name}: {best[name] * 1e3:8.1f} ms  ({best[name] / n_frames * 1e6:6.1f} us/frame)")
    print(f"  speed-up {best['old'] / best['new']:.2f}x; ids identical: {same}")


def main():
    import trackpy as tp

    tp.quiet()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--against", metavar="OLD_DIR", help="time link_arrays against OLD_DIR/ptv instead")
    args = ap.parse_args()
    if args.against:
        against(args.against)
        return
    methods = [
        ("ptv.link (prior 4 px/frame, r 3)", lambda f: link(f, 3.0, memory=3, prior=(4.0, 0.0))),
        ("trackpy.link (r 9, adaptive)", lambda f: tp.link(f, 9.0, memory=3, adaptive_stop=1.0, adaptive_step=0.9)),
        ("trackpy NearestVelocityPredict (r 3)",
         lambda f: tp.predict.NearestVelocityPredict().link_df(f, 3.0, memory=3, adaptive_stop=0.5, adaptive_step=0.9)),
    ]
    print(f"{'tracers':>8}  {'method':<38}{'links/s':>12}{'precision':>11}{'recall':>9}  note")
    for n in (30, 100, 200):
        feats = channel_trajectories(args.frames, n, rng=np.random.default_rng(n))
        rows = [run(name, fn, feats) for name, fn in methods]
        base = rows[1][1]
        for name, rate, acc, note in rows:
            ratio = f"  {rate / base:.1f}x trackpy" if np.isfinite(rate) and np.isfinite(base) and name.startswith("ptv") else ""
            print(f"{n:>8}  {name:<38}{rate:>12,.0f}{acc['precision']:>11.4f}{acc['recall']:>9.4f}  {note}{ratio}")


if __name__ == "__main__":
    main()
