"""Synthetic tracks of tracers trapped between two cells, as a linker leaves them.

Nested ellipses in the pair's co-moving frame (upper and lower vortex), all run at one
period at a uniform phase rate (as ptv.synth's pair orbits), with localization noise,
broken into short fragments separated by gaps, plus tracers passing through the gap
and false partial "orbits" (arcs of the wrong period).
"""

import numpy as np
import pandas as pd

FPS = 9000.0
LOOPS = ((2.0, 1.4), (1.5, 1.0), (1.0, 0.7), (2.4, 1.7))  # semi-axes (um) along x and y


def broken_orbits(rng, *, period_s=0.051, n_frames=540, loops=LOOPS, noise_um=0.03, fragment=(20, 90),
                  gap=(3, 60), centre_y_um=1.9):
    """Fragments of trapped tracers: DataFrame ``particle, frame, t_s, x_gap_um, y_gap_um,
    pair`` and the tracer of each fragment ``{particle: (loop, side)}``."""
    rows, truth, pid = [], {}, 0
    w = 2 * np.pi / (period_s * FPS)
    f = np.arange(n_frames)
    for k, (a, b) in enumerate(loops):
        for side in (1, -1):  # the two vortices of the gap turn opposite ways
            phase = rng.uniform(0, 2 * np.pi)
            x = a * np.cos(w * f + phase) + rng.normal(0, noise_um, f.size)
            y = side * (centre_y_um + b * np.sin(w * f + phase)) + rng.normal(0, noise_um, f.size)
            i = int(rng.integers(0, 30))
            while i < n_frames:
                n = int(rng.integers(*fragment))
                sl = slice(i, min(i + n, n_frames))
                rows.append(pd.DataFrame({"particle": pid, "frame": f[sl], "x_gap_um": x[sl], "y_gap_um": y[sl]}))
                truth[pid] = (k, side)
                pid += 1
                i += n + int(rng.integers(*gap))
    out = pd.concat(rows, ignore_index=True)
    return out.assign(t_s=out["frame"] / FPS, pair=0), truth


def distractors(rng, first_id, *, n_frames=540, noise_um=0.03, false_period_s=0.0183):
    """A false partial "orbit" (0.55 of a turn of an 18.3 ms arc near a cell, as seen on
    independently rendered footage) and tracers passing through the gap's frame."""
    rows = []
    f = np.arange(200, 200 + int(0.55 * false_period_s * FPS))
    w = 2 * np.pi / (false_period_s * FPS)
    rows.append(pd.DataFrame({"particle": first_id, "frame": f, "x_gap_um": 3.6 + 0.5 * np.cos(w * f),
                              "y_gap_um": 0.4 * np.sin(w * f)}))
    for k in range(3):  # passing: 0.2-0.4 um/frame relative to the cells, along the walls
        f = np.arange(40 * k, 40 * k + 60)
        rows.append(pd.DataFrame({"particle": first_id + 1 + k, "frame": f,
                                  "x_gap_um": -6.0 + (0.2 + 0.1 * k) * (f - f[0]),
                                  "y_gap_um": 5.0 - 0.2 * k + 0.0 * f}))
    out = pd.concat(rows, ignore_index=True)
    out[["x_gap_um", "y_gap_um"]] += rng.normal(0, noise_um, (len(out), 2))
    return out.assign(t_s=out["frame"] / FPS, pair=0)


def codec_jitter(rng, first_id, *, n=8, noise_um=0.03, period_s=0.002, amplitude_um=0.2):
    """Short tracks of a tracer image jumping back and forth, as H.264's skipped blocks
    leave them (bench_robustness's h264-crf23: 11-17 frames, fitted as half a turn or
    more of a 1.7-3.6 ms "orbit", 0.2 um across): ``n`` fragments of 11-17 frames, each a
    small loop of ``period_s`` somewhere in the gap."""
    rows = []
    w = 2 * np.pi / (period_s * FPS)
    for k in range(n):
        f = np.arange(30 + 60 * k, 30 + 60 * k + int(rng.integers(11, 18)))
        x0, y0 = rng.uniform(-3.0, 3.0), rng.choice([-1, 1]) * rng.uniform(0.5, 3.5)
        ph = rng.uniform(0, 2 * np.pi)
        rows.append(pd.DataFrame({"particle": first_id + k, "frame": f,
                                  "x_gap_um": x0 + amplitude_um * np.cos(w * f + ph),
                                  "y_gap_um": y0 + amplitude_um * np.sin(w * f + ph)}))
    out = pd.concat(rows, ignore_index=True)
    out[["x_gap_um", "y_gap_um"]] += rng.normal(0, noise_um, (len(out), 2))
    return out.assign(t_s=out["frame"] / FPS, pair=0)
