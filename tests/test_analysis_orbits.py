"""Orbit periods from partial orbits, on synthetic orbits with known periods."""

import numpy as np
import pandas as pd
import pytest

from _models import const_speed_ellipse

from ptv.analysis import fit_orbit, orbit_periods, trapped_tracers
from ptv.errors import InputError

NOISE_UM = 0.05  # localization noise of experimental tracks


def _irregular_times(rng, span_s, fps=9000.0, keep=0.8, gap_frames=(5, 15)):
    """Frame times of a 9000 fps camera with missed frames (80% kept) and one long gap."""
    frames = np.arange(int(span_s * fps) + 1)
    t = frames[rng.random(frames.size) < keep] / fps
    g0 = rng.integers(t.size // 3, 2 * t.size // 3)
    gap = rng.integers(*gap_frames) / fps
    t = t[(t < t[g0]) | (t > t[g0] + gap)]
    return np.r_[0.0, t[1:-1], span_s] if t.size > 2 else t


def _ellipse(t, period, a, b, phase, tilt_deg=0.0, yc=1.0):
    """Orbit of semi-axes b (along x) and a (radial), at a uniform phase rate, in a
    plane containing the channel axis at azimuth tilt_deg, projected on (x, y)."""
    p = 2 * np.pi * t / period + phase
    return 0.3 + b * np.cos(p), yc + a * np.sin(p) * np.cos(np.radians(tilt_deg))


# Sampling like the experiments: 9000 frames/s with 20% of the frames missed and one
# gap of 5-15 frames; T = 30 ms is Eq. 1 at d = 6 um, v_t = 0.63 mm/s.
T_ORBIT = 0.03


def _noisy_fit(rng, frac, a, b, tilt, T=T_ORBIT, **kw):
    t = _irregular_times(rng, frac * T)
    x, y = _ellipse(t, T, a, b, rng.uniform(0, 2 * np.pi), tilt_deg=tilt)
    x = x + NOISE_UM * rng.standard_normal(t.size)
    y = y + NOISE_UM * rng.standard_normal(t.size)
    return fit_orbit(t, x, y, **kw)


@pytest.mark.parametrize("b", [2.5, 5.0, 10.0, 20.0])
def test_half_orbit_of_in_plane_ellipses_within_5_percent(b):
    rng = np.random.default_rng(int(b * 10))
    for _ in range(8):
        f = _noisy_fit(rng, 0.5, 3.0, b, 0.0)
        assert f, f.reason
        # the goal is 5%; with a statistical stderr < 1.25% it is a 4-sigma bound (measured
        # 0.4-0.9% here: noise 0.05 um on ~100 samples of a 3 um orbit; these orbits
        # follow the model, so the shape error added to period_stderr_s does not apply)
        assert f.period_stat_stderr_s < 0.0125 * T_ORBIT
        assert abs(f.period_s / T_ORBIT - 1) < 0.05
        assert f.fraction_observed == pytest.approx(0.5, rel=0.05)


@pytest.mark.parametrize("tilt", [0.0, 45.0, 75.0, 90.0])
def test_tilted_circles_from_half_and_three_quarter_orbits(tilt):
    """Circles of radius 3 um in planes through the channel axis, seen in projection
    (an ellipse; at 90 degrees a line along x)."""
    rng = np.random.default_rng(int(tilt) + 1)
    errors = []
    for _ in range(12):
        f = _noisy_fit(rng, 0.5, 3.0, 3.0, tilt)
        assert f, f.reason
        err = f.period_s / T_ORBIT - 1
        # each estimate within 4 of its standard errors (chance failure 6e-5)
        assert abs(err) < 4 * f.period_stderr_s / T_ORBIT
        errors.append(err)
    # From half an orbit the error grows as the orbit turns edge-on (y then carries no
    # information): measured rms 0.8% in plane to 1.7% edge-on, worst single
    # stderr 4.5% (edge-on, the half orbit a monotonic half cosine). So the 5% goal
    # holds here at 2 rms or better; every fit is flagged by its own stderr.
    assert np.sqrt(np.mean(np.square(errors))) < 0.025
    for _ in range(6):
        f = _noisy_fit(rng, 0.75, 3.0, 3.0, tilt)
        assert f, f.reason
        # from three quarters of an orbit, stderr < 1.25% at any tilt (measured <= 0.8%),
        # so 5% is a 4-sigma bound
        assert f.period_stat_stderr_s < 0.0125 * T_ORBIT
        assert abs(f.period_s / T_ORBIT - 1) < 0.05


def test_stderr_matches_scatter():
    rng = np.random.default_rng(7)
    T, n_seeds = 0.02, 150
    est, err = [], []
    for _ in range(n_seeds):
        t = _irregular_times(rng, 0.6 * T)
        x, y = _ellipse(t, T, 3.0, 6.0, rng.uniform(0, 2 * np.pi), tilt_deg=30.0)
        # larger noise so the scatter is well above the optimizer's tolerance
        x = x + 0.2 * rng.standard_normal(t.size)
        y = y + 0.2 * rng.standard_normal(t.size)
        f = fit_orbit(t, x, y, model="fourier", harmonics=1, shape_errors=False)
        assert f, f.reason
        est.append(f.period_s)
        err.append(f.period_stderr_s)
    est, err = np.array(est), np.array(err)
    pulls = (est - T) / err
    # std of 150 unit-normal pulls: 1 +- 0.058; 25% allows 4 of those
    assert pulls.std(ddof=1) == pytest.approx(1.0, abs=0.25)
    assert abs(pulls.mean()) < 4 / np.sqrt(n_seeds) + 0.1  # + small nonlinear bias


def test_constant_speed_ellipse_needs_harmonics_and_a_full_orbit():
    # Constant speed along an elongated ellipse (b/a = 10/3) is not a sinusoid;
    # with 1.5 orbits seen, the automatic harmonic order recovers the period.
    rng = np.random.default_rng(3)
    T = 0.02
    for _ in range(6):
        t = _irregular_times(rng, 1.5 * T)
        x, y = const_speed_ellipse(t, T, 3.0, 10.0, rng.uniform())
        x = x + NOISE_UM * rng.standard_normal(t.size)
        y = y + NOISE_UM * rng.standard_normal(t.size)
        f = fit_orbit(t, x, y, model="fourier", harmonics="auto")
        assert f, f.reason
        assert f.harmonics > 1  # BIC picks the harmonics that the motion has
        assert abs(f.period_s / T - 1) < 0.05  # measured <= 0.3%
        # the default picks the constant-speed ellipse, the true model here
        fa = fit_orbit(t, x, y)
        assert fa.model == "ellipse"
        assert abs(fa.period_s - T) < 4 * fa.period_stderr_s


def test_non_orbits_are_rejected():
    rng = np.random.default_rng(11)
    t = np.sort(rng.uniform(0, 0.01, 60))
    noise = NOISE_UM * rng.standard_normal((2, t.size))
    # a passing tracer: uniform motion along x
    f = fit_orbit(t, -4 + 800 * t + noise[0], 1.0 + noise[1])
    assert not f and "no oscillation" in f.reason
    # accelerating, monotonic
    f = fit_orbit(t, 3e4 * t**2 + noise[0], 0.5 * t + noise[1])
    assert not f and f.reason
    # pure noise around a point: no period determined
    f = fit_orbit(t, noise[0], noise[1])
    assert not f and "noise" in f.reason
    # too short
    f = fit_orbit(t[:5], t[:5], t[:5])
    assert not f and "too few points" in f.reason
    # NaN samples are dropped before counting
    f = fit_orbit(t, np.full(t.size, np.nan), t)
    assert not f and "too few points" in f.reason
    with pytest.raises(InputError):
        fit_orbit(t, t, t, harmonics=0)


def test_predict_reproduces_the_orbit():
    t = np.linspace(0, 0.015, 200)
    x, y = _ellipse(t, 0.02, 3.0, 7.0, 0.4, tilt_deg=20.0)
    f = fit_orbit(t, x, y, harmonics=1)
    px, py = f.predict(t)
    # noise-free data: the model is exact
    np.testing.assert_allclose(px, x, atol=1e-8)
    np.testing.assert_allclose(py, y, atol=1e-8)
    assert f.period_s == pytest.approx(0.02, rel=1e-8)


def _torus_tracers(rng, n_seeds=6, T=0.015, span=0.012):
    """Simulated-tracer table (as ptv.bim Solution.trace): seed, t_s, x_um, y_um, z_um, on
    circles of a torus about the x axis, sampled regularly."""
    rows = []
    t = np.arange(0, span, 1e-4)
    for seed in range(n_seeds):
        phi = rng.uniform(0, np.pi)
        p = 2 * np.pi * t / T + rng.uniform(0, 2 * np.pi)
        r = 2.0 + 1.5 * np.sin(p)
        rows.append(pd.DataFrame({"seed": seed, "t_s": t, "x_um": 1.5 * np.cos(p),
                                  "y_um": r * np.cos(phi), "z_um": r * np.sin(phi)}))
    return pd.concat(rows, ignore_index=True)


def test_orbit_periods_on_simulated_tracers():
    rng = np.random.default_rng(5)
    sim = _torus_tracers(rng)
    # add one tracer that passes by, not an orbit
    sim = pd.concat([sim, pd.DataFrame({"seed": 99, "t_s": np.arange(0, 0.01, 1e-4),
                                        "x_um": np.arange(100) * 0.1 - 5, "y_um": 4.0,
                                        "z_um": 0.0})], ignore_index=True)
    out = orbit_periods(sim, id="seed")
    assert list(out.columns[:4]) == ["particle", "period_s", "period_stderr_s", "fraction_observed"]
    assert out.particle.tolist() == [0, 1, 2, 3, 4, 5, 99]
    good = out[out.particle != 99]
    assert good.success.all()
    # noise-free tracers: exact up to the optimizer tolerance
    np.testing.assert_allclose(good.period_s, 0.015, rtol=1e-6)
    np.testing.assert_allclose(good.fraction_observed, (0.012 - 1e-4) / 0.015, rtol=1e-5)
    bad = out[out.particle == 99].iloc[0]
    assert not bad.success and np.isnan(bad.period_s) and bad.reason


def test_orbit_periods_on_noisy_experimental_tracks():
    rng = np.random.default_rng(9)
    frames = []
    periods = {}
    for pid in range(5):
        T = rng.uniform(0.01, 0.03)
        periods[pid] = T
        t = _irregular_times(rng, 0.7 * T)
        x, y = _ellipse(t, T, 3.0, rng.uniform(3, 12), rng.uniform(0, 2 * np.pi),
                        tilt_deg=rng.uniform(0, 90))
        x = x + NOISE_UM * rng.standard_normal(t.size)
        y = y + NOISE_UM * rng.standard_normal(t.size)
        x[rng.integers(0, t.size, 3)] = np.nan  # a few lost localizations
        frames.append(pd.DataFrame({"particle": pid, "t_s": t, "x_um": x, "y_um": y}))
    tracks = pd.concat(frames, ignore_index=True).sample(frac=1.0, random_state=1)  # any order
    out = orbit_periods(tracks).set_index("particle")
    for pid, T in periods.items():
        assert out.loc[pid, "success"], out.loc[pid, "reason"]
        assert abs(out.loc[pid, "period_s"] / T - 1) < 0.05  # the goal; stderr ~0.5%
    with pytest.raises(InputError):
        orbit_periods(tracks.drop(columns="y_um"))


def test_stderr_widens_for_correlated_residuals():
    from ptv.analysis._orbits_core import _misfit_factor

    rng = np.random.default_rng(4)
    white = rng.standard_normal((2, 400))
    # white residuals: lag-1 correlation ~ N(0, 1/sqrt(800)), factor within 1 +- 0.1
    assert _misfit_factor(white) == pytest.approx(1.0, abs=0.1)
    # AR(1) residuals with r = 0.8: factor sqrt(1.8 / 0.2) = 3
    ar = np.zeros((2, 4000))
    for i in range(1, ar.shape[1]):
        ar[:, i] = 0.8 * ar[:, i - 1] + rng.standard_normal(2)
    assert _misfit_factor(ar) == pytest.approx(3.0, rel=0.1)
    # one harmonic on an elongated constant-speed orbit (a misfit): the error bar
    # is widened well beyond the white-noise value
    t = np.linspace(0, 1.5 * T_ORBIT, 400)
    x, y = const_speed_ellipse(t, T_ORBIT, 3.0, 15.0, 0.1)
    f = fit_orbit(t, x + 0.01 * rng.standard_normal(t.size), y + 0.01 * rng.standard_normal(t.size),
                  model="fourier", harmonics=1)
    assert f and f.stderr_inflation > 5  # smooth residuals, r near its 0.98 cap
    # with the widened error bar the (0.4%) bias is within it; unwidened, 2.5 sigma
    assert abs(f.period_s - T_ORBIT) < 2 * f.period_stderr_s
    # white-noise fits are left alone
    t2 = _irregular_times(rng, 0.75 * T_ORBIT)
    x2, y2 = _ellipse(t2, T_ORBIT, 3.0, 5.0, 0.3)
    f2 = fit_orbit(t2, x2 + NOISE_UM * rng.standard_normal(t2.size),
                   y2 + NOISE_UM * rng.standard_normal(t2.size), model="fourier")
    assert f2.stderr_inflation < 1.2


def test_orbit_periods_never_raises_on_odd_tracks():
    t = np.linspace(0, 0.01, 40)
    odd = pd.concat([
        pd.DataFrame({"particle": 1, "t_s": [0.0], "x_um": [1.0], "y_um": [0.0]}),    # one point
        pd.DataFrame({"particle": 2, "t_s": t, "x_um": 1.0, "y_um": 2.0}),            # at rest
        pd.DataFrame({"particle": 3, "t_s": 0.005, "x_um": np.sin(t), "y_um": 0.0}),  # one time
        pd.DataFrame({"particle": 4, "t_s": t, "x_um": np.nan, "y_um": np.nan}),      # all NaN
        pd.DataFrame({"particle": 5, "t_s": np.r_[t, t], "x_um": np.r_[t, t], "y_um": 0.0}),  # dups
    ], ignore_index=True)
    out = orbit_periods(odd)
    assert out.particle.tolist() == [1, 2, 3, 4, 5]
    assert not out.success.any()
    assert (out.reason != "").all() and out.period_s.isna().all()


def test_trapped_tracers():
    rng = np.random.default_rng(2)
    t = np.arange(0, 0.01, 1e-4)
    p = 2 * np.pi * t / 0.012
    tracks = pd.concat([
        # orbiting in a 12 um gap
        pd.DataFrame({"particle": 1, "t_s": t, "x_um": 5 * np.cos(p), "y_um": 2 * np.sin(p)}),
        # passing through the gap region but mostly outside (|x| > 6)
        pd.DataFrame({"particle": 2, "t_s": t, "x_um": -20 + 4000 * t, "y_um": 5.0}),
        # between the cells, at rest on a cell's surface
        pd.DataFrame({"particle": 3, "t_s": t, "x_um": 5.5, "y_um": 1.0}),
        # a small loop off the gap centre, never crossing it: trapped
        pd.DataFrame({"particle": 5, "t_s": t, "x_um": 3 + 0.5 * np.cos(p), "y_um": 2 + 0.4 * np.sin(p)}),
        # orbiting but short
        pd.DataFrame({"particle": 4, "t_s": t[:5], "x_um": 5 * np.cos(p[:5] + 1), "y_um": 0.0}),
    ])
    tracks["x_um"] += 0.01 * rng.standard_normal(len(tracks))
    sel = trapped_tracers(tracks, half_gap_um=6.0, min_duration_s=0.002)
    assert sel.set_index("particle").trapped.to_dict() == {1: True, 2: False, 3: False, 4: False, 5: True}
    assert not sel.set_index("particle").loc[5, "crosses_centre"]
    assert sel.set_index("particle").loc[2, "crosses_centre"]
    assert sel.set_index("particle").loc[2, "fraction_inside"] == pytest.approx(0.3, abs=0.02)


@pytest.mark.parametrize("tilt", [0.0, 45.0])
def test_constant_speed_ellipse_model_from_half_orbits(tilt):
    """The paper's model (constant speed along an ellipse, d_RBC = 20 um, a = 3 um) from
    half orbits: the Fourier fit is biased, the ellipse model is not."""
    rng = np.random.default_rng(int(tilt) + 17)
    err_e, err_f, n_ok = [], [], 0
    for _ in range(8):
        t = _irregular_times(rng, 0.5 * T_ORBIT)
        x, y = const_speed_ellipse(t, T_ORBIT, 3.0, 10.0, rng.uniform())
        y = 1.0 + y * np.cos(np.radians(tilt))
        x = x + NOISE_UM * rng.standard_normal(t.size)
        y = y + NOISE_UM * rng.standard_normal(t.size)
        fe = fit_orbit(t, x, y, model="ellipse")
        ff = fit_orbit(t, x, y, model="fourier")
        if not fe:
            # a half orbit along one long, nearly straight side is a uniform motion:
            # it cannot be told from a passing tracer, and both models refuse it
            assert not ff and "no oscillation" in ff.reason
            continue
        n_ok += 1
        e = fe.period_s / T_ORBIT - 1
        assert abs(e) < 4 * fe.period_stderr_s / T_ORBIT  # within 4 stderr
        err_e.append(e)
        if ff:
            err_f.append(ff.period_s / T_ORBIT - 1)
    assert n_ok >= 5
    # measured rms 0.9% (ellipse) against 20-30% (Fourier) on such orbits; the goal
    # of 5% is then more than 2 rms
    assert np.sqrt(np.mean(np.square(err_e))) < 0.025
    assert np.max(np.abs(err_e)) < 0.05
    assert np.sqrt(np.mean(np.square(err_f))) > 0.1


def test_ellipse_model_stderr_matches_scatter():
    rng = np.random.default_rng(21)
    pulls = []
    for _ in range(50):
        t = _irregular_times(rng, 0.75 * T_ORBIT)
        x, y = const_speed_ellipse(t, T_ORBIT, 3.0, 10.0, rng.uniform())
        x = x + NOISE_UM * rng.standard_normal(t.size)
        y = y + NOISE_UM * rng.standard_normal(t.size)
        f = fit_orbit(t, x, y, model="ellipse", shape_errors=False)
        assert f, f.reason
        pulls.append((f.period_s - T_ORBIT) / f.period_stderr_s)
    # std of 50 unit-normal pulls: 1 +- 0.10; allow 3.5 of those
    assert np.std(pulls, ddof=1) == pytest.approx(1.0, abs=0.35)
    assert abs(np.mean(pulls)) < 4 / np.sqrt(50)


def test_ellipse_model_predict_and_columns():
    t = np.linspace(0, 0.02, 300)
    x, y = const_speed_ellipse(t, T_ORBIT, 3.0, 8.0, 0.3)
    f = fit_orbit(t, x, y, model="ellipse")
    assert f and f.model == "ellipse"
    # noise-free: the model is exact up to the arc-length interpolation (~1e-4 b)
    assert f.period_s == pytest.approx(T_ORBIT, rel=1e-4)
    assert f.ellipse["b_um"] == pytest.approx(8.0, rel=1e-3)
    assert f.ellipse["a_um"] == pytest.approx(3.0, rel=1e-2)
    px, py = f.predict(t)
    assert np.max(np.hypot(px - x, py - y)) < 5e-3
    tracks = pd.DataFrame({"particle": 1, "t_s": t, "x_um": x, "y_um": y})
    out = orbit_periods(tracks, model="ellipse")
    assert out.method.tolist() == ["ellipse"] and out.success.all()
    with pytest.raises(InputError):
        fit_orbit(t, x, y, model="circle")


def _accuracy_table(n_seeds=20):  # pragma: no cover - a report, run as a script
    """Print the period error of both models over orbit shapes, tilts and fractions."""
    rng = np.random.default_rng(2024)
    print("motion     b/a  tilt  frac  model    n_ok  rms_err  max_err  pull_rms")
    for motion, gen in (("uniform", "u"), ("constspeed", "c")):
        for b in (3.0, 10.0, 20.0):
            for tilt in (0.0, 60.0, 90.0):
                for frac in (0.5, 0.75, 1.0):
                    for model in ("fourier", "ellipse", "auto"):
                        errs, pulls = [], []
                        for _ in range(n_seeds):
                            t = _irregular_times(rng, frac * T_ORBIT)
                            if gen == "u":
                                x, y = _ellipse(t, T_ORBIT, 3.0, b, rng.uniform(0, 2 * np.pi),
                                                tilt_deg=tilt)
                            else:
                                x, y = const_speed_ellipse(t, T_ORBIT, 3.0, b, rng.uniform())
                                y = 1.0 + y * np.cos(np.radians(tilt))
                            x = x + NOISE_UM * rng.standard_normal(t.size)
                            y = y + NOISE_UM * rng.standard_normal(t.size)
                            f = fit_orbit(t, x, y, model=model)
                            if f:
                                errs.append(f.period_s / T_ORBIT - 1)
                                pulls.append((f.period_s - T_ORBIT) / f.period_stderr_s)
                        e = np.abs(errs) if errs else np.array([np.nan])
                        print(f"{motion:10s} {b / 3:4.1f} {tilt:5.0f} {frac:5.2f}  {model:8s} "
                              f"{len(errs):4d}  {np.sqrt(np.mean(e**2)):7.4f}  {e.max():7.4f}  "
                              f"{np.sqrt(np.mean(np.square(pulls))) if pulls else np.nan:8.2f}")


if __name__ == "__main__":  # pragma: no cover
    _accuracy_table()


# A physical loop: the Fourier series (4 harmonics, residual 0.013 um) of a ptv.bim
# tracer between two free croissants at d = 10 um (central plane, loop 5.1 x 2.0 um,
# period 68.3 ms at u_mean = 1 mm/s): squarish, with 3x speed changes along it.
_BIM_X = np.array([-1.23, 1.424, 2.17, -0.094, -0.045, 0.069, -0.01, 0.006, -0.001])
_BIM_Y = np.array([3.029, -0.856, 0.545, -0.026, 0.04, 0.002, -0.004, -0.001, -0.006])
_BIM_T = 0.0683


def _bim_loop(t, growth):
    """The loop, its size growing by ``growth`` per period (the outer bim loops spiral
    out by ~2% a turn)."""
    from ptv.analysis._orbits_core import _basis

    b = _basis(np.asarray(t, float), 2 * np.pi / _BIM_T, 4)
    s = 1 + growth * np.asarray(t) / _BIM_T
    return _BIM_X[0] + s * (b[:, 1:] @ _BIM_X[1:]), _BIM_Y[0] + s * (b[:, 1:] @ _BIM_Y[1:])


def _bim_windows(frac, n_starts=8, noise_um=0.02, seed=0, growth=0.02):
    rng = np.random.default_rng(seed)
    for s0 in np.linspace(0, _BIM_T, n_starts, endpoint=False):
        t = s0 + np.arange(0, frac * _BIM_T, 1 / 9000.0)
        x, y = _bim_loop(t, growth)
        yield fit_orbit(t, x + noise_um * rng.standard_normal(t.size), y + noise_um * rng.standard_normal(t.size))


def test_exactly_one_period_of_a_physical_loop():
    # With more harmonics than one and a period longer than the span, nothing ties the
    # track's end to its start, and on a slowly spiralling loop such a period fits best:
    # fit_orbit used to pick 1.3 periods (29% off, "stderr" 2%) at one of these 8 start
    # phases (3 of 8 at 5% growth a turn), as on the bim traces. Harmonics are now only
    # fitted to periods the span closes (2% slack); measured max error 1.5%.
    for f in _bim_windows(1.0):
        assert f, f.reason
        assert abs(f.period_s / _BIM_T - 1) < 0.05
        assert f.fraction_observed == pytest.approx(1.0, abs=0.05)


def test_shape_error_of_a_half_seen_physical_loop():
    from ptv.analysis._orbits_core import _shape_error

    pulls_total, pulls_stat = [], []
    for f in _bim_windows(0.5):
        assert f, f.reason
        err = f.period_s - _BIM_T
        assert f.period_shape_stderr_s == pytest.approx(_shape_error(f.fraction_observed) * f.period_s)
        assert f.period_stderr_s == pytest.approx(np.hypot(f.period_stat_stderr_s, f.period_shape_stderr_s))
        pulls_total.append(err / f.period_stderr_s)
        pulls_stat.append(err / f.period_stat_stderr_s)
    # measured: errors up to 26% (rms 13%) against statistical stderrs of 0.3-7%, pulls
    # up to 17; with the shape error (10-12% from half an orbit) every pull is below 1.5
    assert np.max(np.abs(pulls_stat)) > 5
    assert np.max(np.abs(pulls_total)) < 2.0


def test_arc_length_against_the_elliptic_integral():
    # the ellipse model's arc length (cumulative trapezoid with its Euler-Maclaurin end
    # correction, fourth order on 512 intervals) against scipy's incomplete elliptic
    # integral: the interpolated inverse it feeds is good to ~1e-4 of b, so 1e-8 of the
    # larger semi-axis (measured 1e-10 for b/a in [0.2, 5], 1.1e-8 at 0.05) is far inside
    from scipy import special

    from ptv.analysis import _orbits_core as oc

    for a, b in [(1.0, 1.0), (1.0, 0.5), (1.0, 0.2), (1.0, 2.0), (0.3, 1.5), (2.0, 0.1)]:
        ref = a * special.ellipeinc(oc._S, 1.0 - (b / a) ** 2)
        tol = 1e-9 if 0.2 <= b / a <= 5 else 1e-7
        assert np.max(np.abs(oc._arc(a, b) - ref)) <= tol * max(a, b)
