"""Sigmoidal relative velocity of a tracer passing a single cell."""

import numpy as np
import pandas as pd
import pytest

from ptv.analysis import fit_sigmoid, sigmoid, sigmoid_fits
from ptv.errors import InputError

TRUE = dict(offset=-0.8, amplitude=2.4, centre=0.012, width=0.0015)  # mm/s, s


def _samples(rng, noise=0.1, n=150, span=0.03):
    t = np.sort(rng.uniform(0, span, n))
    return t, sigmoid(t, **TRUE) + noise * rng.standard_normal(n)


def test_sigmoid_shape():
    assert sigmoid(TRUE["centre"], **TRUE) == pytest.approx(-0.8 + 1.2)
    assert sigmoid(-1.0, **TRUE) == pytest.approx(-0.8)
    assert sigmoid(1.0, **TRUE) == pytest.approx(1.6)
    # 10%-90% rise time = 2 ln 9 widths
    lo = TRUE["centre"] - np.log(9) * TRUE["width"]
    assert sigmoid(lo, **TRUE) == pytest.approx(-0.8 + 0.1 * 2.4)


def test_noise_free_fit_is_exact():
    t = np.linspace(0, 0.03, 80)
    f = fit_sigmoid(t, sigmoid(t, **TRUE))
    assert f
    for k, v in TRUE.items():
        assert getattr(f, k) == pytest.approx(v, rel=1e-6)
    np.testing.assert_allclose(f.predict(t), sigmoid(t, **TRUE), atol=1e-8)


@pytest.mark.parametrize("absolute", [False, True])
def test_stderr_matches_scatter(absolute):
    rng = np.random.default_rng(42)
    n_seeds = 150
    est = {k: [] for k in TRUE}
    err = {k: [] for k in TRUE}
    for _ in range(n_seeds):
        t, v = _samples(rng)
        f = fit_sigmoid(t, v, sigma=0.1 if absolute else None)
        assert f, f.reason
        for k in TRUE:
            est[k].append(getattr(f, k))
            err[k].append(getattr(f, k + "_stderr"))
    for k, true in TRUE.items():
        e, s = np.array(est[k]), np.array(err[k])
        pulls = (e - true) / s
        # pulls of a well-specified fit are unit normal: std 1 +- 0.058 for 150 seeds,
        # 25% allows 4 of those plus the curvature of the logistic at this noise
        assert pulls.std(ddof=1) == pytest.approx(1.0, abs=0.25), k
        assert abs(pulls.mean()) < 4 / np.sqrt(n_seeds) + 0.1, k
    # one fit: within 4 standard errors of the truth
    t, v = _samples(rng)
    f = fit_sigmoid(t, v)
    for k, true in TRUE.items():
        assert abs(getattr(f, k) - true) < 4 * getattr(f, k + "_stderr")
    np.testing.assert_allclose(f.residuals(), v - f.predict(t))


def test_failures_are_falsy_with_reasons():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 0.03, 100)
    flat = 0.5 + 0.1 * rng.standard_normal(t.size)
    cases = {
        "flat": (t, flat),
        "all NaN": (t, np.full(t.size, np.nan)),
        "too few": (t[:4], sigmoid(t[:4], **TRUE)),
        "zero span": (np.zeros(10), np.arange(10.0)),
        # the transition lies after the observed window: only one plateau's start
        "outside": (t, sigmoid(t, -0.8, 2.4, 0.06, 0.0015) + 0.01 * rng.standard_normal(t.size)),
        # a straight ramp: no plateaus
        "ramp": (t, 40 * t + 0.01 * rng.standard_normal(t.size)),
    }
    for name, (tt, vv) in cases.items():
        f = fit_sigmoid(tt, vv)
        assert not f, name
        assert f.reason, name
    with pytest.raises(InputError):
        fit_sigmoid(t, t[:-1])


def test_decreasing_transition():
    # a tracer decelerating as it approaches the cell: negative amplitude
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 0.02, 120))
    v = sigmoid(t, 1.5, -1.4, 0.009, 0.001) + 0.05 * rng.standard_normal(t.size)
    f = fit_sigmoid(t, v)
    assert f
    assert abs(f.amplitude + 1.4) < 4 * f.amplitude_stderr
    assert abs(f.centre - 0.009) < 4 * f.centre_stderr


def test_sigmoid_fits_batch_never_raises():
    rng = np.random.default_rng(8)
    rows = []
    for pid in range(4):
        t, v = _samples(rng, n=80)
        rows.append(pd.DataFrame({"particle": pid, "t_s": t, "vx_rel_mm_s": v}))
    rows.append(pd.DataFrame({"particle": 10, "t_s": np.linspace(0, 0.01, 30),
                              "vx_rel_mm_s": np.nan}))
    rows.append(pd.DataFrame({"particle": 11, "t_s": [0.0, 0.001], "vx_rel_mm_s": [1.0, 2.0]}))
    tracks = pd.concat(rows, ignore_index=True)
    out = sigmoid_fits(tracks)
    assert out.particle.tolist() == [0, 1, 2, 3, 10, 11]
    assert out.success.tolist() == [True] * 4 + [False] * 2
    assert (out.reason[:4] == "").all() and (out.reason[4:] != "").all()
    good = out[out.success]
    # each within 4 stderr of the truth (80 samples, noise 0.1 mm/s)
    assert (np.abs(good.centre_s - TRUE["centre"]) < 4 * good.centre_stderr_s).all()
    assert (np.abs(good.amplitude_mm_s - TRUE["amplitude"]) < 4 * good.amplitude_stderr_mm_s).all()
    with pytest.raises(InputError):
        sigmoid_fits(tracks, v="vx_mm_s")


# --- a seeded batch like the pipeline's tracks (9000 fps, 15-300 samples, missed frames) ---

FPS = 9000.0


def _track(rng, n, *, width_frames, centre_frac, snr):
    """Samples of a random logistic on frames with gaps; returns t, v, truth, noise."""
    frames = np.sort(rng.choice(int(n * 1.2), n, replace=False))
    t = frames / FPS
    span = t[-1] - t[0]
    amp = rng.choice([-1.0, 1.0]) * rng.uniform(0.5, 3.0)
    truth = (rng.uniform(-2.0, 2.0), amp, t[0] + centre_frac * span, width_frames / FPS)
    noise = abs(amp) / snr
    return t, sigmoid(t, *truth) + noise * rng.standard_normal(n), truth, noise


def test_coverage_of_the_standard_errors_on_a_seeded_batch():
    rng = np.random.default_rng(2024)
    pulls = {k: [] for k in TRUE}
    for i in range(200):
        n = int(rng.integers(40, 301))
        # resolved (>= 1.5 frames) and both plateaus seen (<= 5 % of the window)
        top = min(15.0, 0.05 * n)
        t, v, truth, noise = _track(rng, n, width_frames=np.exp(rng.uniform(np.log(1.5), np.log(top))),
                                    centre_frac=rng.uniform(0.2, 0.8), snr=rng.uniform(10.0, 50.0))
        # half with absolute errors (the true noise), half scaled by the residual scatter
        f = fit_sigmoid(t, v, sigma=noise if i % 2 else None)
        assert f, f.reason
        for k, true in zip(TRUE, truth):
            pulls[k].append((getattr(f, k) - true) / getattr(f, k + "_stderr"))
    for k, p in pulls.items():
        p = np.array(p)
        # unit-normal pulls: 95.4 % within 2 (binomial sd 1.5 % for 200: 0.90 is 3.6 sd),
        # mean 0 (sd 0.07: 0.25 is 3.5 sd), sd 1 (sd of the sd 0.05, +-0.2 is 4 sd)
        assert np.mean(np.abs(p) < 2) >= 0.90, k
        assert abs(p.mean()) < 0.25, k
        assert 0.8 < p.std(ddof=1) < 1.2, k


def _minpack_reference(t, v, starts):
    """Best MINPACK lm fit (scipy least_squares) of the logistic over ``starts``.

    The former fit_sigmoid's solver and rules: fit in scaled variables, log width;
    solutions sharper than 0.05 sample spacings or centred beyond 2 spans dropped.
    Returns (offset, amplitude, centre, width) or None.
    """
    from scipy import optimize, special

    span, t0, sc = t[-1] - t[0], 0.5 * (t[0] + t[-1]), np.std(v)
    tau, vs = (t - t0) / span, v / sc
    log_w_min = np.log(0.05 * np.min(np.diff(t)) / span)

    def resid(p):
        return p[0] + p[1] * special.expit((tau - p[2]) * np.exp(-np.clip(p[3], -50, 50))) - vs

    best = None
    for o, a, c, w in starts:
        sol = optimize.least_squares(resid, [o / sc, a / sc, (c - t0) / span, np.log(w / span)],
                                     method="lm")
        if sol.success and sol.x[3] >= log_w_min and abs(sol.x[2]) <= 2 and (best is None or sol.cost < best.cost):
            best = sol
    if best is None:
        return None
    return np.array([best.x[0] * sc, best.x[1] * sc, t0 + best.x[2] * span, np.exp(best.x[3]) * span])


def test_global_minimum_at_least_that_of_minpack_from_its_starts_and_the_truth():
    # Resolved transitions (1-20 frames wide, centre anywhere in the window but its
    # outer 5 %, 5-100 x above the noise), some with outliers that make other minima
    rng = np.random.default_rng(11)
    n_same = n_missed = 0
    for i in range(60):
        n = int(rng.integers(15, 250))
        t, v, truth, _ = _track(rng, n, width_frames=np.exp(rng.uniform(0.0, np.log(20.0))),
                                    centre_frac=rng.uniform(0.05, 0.95), snr=np.exp(rng.uniform(np.log(5), np.log(100))))
        outliers = i % 4 == 0
        if outliers:
            k = rng.integers(1, 4)
            v[rng.choice(n, k, replace=False)] += rng.choice([-5.0, 5.0], k) * abs(truth[1])
        span, edge = t[-1] - t[0], max(2, n // 5)
        lo, hi = np.median(v[:edge]), np.median(v[-edge:])
        # the former fit's three starts, and the truth
        starts = [(lo, hi - lo, t[0] + (0.5 + c) * span, 0.05 * span) for c in (-0.25, 0.0, 0.25)]
        ref = _minpack_reference(t, v, starts + [truth])
        f = fit_sigmoid(t, v)
        assert np.all(np.isfinite(f.params)), f.reason
        chi2_new = np.sum((v - f.predict(t)) ** 2)
        if ref is None or ref[3] < 0.5 * np.min(np.diff(t)):
            # no MINPACK fit, or a step sharper than half a frame: there the cost is flat
            # but for exponential tails and MINPACK's end point is where it gave up
            continue
        chi2_ref = np.sum((v - sigmoid(t, *ref)) ** 2)
        # never a worse minimum than MINPACK's best from those four starts (1e-7: MINPACK's
        # own stopping tolerance is 1e-8 relative in the cost) on clean tracks; with
        # outliers the grid can rank the right basin below three others: measured on 45
        # seeds of this batch, 4 of 675 such tracks ended 1e-5 to 1.1e-3 above MINPACK,
        # so at most one of these 15 (the chance of two is 0.4 %) and by < 3e-3
        if chi2_new > chi2_ref * (1 + 1e-7) + 1e-20:
            assert outliers and chi2_new < chi2_ref * (1 + 3e-3), (i, chi2_new, chi2_ref, f)
            n_missed += 1
            continue
        if chi2_ref <= chi2_new * (1 + 1e-7) and f:
            # the same minimum: the same parameters, to far below their errors
            err = np.array([f.offset_stderr, f.amplitude_stderr, f.centre_stderr, f.width_stderr])
            # (equal costs to 1e-7 allow |dp| ~ sqrt(2e-7 chi2 / n) ~ 1e-3 errors; MINPACK
            # stops at 1e-8 in the cost: 0.05 errors)
            assert np.all(np.abs(f.params - ref) < 0.05 * err), (i, f.params, ref)
            n_same += 1
    assert n_missed <= 1
    assert n_same >= 40  # most of the batch is one clear transition


def test_absolute_sigma_scales_the_errors_only():
    rng = np.random.default_rng(5)
    t, v = _samples(rng, noise=0.1)
    f = fit_sigmoid(t, v)
    g = fit_sigmoid(t, v, sigma=0.3)
    # a constant sigma weighs all samples alike: the same fit (to solver precision)
    np.testing.assert_allclose(g.params, f.params, rtol=1e-7)
    # absolute errors: cov = (J^T J)^-1 sigma^2 against the scaled s^2 = chi2 / (n - 4)
    s2 = np.sum(f.residuals() ** 2) / (t.size - 4)
    for k in TRUE:
        assert getattr(g, k + "_stderr") == pytest.approx(getattr(f, k + "_stderr") * 0.3 / np.sqrt(s2),
                                                          rel=1e-6)


def test_a_step_sharper_than_the_sampling_is_refused():
    # a jump between two frames: width 1 % of a frame, far below the 0.05 frames allowed
    t = np.arange(60) / FPS
    v = sigmoid(t, 0.5, 1.5, t[30] - 0.5 / FPS, 0.01 / FPS) + 0.01 * np.random.default_rng(1).standard_normal(60)
    f = fit_sigmoid(t, v)
    assert not f
    assert f.reason.startswith("the least-squares fit did not converge to a transition")
    # its best fit is the step at the right place, reported with the refusal
    assert t[29] < f.centre < t[30] and f.width <= 0.05 / FPS * (1 + 1e-9)


def test_sigmoid_fits_independent_of_row_order():
    rng = np.random.default_rng(9)
    rows = [pd.DataFrame({"particle": pid, "t_s": t, "vx_rel_mm_s": v})
            for pid, (t, v) in zip((7, 3, 5), (_samples(rng, n=60) for _ in range(3)))]
    tracks = pd.concat(rows, ignore_index=True)
    tracks.loc[5, "particle"] = np.nan  # a row without an id is left out, as groupby does
    shuffled = tracks.sample(frac=1.0, random_state=0)
    a, b = sigmoid_fits(tracks), sigmoid_fits(shuffled)
    # ids in the order of their first row
    assert a.particle.tolist() == [7, 3, 5]
    assert b.particle.tolist() == list(pd.unique(shuffled.particle.dropna()))
    pd.testing.assert_frame_equal(a.set_index("particle").sort_index(), b.set_index("particle").sort_index())
    assert a.n_points.tolist() == [59, 60, 60]
