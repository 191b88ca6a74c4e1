"""Channel walls on every appearance (issue 15): the wall error in px, before and after.

Run:  python benchmarks/bench_walls.py [NAME-FRAGMENT ...]

Each case of ``tests/_walls_scenes.py`` (footage drawn with numpy, independent of
ptv.synth's look: dark or bright refraction lines, steps to a darker or brighter
outside, both, vignetting, a gradient along x, flicker, 16-bit, MJPEG, tilt, other
line and step shapes) is rendered (60 frames of 80 x 256 px, 0.23 um/px, a 12 um
channel: 52.2 px), its background estimated, and the walls found by

* ``before``: ``find_walls`` as it was before issue 15 (dark lines only; read from
  git at commit b2a396c, skipped when that commit is not in the repository),
* ``after``: ``ptv.detect.find_walls`` now, and
* ``motion``: ``walls_from_motion`` on the same frames (the fallback cue, with its
  stated uncertainty),

all in the same run.  The error is the largest distance of either wall's row from the
truth (the row of the physical wall, y = +-width/2), at the first and the last
column.  Then the cases without walls in view, which must give no walls.
"""

import subprocess
import sys
import time
import types
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from _walls_scenes import CASES, WallScene, frames, wall_error  # noqa: E402

from ptv.detect import estimate_background, find_walls, motion_map, walls_from_motion  # noqa: E402

BEFORE_COMMIT = "b2a396c"


def _old_find_walls():
    try:
        src = subprocess.run(["git", "-C", str(ROOT), "show", f"{BEFORE_COMMIT}:ptv/detect/_background.py"],
                             capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return None
    # only the walls' part (the background's numba kernels cannot be cached from a string)
    head = ("import dataclasses, math, warnings\nimport numpy as np\nfrom scipy import ndimage, signal\n"
            "from ptv.errors import InputError\nfrom ptv.detect import Background, ChannelScaleWarning\n"
            "_MAD_TO_SIGMA = 1.4826\n")
    body = src[src.index("@dataclasses.dataclass(frozen=True)\nclass ChannelWalls"):]
    mod = types.ModuleType("old_walls")
    exec(compile(head + body, "old_walls.py", "exec"), mod.__dict__)
    return mod.find_walls


def main(only):
    old = _old_find_walls()
    warnings.simplefilter("ignore")
    print(f"{'appearance':40s} {'before':>10s} {'after':>7s} {'motion (said)':>15s}  appearance found   ms")
    worst = 0.0
    for name, s in CASES.items():
        if only and not any(o in name for o in only):
            continue
        fr = frames(s, 60, seed=1)
        bg = estimate_background(fr, n_frames=60, warn=False)
        if old is not None:
            w0 = old(bg.image, um_per_px=s.um_per_px, channel_width_um=s.width_um, warn=False)
            before = f"{wall_error(w0, s):.2f}" if w0 else "none"
        else:
            before = "-"
        t = time.perf_counter()
        w1 = find_walls(bg, um_per_px=s.um_per_px, channel_width_um=s.width_um, warn=False)
        ms = 1e3 * (time.perf_counter() - t)
        after = f"{wall_error(w1, s):.2f}" if w1 else "none"
        worst = max(worst, wall_error(w1, s) if w1 else np.inf)
        wm = walls_from_motion(motion_map(fr, bg), um_per_px=s.um_per_px)
        motion = f"{wall_error(wm, s):.1f} ({wm.uncertainty_px:.1f})" if wm else "none"
        print(f"{name:40s} {before:>10s} {after:>7s} {motion:>15s}  {w1.appearance:18s} {ms:4.0f}")
    print(f"largest error after: {worst:.2f} px (goal: 1 px)")
    print()
    print("no walls in view (must be none):")
    for name, s in {
        "beads on a slide": WallScene(walls=False, tracers_everywhere=True, n_tracers=30),
        "beads on a slide, vignetting 20 %": WallScene(walls=False, tracers_everywhere=True, n_tracers=30,
                                                       vignetting=0.2),
        "channel wider than the frame (40 rows)": WallScene(rows=40, outside=0.7, axis_offset_px=0.0),
        "walls just outside (48 rows)": WallScene(rows=48, outside=0.7, axis_offset_px=0.0, vignetting=0.2),
        "one wall in view": WallScene(rows=60, outside=0.7, axis_offset_px=12.0),
    }.items():
        fr = frames(s, 60, seed=2)
        bg = estimate_background(fr, n_frames=60, warn=False)
        w0 = old(bg.image, um_per_px=s.um_per_px, warn=False) if old is not None else None
        w1 = find_walls(bg, um_per_px=s.um_per_px, warn=False, frames=fr)
        b = "-" if w0 is None else (f"walls {w0.width_px:.1f} px apart" if w0 else "none")
        print(f"  {name:40s} before: {b:22s} after: {'WALLS' if w1 else 'none'} ({w1.reason})")


if __name__ == "__main__":
    main(sys.argv[1:])
