"""Per-frame cost of cell detection and tracer localization on 80 x 1024 frames.

A synthetic croissant scene (``ptv.synth.make_scene("croissant", frame_shape=(80,
1024))``, seed 5) is rendered once; its background and walls are estimated as the
pipeline does; then each step is timed per frame (median over the frames, after one
warm-up pass that compiles the numba kernels):

- ``estimate_background`` on all the frames (once per video: ms per call);
- ``detect_cells`` (with walls, as ``ptv.analyze_video`` calls it);
- the near-label image the pipeline builds from the labels (label of the cell within
  2 px; ``ptv.detect.cells.near_labels`` where it exists, else the pipeline's
  full-frame ``distance_transform_edt``);
- where the package has them, ``ptv.detect.cells.detect_cells_block`` (with the
  near labels) and ``ptv.detect._locate.locate_block`` on blocks of 64 frames, as the
  pipeline could call them (mean ms per frame of both together);
- ``locate_tracers`` as the pipeline calls it (the channel 1 px inside the walls as
  the mask, the scene's polarity, sigma fitted on the first frame and then fixed) with
  ``refine="mle"`` and ``refine="fast"``, and with ``"mle"`` and sigma free per frame.

With ``--against DIR`` the same frames are also run through the ``ptv`` package found
in DIR (e.g. a ``git worktree``/``git archive`` of an earlier commit), in the same
process run, so that the before/after ratios are measured side by side:

    python benchmarks/bench_frame.py [--frames 100] [--against /tmp/ptv_old] [--repeat 2]
"""

import argparse
import subprocess
import sys

CHILD = r"""
import json, sys, time, warnings
import numpy as np
sys.path.insert(0, sys.argv[1]) if sys.argv[1] else None
import ptv
from ptv.detect import detect_cells, estimate_background, find_walls, locate_tracers
from ptv.synth import make_scene, render
from scipy import ndimage

n = int(sys.argv[2])
scene = make_scene("croissant", frame_shape=(80, 1024), tracers_in_view=30)
frames, truth = render(scene, n, seed=5)
um = scene.um_per_px
with warnings.catch_warnings():
    warnings.simplefilter("ignore")
    estimate_background(frames)  # warm-up
    t = time.perf_counter(); bg = estimate_background(frames); t_bg = time.perf_counter() - t
    walls = find_walls(bg, um_per_px=um)
inside = walls.inside(frames.shape[1:], margin_px=1.0) if walls else None  # as the pipeline
polarity = scene.optics.polarity  # the sidecar's tracer_polarity, which the pipeline uses
diameter = max(5, int(round(0.8 / um)))  # as ptv.pipeline.default_diameter
diameter += 1 - diameter % 2


def t_cells(f, i):
    return detect_cells(f, bg, walls, frame_index=i, um_per_px=um)


try:
    from ptv.detect.cells import near_labels
except ImportError:  # an older ptv: the pipeline's full-frame transform
    near_labels = None


def t_near(labels):
    if not labels.any():
        return None
    if near_labels is not None:
        return near_labels(labels, 2.0)
    dist, (iy, ix) = ndimage.distance_transform_edt(labels == 0, return_indices=True)
    return np.where(dist <= 2.0, labels[iy, ix], 0)


out = {"module": ptv.__file__, "background": 1e3 * t_bg}
for rep in range(2):  # first pass warms up (numba caches, lru caches)
    tc, tn, tm, tf, tfree, ncell, nspot, sig = [], [], [], [], [], 0, 0, None
    for i, f in enumerate(frames):
        t = time.perf_counter(); cells, labels = t_cells(f, i); tc.append(time.perf_counter() - t)
        t = time.perf_counter(); t_near(labels); tn.append(time.perf_counter() - t)
        # as the pipeline: sigma fitted on the first frame, then fixed
        t = time.perf_counter(); a = locate_tracers(f, diameter, polarity=polarity, mask=inside, frame=i, refine="mle", sigma=sig); tm.append(time.perf_counter() - t)
        t = time.perf_counter(); b = locate_tracers(f, diameter, polarity=polarity, mask=inside, frame=i, refine="fast", sigma=sig); tf.append(time.perf_counter() - t)
        t = time.perf_counter(); locate_tracers(f, diameter, polarity=polarity, mask=inside, frame=i, refine="mle"); tfree.append(time.perf_counter() - t)
        if sig is None and a.attrs.get("n_candidates", 0):
            sig = a.attrs["sigma"]
        ncell += len(cells); nspot += len(a)
# the pipeline's per-block calls, where this ptv has them: cells + near labels, tracers
try:
    from ptv.detect.cells import detect_cells_block
    from ptv.detect._locate import locate_block
except ImportError:
    detect_cells_block = None
tb = []
if detect_cells_block is not None:
    for rep in range(2):
        tb, pol, sg = [], polarity, None
        for s0 in range(0, n, 64):
            block = frames[s0:s0 + 64]
            t = time.perf_counter()
            _, labels, near = detect_cells_block(block, bg, walls, start=s0, margin_px=2.0, um_per_px=um)
            _, pol, sg = locate_block(block, diameter, polarity=pol, mask=[inside] * len(block), start=s0,
                                      sigma=sg, near=near)
            tb.append((time.perf_counter() - t) / len(block))
ms = lambda v: 1e3 * float(np.median(v))
out["block"] = 1e3 * float(np.mean(tb)) if tb else float("nan")
out.update(cells=ms(tc), near=ms(tn), mle=ms(tm), fast=ms(tf), free=ms(tfree), n_cells=ncell / n, n_spots=nspot / n)
print(json.dumps(out))
"""


def run(path, frames):
    import json

    r = subprocess.run([sys.executable, "-c", CHILD, path, str(frames)], capture_output=True, text=True)
    if r.returncode:
        raise RuntimeError(r.stderr[-3000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--against", default=None, help="directory holding an older ptv package")
    ap.add_argument("--repeat", type=int, default=2, help="runs of each, alternating")
    args = ap.parse_args()
    # Alternating runs, the fastest of each kept: the machine may be shared, and
    # its load drifts between runs.
    which = {"before": args.against, "now": ""} if args.against else {"now": ""}
    rows = {}
    for _ in range(args.repeat):
        for name, path in which.items():
            r = run(path, args.frames)
            rows[name] = r if name not in rows else {
                k: min(v, r[k]) if isinstance(v, float) else v for k, v in rows[name].items()}
    print(f"{args.frames} frames of 80 x 1024 (croissant scene), median ms per frame\n")
    keys = [("cells", "detect_cells"), ("near", "near-label image"), ("mle", "locate_tracers mle"),
            ("fast", "locate_tracers fast"),
            ("free", "  mle, sigma free"), ("background", "estimate_background*"),
            ("block", "per-block calls**")]
    print(f"{'step':<22}" + "".join(f"{k:>10}" for k in rows) + ("   ratio" if len(rows) == 2 else ""))
    for key, label in keys:
        line = f"{label:<22}" + "".join(f"{r[key]:>10.2f}" if r[key] == r[key] else f"{'-':>10}"
                                          for r in rows.values())
        if len(rows) == 2 and rows["before"][key] == rows["before"][key]:
            line += f"   {rows['before'][key] / rows['now'][key]:5.2f}x"
        print(line)
    print(f"  * once per video, on all {args.frames} frames (ms per call, not per frame)")
    print("  ** detect_cells_block (with near labels) + locate_block (mle) on blocks of 64, per frame")
    for r in rows.values():
        print(f"  ({r['module']}: {r['n_cells']:.2f} cells/frame, {r['n_spots']:.1f} spots/frame)")


if __name__ == "__main__":
    main()
