"""The close-pair split's second round (``ptv.detect._fits._SPLIT_ROUNDS``).

A window's scan adds one spot, at its largest score.  Where a close pair has a third
tracer beside it, that spot may go to the third tracer's flank, and the pair stays
merged; a second round scans the windows the first one refitted.  The frame: 24 triplets
on 96 x 512 px (test_locate_split_gaussian's camera: 1800 e/px, read noise 6 e, sigma
0.8 px, 55 % contrast), each a pair 3 px apart and a third tracer 2.75 px from one of
the pair, at right angles to the pair's line (the geometry where the second round was
seen to matter; at 2.5 px neither round resolves them, at 3 px the first alone nearly
does).
"""

import numpy as np
from scipy.spatial import cKDTree

import ptv.detect._fits as fits
from ptv.detect import locate_tracers
from ptv.synth._spots import spot_expectation

PHOTONS, READ_E, LEVEL, SIGMA = 1800.0, 6.0, 0.6, 0.8
SEP, THIRD = 3.0, 2.75


def _frame(rng):
    pos = []
    for k in range(24):
        x0, y0 = 20 + 20 * k + rng.uniform(0, 1), 20 + 25 * (k % 3) + rng.uniform(0, 1)
        th = rng.uniform(0, np.pi)
        dx, dy = 0.5 * SEP * np.cos(th), 0.5 * SEP * np.sin(th)
        b = (x0 + dx, y0 + dy)
        ph = th + np.pi / 2
        pos += [(x0 - dx, y0 - dy), b, (b[0] + THIRD * np.cos(ph), b[1] + THIRD * np.sin(ph))]
    amp = 0.55 * 2 * np.pi * SIGMA**2
    mu = spot_expectation((96, 512), pos, sigma_px=SIGMA, counts=amp, background=1.0, polarity="dark")
    e = rng.poisson(mu * PHOTONS) + rng.normal(0.0, READ_E, mu.shape)
    return np.clip(np.rint(e * LEVEL * 255 / PHOTONS), 0, 255).astype(np.uint8), np.array(pos)


def _run(rounds, monkeypatch, n_frames=10, seed=11):
    """Tracers found within 1 px, tracers, detections farther than 1 px from every tracer."""
    monkeypatch.setattr(fits, "_SPLIT_ROUNDS", rounds)
    rng = np.random.default_rng(seed)
    hit = n = false = 0
    for _ in range(n_frames):
        img, pos = _frame(rng)
        d = locate_tracers(img, 5, polarity="dark", sigma=SIGMA)[["x", "y"]].to_numpy()
        near, _ = cKDTree(d).query(pos, distance_upper_bound=1.0)
        hit, n = hit + int(np.isfinite(near).sum()), n + len(pos)
        back, _ = cKDTree(pos).query(d, distance_upper_bound=1.0)
        false += int((~np.isfinite(back)).sum())
    return hit, n, false


def test_a_second_round_resolves_pairs_the_first_spent_on_a_third_tracer(monkeypatch):
    hit1, n, false1 = _run(1, monkeypatch)
    hit2, _, false2 = _run(2, monkeypatch)
    # measured (10 frames, this seed): 644 -> 659 of 720 tracers (+2.1 %), false
    # detections 13 -> 15; seeds 12 and 13: +1.7 %, +1.8 %.  The same frames and noise
    # for both runs, so the gain is the round's, not sampling: 1.5 % of the tracers must
    # remain, and the second round may add no more than a few false spots (one per 100
    # tracers found)
    assert hit2 - hit1 >= 0.015 * n, (hit1, hit2, n)
    assert false2 - false1 <= 0.01 * hit2, (false1, false2)
    # and the first round alone leaves those pairs merged (measured 0.894 of the tracers)
    assert hit1 < 0.93 * n, (hit1, n)
