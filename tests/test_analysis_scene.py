"""Scene-level analyses (ptv.analysis.pair_analysis, summary_period) on tracks with known answers."""

import numpy as np
import pandas as pd
import pytest

from _orbit_scenes import FPS, broken_orbits, codec_jitter, distractors
from ptv.analysis import pair_analysis, summary_period, train_analysis
from ptv.analysis._scene import fastest_period_s
from ptv.analysis._orbits_core import _shape_error


def _orbits(periods, fractions, stat_rel=0.01, stat_s=None):
    """orbit_periods-like rows whose errors are the fit's: a statistical part (relative,
    or ``stat_s`` seconds) and the shape error of a partly seen loop at its fraction
    observed."""
    T, f = np.asarray(periods, float), np.asarray(fractions, float)
    shape = _shape_error(f) * T
    stat = stat_rel * T if stat_s is None else np.full(T.shape, stat_s)
    return pd.DataFrame({"particle": np.arange(len(T)), "period_s": T, "fraction_observed": f, "success": True,
                         "period_stderr_s": np.hypot(stat, shape), "period_stat_stderr_s": stat,
                         "period_shape_stderr_s": shape})


def test_a_confident_false_orbit_does_not_outvote_two_that_agree():
    # the d = 10 um case: a false "orbit" of 18.3 ms seen over 0.55 of a turn,
    # two orbits of 49.8 and 52.0 ms each seen over 0.45 (truth 51.1 ms)
    res = summary_period(_orbits([0.0183, 0.0498, 0.0520], [0.55, 0.45, 0.45]))
    assert res and res.n_orbits == 2 and res.n_rejected == 1 and res.partial_only
    # the two periods weighted alike (equal fractions): their mean, 50.9 ms (-0.4%)
    assert res.period_s == pytest.approx(0.0509, rel=1e-3)
    assert res.period_s == pytest.approx(0.0511, rel=0.05)
    assert "partial orbits only" in res.note and "1 of 3 orbits rejected" in res.note
    # the error: the shape error at 0.45 of a turn (11%) dominates, fully correlated
    assert res.stderr_s == pytest.approx(np.hypot(0.01 / np.sqrt(2), _shape_error(0.45)) * res.period_s, rel=0.02)
    assert sorted(res.particles) == [1, 2]


def test_arcs_that_agree_by_chance_do_not_outvote_an_orbit_seen_twice():
    # measured on bench_robustness's h264-crf23 video (truth 30 ms): a trapped tracer
    # followed over two turns (30.03 +- 0.014 ms) and three orbits consistent with it
    # (0.44-0.61 of a turn), against four arcs of compression artefacts linked into
    # tracks over 0.36-0.38 of a turn that agree on 14.8 ms. A vote by count picked
    # 14.8 ms (-51 %); by turns seen (each up to one) 30 ms has 2.46 against 1.47
    T = [0.030025, 0.033766, 0.030045, 0.022933, 0.013235, 0.016098, 0.017365, 0.012895]
    f = [1.9946, 0.6121, 0.4105, 0.4360, 0.3778, 0.3727, 0.3583, 0.3619]
    stat = [0.000013, 0.002193, 0.001981, 0.000988, 0.001356, 0.002272, 0.001243, 0.001254]
    shape = [0.000003, 0.002799, 0.003677, 0.002660, 0.001728, 0.002122, 0.002352, 0.001735]
    orbits = pd.DataFrame({"particle": np.arange(8), "period_s": T, "fraction_observed": f, "success": True,
                           "period_stderr_s": np.hypot(stat, shape), "period_stat_stderr_s": stat,
                           "period_shape_stderr_s": shape})
    res = summary_period(orbits)
    # the two-turn orbit's 0.014 ms error dominates the weighted mean of the seen ones
    assert res.period_s == pytest.approx(0.030025, rel=1e-3) and not res.partial_only
    # the seen ones are used; of the arcs, those beyond 3 errors (theirs at 30 ms,
    # 12-15 ms wide) are rejected: 3 of the 4 (17.4 ms lies 2.98 of its error from 30 ms)
    assert sorted(res.particles) == [0, 1] and {0, 1, 2, 3} <= set(res.consistent)
    assert res.n_rejected == 3 and "rejected" in res.note


def test_partial_orbits_are_set_aside_when_seen_ones_agree():
    # a full orbit and a 0.8 one at 50 ms, a consistent partial one at 53 ms (0.4 of a
    # turn): the partial one supports the result but is not averaged in
    res = summary_period(_orbits([0.0500, 0.0503, 0.0530], [1.1, 0.8, 0.4]))
    assert res.n_orbits == 2 and res.n_consistent == 3 and res.n_rejected == 0 and not res.partial_only
    assert res.note == "" and 0.0500 <= res.period_s <= 0.0503


def test_weights_are_taken_at_the_common_period():
    # two orbits seen over the same fraction: equal relative errors, so equal weights
    # (weights at each orbit's own period would favour the shorter one)
    res = summary_period(_orbits([0.046, 0.050], [0.6, 0.6], stat_s=0.0005))
    assert res.period_s == pytest.approx(0.048, rel=1e-9)
    # better-seen orbits weigh more: 0.8 of a turn (5% shape error) against 0.5 (10%):
    # w = 1 / (0.5 ms^2 + (h P)^2) at the result P itself
    res = summary_period(_orbits([0.046, 0.050], [0.8, 0.5], stat_s=0.0005))
    P = res.period_s
    w = 1 / (0.0005**2 + (np.array([0.05, 0.10]) * P) ** 2)
    assert P == pytest.approx(np.sum(w * [0.046, 0.050]) / np.sum(w), rel=1e-6)
    assert 0.046 < P < 0.047


def test_one_orbit_and_none():
    res = summary_period(_orbits([0.040], [0.7]))
    assert res.period_s == pytest.approx(0.040) and res.n_orbits == 1 and "one orbit" in res.note
    none = summary_period(_orbits([0.040], [0.7]).assign(success=False))
    assert not none and none.period_s is None and none.n_orbits == 0 and none.reason
    assert not summary_period(_orbits([], []))
    # rows without a usable error are ignored, not trusted
    assert not summary_period(_orbits([0.040], [0.7]).assign(period_stat_stderr_s=np.nan))


def test_two_orbits_that_disagree_keep_the_better_seen():
    # 40 ms over 0.9 of a turn against 60 ms over 0.6: not within 3 errors of each
    # other; the one seen longer wins and the note says one was rejected
    res = summary_period(_orbits([0.040, 0.060], [0.9, 0.6]))
    assert res.period_s == pytest.approx(0.040) and res.n_rejected == 1 and "rejected" in res.note


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_period_of_a_pair_from_short_broken_tracks(seed):
    # 8 trapped tracers (51 ms, nested loops) seen in fragments of 20-90 frames (at most
    # a fifth of a turn) with gaps of 3-60 frames and 0.03 um of noise, over 540 frames
    # (1.06 turns), with a false 18.3 ms arc and three passing tracers
    rng = np.random.default_rng(seed)
    tracks, _ = broken_orbits(rng, period_s=0.051)
    false_arc = int(tracks["particle"].max() + 1)
    tracks = pd.concat([tracks, distractors(rng, false_arc)], ignore_index=True)
    out = pair_analysis(tracks, 10.0)
    res = out["period"]
    # the goal: 5 % from the orbits seen. Measured: -0.05%, -0.02%, -0.01%
    # (seeds 1-3), each on 8 joined orbits seen over 0.38-1.16 of a turn (uniform-phase
    # ellipses: the one-harmonic fit is exact, so the error is the noise's)
    assert res.period_s == pytest.approx(0.051, rel=0.05), out["orbits"].to_string()
    assert res.n_orbits >= 3 and not res.partial_only
    assert abs(res.period_s - 0.051) < 3 * res.stderr_s
    # the false arc is a resolved "orbit" (17.6-18.6 ms over 0.55 of a turn), rejected
    # as an outlier and marked so in the orbits table
    orbits = out["orbits"].set_index("particle")
    assert not orbits.loc[false_arc, "success"] and orbits.loc[false_arc, "reason"].startswith("outlier")
    assert false_arc not in res.particles and res.n_rejected >= 1
    # the table's successful orbits are those the period is consistent with
    assert sorted(orbits.index[orbits["success"]]) == sorted(res.consistent)
    assert summary_period(out["orbits"]).period_s == pytest.approx(res.period_s)
    # the passing tracers are not trapped
    assert not out["trapped"].set_index("particle").loc[[false_arc + 1, false_arc + 2, false_arc + 3], "trapped"].any()


def _whole_orbits(rng, period_s, loops=((2.5, 1.5), (2.0, 1.2)), n_frames=540, noise_um=0.03):
    """Tracers seen over the whole video on nested loops (540 frames: two turns of 30 ms)."""
    f = np.arange(n_frames)
    w = 2 * np.pi / (period_s * FPS)
    rows = [pd.DataFrame({"particle": k, "frame": f, "x_gap_um": a * np.cos(w * f + k) + rng.normal(0, noise_um, f.size),
                          "y_gap_um": 1.9 + b * np.sin(w * f + k) + rng.normal(0, noise_um, f.size)})
            for k, (a, b) in enumerate(loops)]
    out = pd.concat(rows, ignore_index=True)
    return out.assign(t_s=out["frame"] / FPS, pair=0)


def test_jitter_faster_than_the_vortex_does_not_outvote_whole_orbits():
    # bench_robustness's h264-crf23 (24 December 2026): two tracers seen over two whole
    # turns at 30.0 ms and eight 11-17 frame fragments of a codec's jitter fitted as half
    # a turn of ~2 ms each; the vote (turns, up to one each) took 2 ms
    rng = np.random.default_rng(3)
    tracks = pd.concat([_whole_orbits(rng, 0.030), codec_jitter(rng, 100)], ignore_index=True)
    unbounded = pair_analysis(tracks, 9.8)
    jitter = unbounded["orbits"].set_index("particle").loc[100:]
    assert jitter["success"].sum() >= 5, jitter.to_string()  # the scene is the failure's: they fit as orbits
    assert unbounded["period"].period_s < 0.005, unbounded["orbits"].to_string()
    # with the cells' speed (3 mm/s) the vortex's fastest loop is 4.3 ms (Eq. 1's loop at
    # twice v_RBC): the jitter is set aside, and the period is the whole orbits' (their
    # noise is 0.03 um on 2-2.5 um loops over two turns: within 0.5 %)
    out = pair_analysis(tracks, 9.8, v_rbc_mm_s=3.0)
    t_min = fastest_period_s(9.8, 3.0)
    assert 0.004 < t_min < 0.0045
    assert out["period"].period_s == pytest.approx(0.030, rel=0.005), out["orbits"].to_string()
    orbits = out["orbits"].set_index("particle")
    fast = orbits.loc[100:]
    assert not fast["success"].any()
    fitted = fast["period_s"].to_numpy(float) < t_min
    assert fitted.sum() >= 5 and fast["reason"][fitted].str.startswith("faster than the vortex").all()
    assert orbits.loc[[0, 1], "success"].all()
    # a bound far below real pairs: the paper's tracers run at 0.11-0.17 v_RBC, so its
    # periods are 12-18x this one; and unknown speed or gap gives no bound
    assert fastest_period_s(None, 3.0) is None and fastest_period_s(9.8, None) is None


def test_each_gap_of_a_train_is_measured_on_its_own_tracers():
    # a train of three cells: gap 0 (d 10 um, T 40 ms) and gap 1 (d 14 um, T 55 ms), each
    # with 8 tracers seen in fragments; gap 2 is gap 0 seen again after the trailing
    # cell's track broke (a new id): the same d within 0.2 um, the same tracers' period
    rng = np.random.default_rng(4)
    a, _ = broken_orbits(rng, period_s=0.040)
    b, _ = broken_orbits(rng, period_s=0.055)
    b = b.assign(particle=b["particle"] + 1000, pair=1)
    late = a["frame"] >= 300
    a.loc[late, "pair"] = 2
    tracks = pd.concat([a, b], ignore_index=True)
    pairs = pd.DataFrame({"leading": [1, 2, 1], "trailing": [0, 1, 5], "d_rbc_um": [10.0, 14.0, 10.2],
                          "n_frames": [300, 540, 240]})
    gaps = train_analysis(tracks, pairs)
    assert [g["pairs"] for g in gaps] == [[0, 2], [1]]
    assert [g["cells"] for g in gaps] == [[(1, 0), (1, 5)], [(2, 1)]]
    assert [g["d_rbc_um"] for g in gaps] == [10.0, 14.0]  # each the d of its pair seen longest
    # each within 5 % of its own truth (issue 15's period goal), from its own orbits only
    assert gaps[0]["period"].period_s == pytest.approx(0.040, rel=0.05)
    assert gaps[1]["period"].period_s == pytest.approx(0.055, rel=0.05)
    assert set(gaps[0]["orbits"]["particle"]) <= set(a["particle"])
    assert gaps[0]["period"].n_rejected == 0 and gaps[1]["period"].n_rejected == 0
    # pooled (what the pipeline did before), one gap's orbits are "outliers" of the other's
    pooled = pair_analysis(tracks.assign(pair=0), 14.0)["period"]
    assert pooled.n_rejected >= 4


def test_a_train_with_an_unmeasured_gap_and_no_pairs():
    rng = np.random.default_rng(5)
    a, _ = broken_orbits(rng, period_s=0.040)
    # one gap known, one pair whose gap was not measured (NaN): pooled with the known one
    pairs = pd.DataFrame({"leading": [1, 3], "trailing": [0, 2], "d_rbc_um": [10.0, np.nan], "n_frames": [540, 20]})
    gaps = train_analysis(a.assign(pair=np.where(a["frame"] < 500, 0, 1)), pairs)
    assert len(gaps) == 1 and gaps[0]["pairs"] == [0, 1] and gaps[0]["d_rbc_um"] == 10.0
    assert gaps[0]["period"].period_s == pytest.approx(0.040, rel=0.05)
    assert train_analysis(a, pairs.iloc[:0]) == []
    assert train_analysis(a.drop(columns="pair"), pairs) == []
