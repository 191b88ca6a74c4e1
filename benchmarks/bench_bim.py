"""Error against wall time for ptv.bim (issue 6 goals on a 2-core machine).

Run:  python benchmarks/bench_bim.py [--quick] [--fig4] [--table]

1. Translating sphere, drag against 6 pi mu a U, at >= 4 resolutions
   (goal: 0.5% in under 5 s).
2. One free croissant in the 12 x 10 um duct with the paper's 42 um window: its
   velocity against the finest run (goal: 1% in under 2 minutes).
3. Two free croissants 5 um apart in the same duct (goal: under 5 minutes, 8 GB).
4. (--fig4) the paper's Fig. 4 set-up.
5. (--table, alone) tracers in a croissant pair's central plane: direct evaluation of the
   single layer at every RK step against a tabulated velocity (Solution.tabulate)
   at two grid spacings; time, velocity error and period error side by side.

For each series the exponent p of wall time ~ unknowns^p is fitted (dense assembly is
p = 2, dense LU p = 3).  Timings on a shared machine are noisy: compare the rows of one
run, not runs.  The first solve includes numba compilation (cached on disk after).
"""

import argparse
import resource
import sys
import time

import numpy as np

from ptv import bim


def _fit(unknowns, times):
    return np.polyfit(np.log(unknowns), np.log(times), 1)[0]


def _rss_gb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB on Linux


def sphere_series(sizes):
    mu, a = 1.2, 1.0
    rows = []
    for h in sizes:
        t = time.perf_counter()
        sc = bim.Scene([bim.Cell(bim.sphere(a), velocity_mm_s=(1.0, 0, 0))], viscosity_mpa_s=mu)
        s = bim.solve(sc, element_size_um=h * a)
        dt = time.perf_counter() - t
        err = abs(s.force_pN[0, 0] / (-6 * np.pi * mu * a) - 1)
        rows.append((h, s.info["unknowns"], err, dt))
    return rows


def croissant_series(sizes, ref_size):
    ch = bim.Channel.rectangular(12.0, 10.0, 42.0)
    out = []
    for h in list(sizes) + [ref_size]:
        t = time.perf_counter()
        sc = bim.Scene([bim.Cell(bim.croissant())], channel=ch, mean_velocity_mm_s=1.0)
        s = bim.solve(sc, element_size_um=h)
        dt = time.perf_counter() - t
        out.append((h, s.info["unknowns"], s.cell_velocity_mm_s[0, 0], dt))
    ref = out[-1][2]
    return [(h, n, abs(v / ref - 1), dt, v) for h, n, v, dt in out[:-1]], out[-1]


def pair(h, gap=5.0):
    ch = bim.Channel.rectangular(12.0, 10.0)
    c = bim.croissant()
    length = np.ptp(c.vertices[:, 0])
    x0 = 0.5 * (gap + length)
    # Trailing cell's nose to the leading cell's rear: gap (DESIGN d_RBC, on the axis
    # approximately; the croissant's extreme x points are near the axis).
    cells = [bim.Cell(c, position_um=(-x0, 0, 0)), bim.Cell(c, position_um=(x0, 0, 0))]
    t = time.perf_counter()
    s = bim.solve(bim.Scene(cells, channel=ch, mean_velocity_mm_s=1.0), element_size_um=h)
    return s, time.perf_counter() - t


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer and coarser resolutions")
    p.add_argument("--fig4", action="store_true", help="also run the paper's Fig. 4 pair set-up")
    p.add_argument("--table", action="store_true", help="only the tabulated-tracer comparison (section 5)")
    args = p.parse_args(argv)
    print(f"# ptv.bim benchmark (python {sys.version.split()[0]})")
    bim.solve(bim.Scene([bim.Cell(bim.sphere(1.0), velocity_mm_s=(1, 0, 0))]), element_size_um=0.8)  # compile
    if args.table:
        print("\n## 5. tracers: direct evaluation vs tabulated velocity (croissant pair, d = 10 um)")
        table_trace()
        return 0

    print("\n## 1. translating sphere, drag vs 6 pi mu a U")
    rows = sphere_series([0.7, 0.5, 0.35, 0.25] if args.quick else [0.7, 0.5, 0.35, 0.25, 0.18])
    print(f"{'h/a':>6} {'unknowns':>9} {'rel. error':>11} {'time s':>8}")
    for h, n, e, dt in rows:
        print(f"{h:6.2f} {n:9d} {e:11.2e} {dt:8.2f}")
    print(f"time ~ unknowns^{_fit([r[1] for r in rows], [r[3] for r in rows]):.2f}")
    ok = [r for r in rows if r[2] < 5e-3]
    print(f"goal 0.5% in < 5 s: {'met' if ok and ok[0][3] < 5 else 'NOT met'}"
          + (f" (h/a = {ok[0][0]}, {ok[0][3]:.2f} s)" if ok else ""))

    print("\n## 2. free croissant in the 12 x 10 um duct, 42 um window, velocity vs finest")
    sizes = [1.4, 1.1, 0.9, 0.7] if not args.quick else [1.4, 1.1, 0.9, 0.8]
    rows, ref = croissant_series(sizes, 0.7 if args.quick else 0.5)
    print(f"{'h um':>6} {'unknowns':>9} {'rel. error':>11} {'time s':>8} {'U/u_mean':>9}")
    for h, n, e, dt, v in rows:
        print(f"{h:6.2f} {n:9d} {e:11.2e} {dt:8.2f} {v:9.5f}")
    print(f"reference h = {ref[0]} um: {ref[1]} unknowns, {ref[3]:.1f} s, U/u_mean = {ref[2]:.5f}")
    print(f"time ~ unknowns^{_fit([r[1] for r in rows] + [ref[1]], [r[3] for r in rows] + [ref[3]]):.2f}")
    ok = [r for r in rows if r[2] < 1e-2]
    print(f"goal 1% in < 120 s: {'met' if ok and ok[0][3] < 120 else 'NOT met'}"
          + (f" (h = {ok[0][0]} um, {ok[0][3]:.2f} s)" if ok else ""))

    if not args.quick:
        sc = bim.Scene([bim.Cell(bim.croissant())], channel=bim.Channel.rectangular(12.0, 10.0, 42.0),
                       mean_velocity_mm_s=1.0)
        for solver in ("lu", "gmres"):  # the same problem both ways, side by side
            t = time.perf_counter()
            s = bim.solve(sc, element_size_um=0.4, solver=solver)
            dt = time.perf_counter() - t
            print(f"h = 0.4 um, {solver} ({s.info['gmres_iterations']} iterations): {s.info['unknowns']} "
                  f"unknowns, {dt:.1f} s, U/u_mean = {s.cell_velocity_mm_s[0, 0]:.5f} "
                  f"({abs(s.cell_velocity_mm_s[0, 0] / ref[2] - 1):.1e} from h = 0.5), peak RSS {_rss_gb():.2f} GB")

    print("\n## 3. two free croissants, gap 5 um, automatic window")
    s, dt = pair(0.9 if args.quick else 0.8)
    v = s.cell_velocity_mm_s[:, 0]
    print(f"unknowns {s.info['unknowns']}, window {s.info['window_um'][1] - s.info['window_um'][0]:.1f} um, "
          f"time {dt:.1f} s, peak RSS {_rss_gb():.2f} GB, U/u_mean = {v[0]:.4f}, {v[1]:.4f}")
    print(f"goal < 300 s and < 8 GB: {'met' if dt < 300 and _rss_gb() < 8 else 'NOT met'}")
    if args.fig4:
        print("\n## 4. Fig. 4: two free croissants, periods against the gap")
        fig4()
    return 0


def table_trace(d=10.0, spacings=(0.2, 0.1), n_seeds=9):
    """Time and accuracy of Solution.trace with and without a VelocityTable."""
    from ptv.analysis import orbit_periods

    sol = bim.solve(bim.pair_scene(bim.croissant(), d, mean_velocity_mm_s=1.0))
    u0 = sol.cell_velocity_mm_s[0, 0]
    trail, lead = (c.shape.translated(c.position_um) for c in sol.scene.cells)
    x_seed = 0.5 * (trail.axis_extent(2.5)[1] + lead.axis_extent(2.5)[0])
    seeds = np.column_stack([np.full(n_seeds, x_seed), np.linspace(0.5, 4.5, n_seeds), np.zeros(n_seeds)])
    c_um = np.pi * (3 * (3.0 + d / 2) - np.sqrt((3 * 3.0 + d / 2) * (3.0 + 3 * d / 2)))
    duration = 3 * c_um / (0.12 * u0 * 1e3)
    x_lo, x_hi = trail.extent()[0, 0] - 4.0, lead.extent()[1, 0] + 4.0
    rng = np.random.default_rng(0)
    probe = np.column_stack([rng.uniform(x_lo, x_hi, 2000), rng.uniform(-5.9, 5.9, 2000), np.zeros(2000)])
    exact = sol.velocity(probe)
    scale = np.abs(exact - sol.cell_velocity_mm_s[0]).max()

    def periods(tr):
        per = orbit_periods(tr, id="seed")
        return per.set_index("particle").period_s.where(per.set_index("particle").success)

    t = time.perf_counter()
    ref = sol.trace(seeds, duration, zero_out_of_plane="z", n_samples=600)
    t_ref = time.perf_counter() - t
    T_ref = periods(ref)
    print(f"direct: {t_ref:.1f} s for {n_seeds} tracers; co-moving speeds up to {scale:.3f} mm/s")
    print(f"{'grid um':>8} {'points':>7} {'tabulate s':>10} {'trace s':>8} {'speed-up':>8} "
          f"{'max |du|/max|u|':>15} {'p95 |du|':>9} {'max |dT|/T':>10}")
    for h in spacings:
        x = np.arange(x_lo, x_hi + h / 2, h)
        y = np.linspace(-6.0, 6.0, int(round(12.0 / h)) + 1)
        t = time.perf_counter()
        tab = sol.tabulate(x, y, [0.0])
        t_tab = time.perf_counter() - t
        err = np.linalg.norm(tab(probe) - exact, axis=1) / scale
        t = time.perf_counter()
        tr = sol.trace(seeds, duration, zero_out_of_plane="z", n_samples=600, table=tab)
        t_tr = time.perf_counter() - t
        dT = (periods(tr) / T_ref - 1).abs().max()
        print(f"{h:8.2f} {x.size * y.size:7d} {t_tab:10.1f} {t_tr:8.2f} {t_ref / (t_tab + t_tr):8.1f} "
              f"{err.max():15.2e} {np.quantile(err, 0.95):9.2e} {dT:10.2e}", flush=True)



def trapped_orbit_period(sol, d, n_seeds=9):
    """Median trapped-orbit period (s) and the number of trapped orbits, of ``n_seeds``
    tracers on a line across the free pocket of a pair at interior gap ``d`` (um), kept
    in the central plane (z = 0, the paper's streamlines), traced for three turns of the
    largest orbit at v_t ~ 0.12 v_RBC.

    The seed line is across the middle of the free pocket (at y = 2.5 um the leading
    cell's rim reaches back beyond its on-axis rear), as the paper's "vertical line
    between the two cells".  Periods from ptv.analysis.orbit_periods.
    """
    from ptv.analysis import orbit_periods, trapped_tracers

    u0 = sol.cell_velocity_mm_s[0, 0]
    c_um = np.pi * (3 * (3.0 + d / 2) - np.sqrt((3 * 3.0 + d / 2) * (3.0 + 3 * d / 2)))
    duration = 3 * c_um / (0.12 * u0 * 1e3)
    trail, lead = (c.shape.translated(c.position_um) for c in sol.scene.cells)
    x_seed = 0.5 * (trail.axis_extent(2.5)[1] + lead.axis_extent(2.5)[0])
    seeds = np.column_stack([np.full(n_seeds, x_seed), np.linspace(0.5, 4.5, n_seeds), np.zeros(n_seeds)])
    tr = sol.trace(seeds, duration, zero_out_of_plane="z", n_samples=600)
    trapped = trapped_tracers(tr, half_gap_um=d / 2 + 1.5, id="seed")
    per = orbit_periods(tr, id="seed").merge(trapped[["particle", "trapped"]], on="particle")
    ok = per[per.success & per.trapped]
    return (float(ok.period_s.median()) if len(ok) else np.nan), len(ok)


def fig4(gaps=(5.0, 10.0, 15.0, 20.0, 25.0, 30.0), v_rbc=(2.2, 4.7, 8.6), n_seeds=9, element_size_um=None):
    """The paper's Fig. 4 set-up: two free croissants in the 12 x 10 duct.

    Tracers start on a line across the free pocket in the central plane (z = 0) and are
    kept in it (the paper's streamlines); their periods come from
    ptv.analysis.orbit_periods, the median over the trapped orbits gives T(d), and
    ptv.analysis.fit_period_law gives v_t.  Frozen rigid shapes make the flow linear
    in the driving: T scales as 1 / v_RBC and v_t / v_RBC is the same at every speed,
    so one solve per gap serves all three speeds.
    """
    from ptv.analysis import fit_period_law

    shape = bim.croissant()
    rows = []
    for d in gaps:
        t = time.perf_counter()
        sol = bim.solve(bim.pair_scene(shape, d, mean_velocity_mm_s=1.0), element_size_um=element_size_um)
        u0 = sol.cell_velocity_mm_s[0, 0]
        T, n_ok = trapped_orbit_period(sol, d, n_seeds)
        rows.append((d, u0, T, n_ok, time.perf_counter() - t))
        print(f"d = {d:5.1f} um: U = {u0:.4f} u_mean, median trapped-orbit T = {T * 1e3:8.2f} ms "
              f"(at u_mean = 1 mm/s), {n_ok}/{n_seeds} trapped orbits, {rows[-1][-1]:.0f} s", flush=True)
    d = np.array([r[0] for r in rows])
    u0 = np.array([r[1] for r in rows])
    T1 = np.array([r[2] for r in rows])
    print(f"\n{'v_RBC mm/s':>10} " + " ".join(f"T({g:.0f}) ms" for g in d)
          + "   v_t (all d)  v_t/v_RBC   v_t (d>=10)  v_t/v_RBC")
    for v in v_rbc:
        T = T1 * u0 / v  # the cells move at u0 per unit mean velocity
        cells = []
        for sel in (np.ones(len(d), bool), d >= 10):
            fit = fit_period_law(d[sel], T[sel], a_um=3.0)
            vt = fit.v_t_mm_s if fit else np.nan
            cells.append(f"{vt:11.3f}  {vt / v:9.3f}")
        print(f"{v:10.1f} " + " ".join(f"{x * 1e3:9.1f}" for x in T) + "   " + "   ".join(cells))
    return rows


if __name__ == "__main__":
    raise SystemExit(main())
