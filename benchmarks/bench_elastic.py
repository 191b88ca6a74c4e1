"""Elastic cells (ptv.bim.settle): accuracy and time, each beside a finer run.

    python benchmarks/bench_elastic.py --shear    # capsule in simple shear
    python benchmarks/bench_elastic.py --speed    # explicit vs semi-implicit step, same run
    python benchmarks/bench_elastic.py --settle   # a red cell settled in the duct
    python benchmarks/bench_elastic.py --pair NPZ # a settled croissant pair: T(d), v_t / v_RBC
    python benchmarks/bench_elastic.py --shear-nh # neo-Hookean capsule vs the published curves
    python benchmarks/bench_elastic.py --shear-nh-conv  # its mesh and time-step convergence
    python benchmarks/bench_elastic.py --shear-bending  # with bending, vs Pozrikidis 2001
    python benchmarks/bench_elastic.py --ratio    # viscosity ratio 1 vs 5: shear, cost per step
    python benchmarks/bench_elastic.py --area     # area change of a red cell vs K_a
    python benchmarks/bench_elastic.py --periodic # lever: periodic images vs the open window
    python benchmarks/bench_elastic.py --fig4 --save PREFIX   # the three speeds of Fig. 4
    python benchmarks/bench_elastic.py --levers LABEL=NPZ ... # what moves v_t / v_RBC
    python benchmarks/bench_elastic.py --pair-relax NPZ     # lever: longer joint settling
        [--flow-cfl 0.2] [--save PREFIX] [--resume PREFIX] [--elastic-only]
    python benchmarks/bench_elastic.py --settle --h 0.9 --start NPZ --keep-going  # stays steady?
    python benchmarks/bench_elastic.py --slipper [--h 1.2] [--max-ms 20]  # off-axis start at 6.50 mm/s
    python benchmarks/bench_elastic.py --folds NPZ ... [--area-law vertex]  # mesh-scale folds of saved cells

1. A spherical Skalak capsule (C = 1, no bending, viscosity ratio 1) in simple shear:
   Taylor deformation D at gamma t = 2 on three meshes, against the small-deformation
   law D = 25/12 Ca (Barthes-Biesel & Rallison 1981) and against the finest mesh.
2. Speed: a red cell (default Membrane) released on the axis of the 12 x 10 um duct,
   1 ms with the explicit Heun step at its limit (the fine-step reference) and with
   the semi-implicit ROS2 step at the default and at larger strain caps: time per
   simulated ms and the difference of the final shape and speed from the reference.
3. Settle: the red cell in chunks of 2 ms at v_RBC ~ 2.83 mm/s (until steady or
   ``--max-ms``): v_RBC / u_mean, area and volume drift, length / width / height and
   the rear dimple, centroid y / z, time; ``--save`` keeps the settled cell.
4. Pair: two copies of the saved cell (Cell.at) at gaps 10 and 20 um, settled together
   for 1 ms and frozen: T(d) from tracers, v_t / v_RBC from fit_period_law, beside the
   same shapes frozen rigid, in the same run.

5. Shear, neo-Hookean (``--shear-nh``): steady D against Ramanujan & Pozrikidis 1998
   and Doddi & Bagchi 2008 (NH_SHEAR_PUBLISHED) on three meshes.
5b. Shear with bending (``--shear-bending``): the neo-Hookean capsule of Pozrikidis
   2001 (Ca_E = 0.05, E_B / (a^2 E_s) = 0.0375; BENDING_SHEAR) on three meshes.
6. Fig. 4 (``--fig4``): at v_RBC = 2.2, 4.7, 8.6 mm/s a cell settled for 45 um of
   travel, pairs at d = 10, 15, 20 um, v_t / v_RBC elastic and rigid beside the
   paper's simulated value (about 17 min per speed, measured: docs/bim.md).  At the
   recommended resolution (h 0.9 um, 252 vertices) run as ``--settle`` + ``--pair-relax``
   with ``--u-mean`` (docs/bim.md, "The three speeds at the recommended resolution"),
   after 10 ms of joint settling, v_t / v_RBC (median orbit, actual on-axis gap):

       v_RBC mm/s   elastic   frozen rigid   rigid parametric   paper sim.   time
          2.2        0.187         -              0.214           0.129      15 min
          2.83       0.181       0.178            0.214          ~0.126      27 min
          8.6        0.139       0.134            0.214           0.113      32 min

   (2.83 mm/s continued: 0.179 / 0.169 after 30 / 50 ms together, from cells with
   mesh-scale folds; at 8.6 mm/s the cell folds on the 0.9 um mesh after ~6 ms, alone as
   in the pair: the resolved values are the 2.2 and 2.83 mm/s ones.)  Speed goals: one
   cell settled < 10 min (met: 154 s at 8.6 mm/s, 252 vertices), the three-speed table
   < 1 h (met at 162 vertices, 51 min; ~74 min at 252 vertices and load ~8-9).
7. Levers (``--levers``): frozen rigid pairs of saved cells (mesh, settle length) and
   of the parametric croissant, T from the median and from the largest orbit, d on
   the axis or between the outlines.

8. Area law (``--area-law``, ``--folds``): one cell, 252 vertices, 2.83 mm/s, from rest,
   cap 0.2 (``--settle --h 0.9 --max-ms 30 --keep-going --flow-cfl 0.2 --area-law X
   --save X.npz``, then ``--folds X.npz --area-law X``; load ~3; docs/bim.md, "The
   vertex area law does not remove the folds"):

       law       t ms  v_RBC/u_mean  L/W/H/dimple um         bendE  J-1 rms  checker  ring J-1 rms  ring checker
       triangle   16      1.6154     4.95/7.72/6.86/1.80     22.2   0.0071    1.12      0.0035        0.48
       vertex     16      1.6217     4.97/7.55/6.89/1.90     23.8   0.0549    1.02      0.0067        1.03
       triangle   30      1.6173     4.98/7.65/6.69/1.78     25.5   0.0073    1.10      0.0035        0.54
       vertex     30      1.6354     5.00/7.31/6.79/1.87     34.2   0.1197    1.05      0.0136        1.15

   The vertex law keeps the triangle-scale checkerboard (checker ~1) at 8-16 x the
   amplitude and the cell narrows after ~18 ms: the default stays "triangle".
   Levers at 2.83 mm/s after 10 ms together (``--pair-relax ... --chunks-ms 10
   --flow-cfl 0.2``; frozen: the same pairs solved rigid), v_t / v_RBC (paper ~0.126):

       cell (triangle law)                     elastic  frozen  time s
       h 0.9 um, 252 vertices, G_s 5 (before)   0.181    0.178    797
       h 0.8 um, 362 vertices, G_s 5            0.180    0.176   1208
       h 0.9 um, 252 vertices, G_s 2.5          0.171    0.161    365 + 41 (--shear-modulus 2.5;
                                                                          20 ms together: 0.171)

   G_s 2.5 at the three speeds (252 vertices, h 0.9, ratio 1, cap 0.2, 10 ms together;
   ``--shear-modulus 2.5 --settle ... --save c.npz`` then ``--pair-relax c.npz --chunks-ms
   10 --flow-cfl 0.2``, u_mean 1.346 / 2.831 / 5.134; docs/bim.md, "G_s = 2.5 uN/m at the
   three speeds"; wall time of both gaps with the frozen pairs, load 2-6):

       v_RBC   L/W/H/dimple um (alone)   elastic  frozen  paper sim.  vs paper  pair s  max RSS
        2.2    5.15/7.65/6.86/1.89        0.172    0.170    0.129      +33 %     460   1.42 GB
        2.83   5.21/7.49/6.75/1.88        0.171    0.161   ~0.126      +36 %     406     -
        4.7    5.77/7.14/6.50/2.30        0.154    0.141    0.118      +31 %     596   1.37 GB
        8.6    6.44/6.90/6.37/3.01        0.128    0.124    0.113      +13 %     930   1.38 GB

   Falls with speed (-26 % from 2.2 to 8.6; the paper -12 %); within 15 % only at 8.6 mm/s,
   where the pair's cells fold (bending energy 28.6 -> 51 pN um in the 10 ms, at d = 20 as
   at 10): not a resolved value.  Three-speed table 38 min (< 1 h), one cell 84-166 s.
   Viscosity ratio 5 at 2.83 mm/s (G_s 2.5; ``--viscosity-ratio 5 --pair-relax x --resume
   PG25 --chunks-ms 10 --flow-cfl 0.2``: the ratio-1 pair after 10 ms, 10 ms more at 5):
   elastic 0.171, frozen 0.161, as ratio 1 (T 45.88 / 91.86 vs 45.94 / 91.95 ms; 1012 s,
   1.52 GB); the cell from rest (``--viscosity-ratio 5 --settle --h 0.9 ...``) reaches the
   ratio-1 croissant more slowly (dimple 2.00 vs 1.88 um at 30 ms), 2.1 x the time per ms.
   Membrane motion (``--membrane-motion PG25_d10.npz PG25_d20.npz --shear-modulus 2.5``):
   the settled pair's vertex velocity is rigid to 0.08 % of v_RBC (0.03 % with a 17 x
   smaller step, 0.01 % at ratio 5), yet its pocket flow differs from the frozen pair's by
   3.2-3.3 % rms and the cells move 0.84 % slower; at the triangle centroids (the
   collocation points, before the spread to the vertices) the velocity is non-rigid by
   1.5 % of v_RBC (6.5 % of the pocket flow): a triangle-scale artefact of the elastic
   discretisation, the likely source of the 6 % elastic-frozen gap (docs/bim.md).

    python benchmarks/bench_elastic.py --settle --h 1.2 --max-ms 16 --save cell.npz
    python benchmarks/bench_elastic.py --pair cell.npz
"""

import argparse
import os
import time

# One BLAS thread: on the shared 2-core machine OpenBLAS's threads made a 486 x 486
# eigh 50 x slower (14.5 s vs 0.3 s, measured); the heavy kernels are numba's.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from ptv import bim  # noqa: E402
from ptv.bim import _elastic as E  # noqa: E402

DUCT = (12.0, 10.0)
#: Membrane keywords of the red cells of every run (``--area-law`` sets ``area_law``,
#: ``--shear-modulus`` ``shear_modulus_uN_m``, ``--viscosity-ratio`` ``viscosity_ratio``).
MEMBRANE_KW = {}
#: u_mean for v_RBC ~ 2.83 mm/s (a settling red cell moves at ~1.60 u_mean, measured).
U_MEAN = 2.83 / 1.60


def shear(Ca_list=(0.05,), sizes=(0.5, 0.35, 0.25), gamma_t=2.0, scheme="semi-implicit"):
    print(f"## 1. spherical Skalak capsule (C = 1) in simple shear, D at gamma t = {gamma_t:.1f}, {scheme}, "
          f"area law {MEMBRANE_KW.get('area_law', 'triangle')}")
    print(" Ca  vertices  steps      D   D/(25/12 Ca)-1  vs finest   area drift   time s")
    for Ca in Ca_list:
        res = []
        for h in sizes:
            a, G, mu = 1.0, 1.0, 1.0
            gamma = Ca * G / (mu * a) * 1e3
            s = bim.sphere(a, element_size_um=h)
            mem = bim.Membrane(shear_modulus_uN_m=G, area_modulus_uN_m=3 * G, bending_modulus_J=0.0,
                               area_law=MEMBRANE_KW.get("area_law", "triangle"))
            scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
            t0 = time.perf_counter()
            r = bim.settle(scene, duration_s=gamma_t / gamma, scheme=scheme)
            dt = time.perf_counter() - t0
            D = E.taylor_deformation(r.shapes[0].vertices, r.shapes[0].triangles) if r else np.nan
            h_ = r.history
            res.append((len(s.vertices), r.info["steps"], D, h_.area_um2.iloc[-1] / h_.area_um2.iloc[0] - 1, dt))
        Dref = res[-1][2]
        for nv, steps, D, da, dt in res:
            print(f"{Ca:5.3f} {nv:8d} {steps:6d} {D:8.4f} {D / (25 / 12 * Ca) - 1:+13.2%} {D / Dref - 1:+10.2%} "
                  f"{da:+11.2%} {dt:8.1f}")


def _tank_treading(x, u, gamma):
    """Membrane angular velocity about the vorticity axis (z) relative to -gamma / 2
    (a rigid sphere's): the area-free mean of (x u_y - y u_x) / (x^2 + y^2) over the
    vertices near the shear plane (|z| < 0.3 of the radius), centroid removed."""
    r = x - x.mean(0)
    near = np.abs(r[:, 2]) < 0.3 * np.abs(r).max()
    w = (r[near, 0] * u[near, 1] - r[near, 1] * u[near, 0]) / (r[near, 0] ** 2 + r[near, 1] ** 2)
    return float(w.mean() * 1e3 / (-gamma / 2))


def ratio(lams=(1.0, 5.0), Ca=0.2, h=0.35, gamma_t=4.0, duct_steps=6, duct_h=1.2):
    """Viscosity ratio: a Skalak capsule (C = 1) in shear (D, inclination, tank-treading)
    and the cost per step, free and for a red cell in the duct, ratio 1 beside 5."""
    print(f"## viscosity ratio: spherical Skalak capsule (C = 1, no bending) in shear, Ca = {Ca}, "
          f"h = {h} a, gamma t = {gamma_t}")
    print("lambda  vertices  steps       D  D/(25/12 Ca)-1  theta/pi  omega_tt/(gamma/2)  area drift  s/step")
    for lam in lams:
        a, G, mu = 1.0, 1.0, 1.0
        gamma = Ca * G / (mu * a) * 1e3
        s = bim.sphere(a, element_size_um=h)
        mem = bim.Membrane(shear_modulus_uN_m=G, area_modulus_uN_m=3 * G, bending_modulus_J=0.0, viscosity_ratio=lam)
        scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
        t0 = time.perf_counter()
        r = bim.settle(scene, duration_s=gamma_t / gamma)
        dt = time.perf_counter() - t0
        x = r.shapes[0].vertices
        t = r.shapes[0].triangles
        D = E.taylor_deformation(x, t)
        _, S, _ = E.second_moment(x, t)
        w, v = np.linalg.eigh(S[:2, :2])
        theta = float(np.arctan2(v[1, -1], v[0, -1]) % np.pi) / np.pi
        flow = E.ElasticFlow(r.solution.scene, [E.make_mechanics(r.cells[0].shape, r.cells[0].reference_shape, mem)])
        us = flow.solve([x])[0][0]
        tt = _tank_treading(x, us, gamma)
        hh = r.history
        print(f"{lam:6.1f} {len(x):9d} {r.info['steps']:6d} {D:7.4f} {D / (25 / 12 * Ca) - 1:+14.2%} {theta:9.3f} "
              f"{tt:19.3f} {hh.area_um2.iloc[-1] / hh.area_um2.iloc[0] - 1:+11.2%} {dt / r.info['steps']:7.2f}",
              flush=True)
    print(f"## cost per step, a red cell (default membrane, h = {duct_h} um) in the 12 x 10 um duct, {duct_steps} steps")
    print("lambda  vertices  wall elements  s/step  vx mm/s  area change")
    for lam in lams:
        cell = bim.Cell(bim.biconcave(element_size_um=duct_h), membrane=bim.Membrane(viscosity_ratio=lam))
        sc = bim.Scene([cell], channel=bim.Channel.rectangular(*DUCT), mean_velocity_mm_s=U_MEAN)
        bim.settle(sc, duration_s=1e-7)          # numba compilation outside the timing
        t0 = time.perf_counter()
        r = bim.settle(sc, duration_s=duct_steps * 35e-6)
        dt = time.perf_counter() - t0
        hh = r.history
        print(f"{lam:6.1f} {r.info['vertices'][0]:9d} {r.info['wall_elements']:14d} {dt / r.info['steps']:7.2f} "
              f"{hh.vx_mm_s.iloc[-1]:8.4f} {hh.area_um2.iloc[-1] / hh.area_um2.iloc[0] - 1:+11.2%}", flush=True)


def area(speeds=((8.6, 1.66), (4.7, 1.64)), ratios=(100, 500), travel_um=20.0, h=1.2):
    """Area change of a red cell released on the duct axis against the area modulus
    K_a / G_s (the default 100 beside 500), ``travel_um`` of travel at each v_RBC (u_mean
    = v_RBC / beta): the elastic area strain, set within ~20 um of travel."""
    print(f"## red cell (h {h} um) released on the axis, {travel_um} um of travel; area change vs K_a")
    print("v_RBC  K_a/G_s  steps  dt us  limit us  area change  max |dA|  vol change  vx mm/s  time s")
    for v, beta in speeds:
        for ka in ratios:
            mem = bim.Membrane(area_modulus_uN_m=5.0 * ka)
            cell = bim.Cell(bim.biconcave(element_size_um=h), membrane=mem)
            sc = bim.Scene([cell], channel=bim.Channel.rectangular(*DUCT), mean_velocity_mm_s=v / beta)
            t0 = time.perf_counter()
            r = bim.settle(sc, duration_s=travel_um * 1e-3 / v)
            dt = time.perf_counter() - t0
            hh = r.history
            da = hh.area_um2 / hh.area_um2.iloc[0] - 1
            print(f"{v:5.1f} {ka:8d} {r.info['steps']:6d} {r.info['time_step_s'] * 1e6:5.1f} "
                  f"{r.info['stability_limit_s'] * 1e6:9.0f} {da.iloc[-1]:+11.2%} {da.abs().max():9.2%} "
                  f"{hh.volume_um3.iloc[-1] / hh.volume_um3.iloc[0] - 1:+10.1e} {hh.vx_mm_s.iloc[-1]:8.4f} {dt:7.0f}  "
                  f"{r.reason}", flush=True)


#: Steady Taylor deformation of a neo-Hookean capsule (viscosity ratio 1, no bending)
#: in simple shear against Ca_E = mu gamma a / E_s, E_s = 3 G_s (the convention of
#: Ramanujan & Pozrikidis 1998, JFM 361, 117), read from the published curves as
#: digitised in D. Huet's Basilisk sandbox (github.com/comphy-lab/basilisk-C,
#: basilisk-wiki/sandbox/huet/tests/lagrangian_caps/data/nh_shear_3d/): Ramanujan &
#: Pozrikidis 1998 (boundary elements; plateau mean over gamma t = 3-5, 2.6-8, 3-8)
#: and Doddi & Bagchi 2008 (Int. J. Multiphase Flow 34, 966; immersed boundary,
#: plateau after gamma t = 2-4).  None: not in the data (RP 1998 at 0.025 stops at
#: gamma t = 1.4, still rising).
NH_SHEAR_PUBLISHED = {0.0125: (None, 0.083), 0.025: (None, 0.162), 0.05: (0.262, 0.278),
                      0.1: (0.385, 0.392), 0.2: (0.502, None)}


def shear_nh(Ca_E=(0.0125, 0.05, 0.1), sizes=(0.5, 0.35, 0.25), gamma_t=3.5):
    """Neo-Hookean capsule in simple shear: D at gamma t = ``gamma_t`` (mean over the
    last 0.5 / gamma, the published plateaus) on three meshes, against the published
    nonlinear curves (NH_SHEAR_PUBLISHED) and the finest mesh."""
    print(f"## 1b. spherical neo-Hookean capsule in simple shear, D at gamma t = {gamma_t:g} (mean of the "
          "last 0.5), semi-implicit")
    print("Ca_E  Ca_G  vertices      D    vs R&P 1998  vs D&B 2008  vs finest  area drift  time s")
    for ca in Ca_E:
        res = []
        for h in sizes:
            G, mu, a = 1.0, 1.0, 1.0
            gamma = 3 * ca * G / (mu * a) * 1e3          # Ca_G = mu gamma a / G_s = 3 Ca_E
            s = bim.sphere(a, element_size_um=h)
            mem = bim.Membrane(shear_modulus_uN_m=G, bending_modulus_J=0.0, law="neo-hookean")
            scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
            t0 = time.perf_counter()
            Ds, r = [], None
            for gt in (gamma_t - 0.5, 0.25, 0.25):      # D at gamma t - 0.5, - 0.25 and gamma t
                r = bim.settle(scene if r is None else bim.Scene(r.cells, viscosity_mpa_s=mu, shear_rate_1_s=gamma),
                               duration_s=gt / gamma)
                if not r:
                    break
                Ds.append(E.taylor_deformation(r.shapes[0].vertices, r.shapes[0].triangles))
            dt = time.perf_counter() - t0
            D = float(np.mean(Ds)) if r else np.nan
            a0 = 4 * np.pi * a ** 2
            res.append((len(s.vertices), D, r.history.area_um2.iloc[-1] / a0 - 1 if r else np.nan, dt))
        Dref = res[-1][1]
        rp, db = NH_SHEAR_PUBLISHED.get(ca, (None, None))
        for nv, D, da, dt in res:
            vs = [f"{D / ref - 1:+11.2%}" if ref else f"{'-':>11s}" for ref in (rp, db)]
            print(f"{ca:6.4f} {3 * ca:5.3f} {nv:7d} {D:7.4f}  {vs[0]}  {vs[1]} {D / Dref - 1:+10.2%} "
                  f"{da:+10.2%} {dt:7.1f}", flush=True)



#: Steady D of the same neo-Hookean case from D. Huet's high-resolution front-tracking
#: runs in the same sandbox (data/nh_shear_3d/high_res_ca0.05.txt and _ca0.1.txt,
#: column 4: D = (r_max - r_min) / (r_max + r_min) over all nodes; walls at 4 a): 0.2630
#: at gamma t = 3.5 (0.2626 at 6.3) and 0.3817 at gamma t = 5.5.  A code's own runs,
#: not a published table; they agree with Ramanujan & Pozrikidis 1998 to 0.4-0.9 %.
NH_SHEAR_HUET_HIGH_RES = {0.05: 0.2630, 0.1: 0.3817}


def shear_nh_convergence(ca=0.05, sizes=(0.35, 0.25, 0.2, 0.18), gamma_t=3.5, halve_dt_at=0.25):
    """Is the gap to Ramanujan & Pozrikidis 1998 resolution or method?  The neo-Hookean
    capsule of ``shear_nh`` at one Ca_E on finer meshes (to 492 vertices) and, at
    ``halve_dt_at``, with half the time step (flow_cfl 0.025): second-moment and
    profile D beside the published values and Huet's high-resolution run."""
    print(f"## 1c. neo-Hookean capsule, Ca_E = {ca}: mesh and time-step convergence, D at gamma t = {gamma_t:g} "
          "(mean of the last 0.5)")
    print("vertices  flow_cfl  steps  D 2nd-mom  D profile  2nd-mom vs R&P  vs D&B  vs Huet hi-res  "
          "profile vs R&P  area  time s")
    rp, db = NH_SHEAR_PUBLISHED[ca]
    hu = NH_SHEAR_HUET_HIGH_RES.get(ca)
    runs = [(h, None) for h in sizes] + ([(halve_dt_at, 0.025)] if halve_dt_at else [])
    for h, cfl in runs:
        G, mu, a = 1.0, 1.0, 1.0
        gamma = 3 * ca * G / (mu * a) * 1e3
        s = bim.sphere(a, element_size_um=h)
        mem = bim.Membrane(shear_modulus_uN_m=G, bending_modulus_J=0.0, law="neo-hookean")
        scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
        t0 = time.perf_counter()
        Ds, Dp, r, steps = [], [], None, 0
        for gt in (gamma_t - 0.5, 0.25, 0.25):
            r = bim.settle(scene if r is None else bim.Scene(r.cells, viscosity_mpa_s=mu, shear_rate_1_s=gamma),
                           duration_s=gt / gamma, flow_cfl=cfl)
            if not r:
                break
            steps += r.info["steps"]
            x, t = r.shapes[0].vertices, r.shapes[0].triangles
            Ds.append(E.taylor_deformation(x, t))
            Dp.append(profile_deformation(x, t))
        dt = time.perf_counter() - t0
        D, P = (float(np.mean(v)) if r else np.nan for v in (Ds, Dp))
        da = r.history.area_um2.iloc[-1] / (4 * np.pi * a ** 2) - 1 if r else np.nan
        print(f"{len(s.vertices):8d} {cfl or 0.05:9.3f} {steps:6d} {D:10.4f} {P:10.4f} {D / rp - 1:+15.2%} "
              f"{D / db - 1:+7.2%} {D / hu - 1 if hu else np.nan:+15.2%} {P / rp - 1:+15.2%} {da:+6.2%} {dt:7.1f}",
              flush=True)


#: A neo-Hookean capsule with bending in simple shear (Pozrikidis 2001, JFM 440, 269):
#: Ca_E = mu gamma a / E_s = 0.05 (E_s = 3 G_s, as above), reduced bending modulus
#: E_B / (a^2 E_s) = 0.0375 (E_B taken as the Helfrich kappa: kappa / (a^2 G_s) =
#: 0.1125, the reading of D. Huet's Basilisk reproduction of the case,
#: basilisk-wiki/sandbox/huet/tests/lagrangian_caps/bending_shear.c, whose bending force
#: is Helfrich's with kappa = E_B), viscosity ratio 1, unstressed sphere, no spontaneous
#: curvature.  Steady D = (r_max - r_min) / (r_max + r_min) in the shear plane, read from
#: the digitised curves of the same sandbox (data/bending_shear/*.csv): the mean over
#: the curve's plateau (gamma t >= 1.1; Pozrikidis's curve stops at 1.83).  Other
#: published values of the same case, for the spread: Guckenberger et al. 2016 (their
#: methods C/S, boundary integral) 0.133, Le 2010 0.146, Zhu & Brandt 2015 0.154, Le 2009
#: 0.164, Huang et al. 2012 0.165 (the same files; the spread is the bending models'
#: and moduli conventions', Guckenberger et al. 2016 sec. 5).
BENDING_SHEAR = {"Ca_E": 0.05, "Eb": 0.0375, "pozrikidis_2001": 0.1433,
                 "spread": {"Guckenberger 2016": 0.1334, "Le 2010": 0.1460, "Zhu 2015": 0.1536,
                            "Le 2009": 0.1640, "Huang 2012": 0.1650}}


def profile_deformation(x, t, h=None):
    """D = (r_max - r_min) / (r_max + r_min) of the vertices within h/2 of the shear
    plane z = z_c (radii from the centroid): Pozrikidis's and Huet's definition."""
    x = np.asarray(x, float)
    c = x.mean(0)
    if h is None:
        p = x[np.asarray(t)]
        h = float(np.linalg.norm(p - np.roll(p, -1, axis=1), axis=-1).mean())
    near = np.abs(x[:, 2] - c[2]) < 0.5 * h
    r = np.linalg.norm((x - c)[near][:, :2], axis=1)
    return float((r.max() - r.min()) / (r.max() + r.min()))


def shear_bending(sizes=(0.5, 0.35, 0.25), gamma_t=2.0):
    """Pozrikidis 2001: a neo-Hookean capsule with bending in shear (BENDING_SHEAR), D on
    three meshes (mean over the last 0.5 / gamma), both definitions of D, against the
    published plateau and the finest mesh."""
    ca, eb = BENDING_SHEAR["Ca_E"], BENDING_SHEAR["Eb"]
    ref = BENDING_SHEAR["pozrikidis_2001"]
    print(f"## 1c. neo-Hookean capsule with bending in shear (Pozrikidis 2001): Ca_E = {ca}, E_B/(a^2 E_s) = {eb}, "
          f"D at gamma t = {gamma_t:g} (mean of the last 0.5)")
    print("vertices  steps  D profile  vs P2001  D 2nd-moment  vs P2001  profile vs finest  area drift  time s")
    rows = []
    for h in sizes:
        G, mu, a = 1.0, 1.0, 1.0
        gamma = 3 * ca * G / (mu * a) * 1e3
        kappa_J = eb * 3 * G * a ** 2 * 1e-18          # pN um -> J
        s = bim.sphere(a, element_size_um=h)
        mem = bim.Membrane(shear_modulus_uN_m=G, bending_modulus_J=kappa_J, law="neo-hookean")
        scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
        t0 = time.perf_counter()
        Dp, Dm, r, steps = [], [], None, 0
        for gt in (gamma_t - 0.5, 0.25, 0.25):
            r = bim.settle(scene if r is None else bim.Scene(r.cells, viscosity_mpa_s=mu, shear_rate_1_s=gamma),
                           duration_s=gt / gamma)
            if not r:
                break
            steps += r.info["steps"]
            x, t = r.shapes[0].vertices, r.shapes[0].triangles
            Dp.append(profile_deformation(x, t))
            Dm.append(E.taylor_deformation(x, t))
        dt = time.perf_counter() - t0
        da = r.history.area_um2.iloc[-1] / (4 * np.pi * a ** 2) - 1 if r else np.nan
        rows.append((len(s.vertices), steps, np.mean(Dp) if r else np.nan, np.mean(Dm) if r else np.nan, da, dt))
    Dref = rows[-1][2]
    for nv, steps, dp, dm, da, dt in rows:
        print(f"{nv:8d} {steps:6d} {dp:10.4f} {dp / ref - 1:+9.2%} {dm:13.4f} {dm / ref - 1:+9.2%} "
              f"{dp / Dref - 1:+18.2%} {da:+11.2%} {dt:7.1f}", flush=True)
    print("published, same case: Pozrikidis 2001 %.4f; " % ref
          + ", ".join(f"{k} {v:.4f}" for k, v in BENDING_SHEAR["spread"].items()))


def _red_cell_scene(h, u_mean=U_MEAN):
    c = bim.Cell(bim.biconcave(element_size_um=h), membrane=bim.Membrane(**MEMBRANE_KW))
    return bim.Scene([c], channel=bim.Channel.rectangular(*DUCT), mean_velocity_mm_s=u_mean)


def shape_metrics(shape):
    """Length (x), width (y), height (z) extents and the rear dimple (um): the
    length minus the thickness on the axis through the centroid (0 for a convex
    cell; a croissant's or parachute's rear concavity)."""
    v = np.asarray(shape.vertices)
    cen = E.second_moment(v, shape.triangles)[0]
    ext = np.ptp(v, axis=0)
    s = bim.Shape(v - cen * [0, 1, 1], shape.triangles)
    rear, front = s.axis_extent()
    return ext[0], ext[1], ext[2], ext[0] - (front - rear)


def speed(h=1.4, duration_ms=1.0, cfls=(0.05, 0.2, 0.5)):
    print(f"## 2. explicit vs semi-implicit: red cell in the {DUCT[0]:g} x {DUCT[1]:g} um duct, h = {h} um, "
          f"{duration_ms} ms, u_mean = {U_MEAN:.3f} mm/s")
    print("scheme          cap   steps   dt us   vx mm/s   vs ref    max |dx| um  area drift   time s   s / sim ms")
    runs = [("explicit", None)] + [("semi-implicit", c) for c in cfls]
    out = []
    for scheme, cfl in runs:
        t0 = time.perf_counter()
        r = bim.settle(_red_cell_scene(h), duration_s=duration_ms * 1e-3, scheme=scheme, flow_cfl=cfl)
        out.append((scheme, cfl, r, time.perf_counter() - t0))
    ref = out[0][2]
    xr = ref.shapes[0].vertices
    for scheme, cfl, r, dt in out:
        hh = r.history
        dx = np.abs(r.shapes[0].vertices - xr).max()
        print(f"{scheme:14s} {cfl or 0:5.2f} {r.info['steps']:6d} {r.info['time_step_s'] * 1e6:7.2f} "
              f"{hh.vx_mm_s.iloc[-1]:9.4f} {hh.vx_mm_s.iloc[-1] / ref.history.vx_mm_s.iloc[-1] - 1:+8.2%} "
              f"{dx:12.4f} {hh.area_um2.iloc[-1] / hh.area_um2.iloc[0] - 1:+11.3%} {dt:8.1f} "
              f"{dt / duration_ms:10.1f}   {r.reason}")


def settle_one(h=1.2, chunk_ms=2.0, max_ms=40.0, cfl=None, u_mean=U_MEAN, start=None, keep_going=False):
    """Settle in chunks of ``chunk_ms`` (each continues from the previous settled cell,
    stress-free state kept), printing each; steady when, over the last chunk, v_RBC
    changed by < 0.2 % and each shape measure by < 0.02 um (``keep_going``: report it
    and go on to ``max_ms``, to see whether a steady cell stays steady)."""
    print(f"## 3. red cell settled in the duct, h = {h} um, u_mean = {u_mean:.3f} mm/s, chunks of {chunk_ms} ms")
    print("  t ms  steps  v_RBC mm/s  v_RBC/u_mean  area drift  vol drift   L um   W um   H um  dimple um  "
          "y, z um        time s")
    scene = _red_cell_scene(h, u_mean)
    if start is not None:      # continue from a saved settled cell (times from its save)
        scene = bim.Scene([load_settled(start)], channel=scene.channel, mean_velocity_mm_s=u_mean)
    t0 = time.perf_counter()
    t_ms, steps, prev, a0, v0 = 0.0, 0, None, None, None
    while t_ms < max_ms - 1e-9:
        r = bim.settle(scene, duration_s=chunk_ms * 1e-3, flow_cfl=cfl)
        hh = r.history
        if a0 is None:
            a0, v0 = hh.area_um2.iloc[0], hh.volume_um3.iloc[0]
        t_ms += chunk_ms
        steps += r.info["steps"]
        m = np.array(shape_metrics(r.shapes[0]))
        vx = hh.vx_mm_s.iloc[-1]
        print(f"{t_ms:6.1f} {steps:6d} {vx:11.4f} {vx / u_mean:13.4f} {hh.area_um2.iloc[-1] / a0 - 1:+11.3%} "
              f"{hh.volume_um3.iloc[-1] / v0 - 1:+10.1e} {m[0]:6.2f} {m[1]:6.2f} {m[2]:6.2f} {m[3]:10.2f} "
              f"{hh.y_um.iloc[-1]:+6.3f} {hh.z_um.iloc[-1]:+6.3f} {time.perf_counter() - t0:8.1f}   "
              f"{'' if r else r.reason}", flush=True)
        if not r:
            break
        scene = bim.Scene(r.cells, channel=scene.channel, mean_velocity_mm_s=u_mean)
        if prev is not None and abs(vx / prev[0] - 1) < 2e-3 and np.abs(m - prev[1]).max() < 0.02:
            print(f"   steady after {t_ms:g} ms", flush=True)
            if not keep_going:
                break
        prev = (vx, m)
    return r


def tank_treading_rate(x0, x1, dt_s):
    """Membrane rotation about the z axis (rad/s) between two states of the same
    mesh: the mean unwrapped change of each vertex's angle about the centroid in the
    x-y plane, over the vertices within 1 um of the centroid's z (the plane the camera
    sees).  Zero for a steady shape whose membrane does not move (a croissant); a
    tank-treading slipper turns its membrane steadily (a material point goes round)."""
    x0, x1 = np.asarray(x0, float), np.asarray(x1, float)
    r0, r1 = x0 - x0.mean(0), x1 - x1.mean(0)
    near = (np.abs(r0[:, 2]) < 1.0) & (np.hypot(r0[:, 0], r0[:, 1]) > 1.0)
    dphi = np.angle(np.exp(1j * (np.arctan2(r1[near, 1], r1[near, 0]) - np.arctan2(r0[near, 1], r0[near, 0]))))
    return float(np.mean(dphi) / dt_s)


def slipper(h=0.9, v_rbc=6.5, beta=1.65, y0_um=1.0, chunk_ms=2.0, max_ms=20.0, cfl=0.2):
    """The slipper at ``v_rbc``: one red cell (default membrane) released ``y0_um``
    off the axis along the 12 um side (the camera's), u_mean = v_rbc / beta, settled
    in chunks; each chunk: speed, centroid y / z, extents, the rear dimple, and the
    membrane's rotation about z (``tank_treading_rate``; a slipper tank-treads, a
    croissant's membrane is still)."""
    u_mean = v_rbc / beta
    cell = bim.Cell(bim.biconcave(element_size_um=h), position_um=(0.0, y0_um, 0.0),
                    membrane=bim.Membrane(**MEMBRANE_KW))
    scene = bim.Scene([cell], channel=bim.Channel.rectangular(*DUCT), mean_velocity_mm_s=u_mean)
    print(f"## slipper: red cell (h {h} um) released at y = {y0_um} um, u_mean = {u_mean:.3f} mm/s "
          f"(v_RBC ~ {v_rbc}), chunks of {chunk_ms} ms, strain cap {cfl}")
    print("  t ms  steps  v_RBC mm/s  v_RBC/u_mean    y um    z um   L um   W um   H um  dimple um  "
          "omega_tt 1/s  area change  time s")
    t0, t_ms, steps, a0 = time.perf_counter(), 0.0, 0, None
    r = None
    while t_ms < max_ms - 1e-9:
        x_before = np.asarray(scene.cells[0].shape.vertices)
        r = bim.settle(scene, duration_s=chunk_ms * 1e-3, flow_cfl=cfl)
        hh = r.history
        a0 = hh.area_um2.iloc[0] if a0 is None else a0
        t_ms += chunk_ms
        steps += r.info["steps"]
        m = shape_metrics(r.shapes[0])
        w = tank_treading_rate(x_before, r.cells[0].shape.vertices, chunk_ms * 1e-3)
        vx = hh.vx_mm_s.iloc[-1]
        print(f"{t_ms:6.1f} {steps:6d} {vx:11.4f} {vx / u_mean:13.4f} {hh.y_um.iloc[-1]:+7.3f} {hh.z_um.iloc[-1]:+7.3f} "
              f"{m[0]:6.2f} {m[1]:6.2f} {m[2]:6.2f} {m[3]:10.2f} {w:13.0f} {hh.area_um2.iloc[-1] / a0 - 1:+12.2%} "
              f"{time.perf_counter() - t0:7.0f}   {'' if r else r.reason}", flush=True)
        if not r:
            break
        scene = bim.Scene(r.cells, channel=scene.channel, mean_velocity_mm_s=u_mean)
    return r


def load_settled(path):
    """The settled cell saved by ``--settle --save path`` (shape in the cell frame,
    stress-free state kept)."""
    z = np.load(path)
    t = z["triangles"]
    return bim.Cell(bim.Shape(z["vertices"], t, name="settled"), membrane=bim.Membrane(**MEMBRANE_KW),
                    reference_shape=bim.Shape(z["reference"], t, name="reference"))


def _pair_cells(cell, d):
    """Two copies of ``cell`` on the duct axis with interior gap d (as pair_scene)."""
    rear, front = cell.shape.axis_extent()
    half = 0.5 * (d + front - rear)
    shift = -0.5 * (front + rear)
    c0 = cell.shape.centroid()
    return [cell.at(c0 + (-half + shift, 0, 0)), cell.at(c0 + (half + shift, 0, 0))]


def _period(sol, d, n_seeds=9):
    """Median trapped-orbit period (s) and count: the set-up of bench_bim.fig4
    (trapped_orbit_period), with the positions taken relative to the pair's actual
    gap centre (orbit_table).  (The Fig. 4 table of docs/bim.md was measured with
    trapped_orbit_period itself, centre at x = 0, 2.8 um from the actual one.)"""
    y, span, T = orbit_table(sol, d, n_seeds)
    return (float(np.median(T)) if len(T) else np.nan), len(T)


def pair(path, gaps=(10.0, 20.0), relax_ms=1.0, u_mean=U_MEAN):
    """A pair of copies of the settled cell (``--settle --save``; a path or a Cell) at
    each gap, settled together for ``relax_ms`` and frozen: T(d) and v_t / v_RBC
    (fit_period_law, a = 3 um), beside the same shapes frozen rigid (bim.solve) in the
    same run."""
    from ptv.analysis import fit_period_law

    cell = load_settled(path) if isinstance(path, str) else path
    duct = bim.Channel.rectangular(*DUCT)
    print(f"## 4. settled croissant pair, u_mean = {u_mean:.3f} mm/s, joint relaxation {relax_ms} ms")
    print("   d um  model     v_RBC mm/s   T ms  trapped   time s")
    res = {"elastic": [], "rigid": []}
    for d in gaps:
        t0 = time.perf_counter()
        r = bim.settle(bim.Scene(_pair_cells(cell, d), channel=duct, mean_velocity_mm_s=u_mean),
                       duration_s=relax_ms * 1e-3)
        if not r:
            print(f"{d:7.1f}  elastic   settle failed: {r.reason}")
            continue
        sol = r.solution
        T, n = _period(sol, d)
        v = float(sol.cell_velocity_mm_s[:, 0].mean())
        res["elastic"].append((d, v, T))
        print(f"{d:7.1f}  elastic  {v:11.4f} {T * 1e3:7.2f} {n:5d}/9 {time.perf_counter() - t0:9.1f}", flush=True)
        t0 = time.perf_counter()
        rigid = [bim.Cell(c.shape, position_um=c.position_um) for c in r.cells]
        sol = bim.solve(bim.Scene(rigid, channel=duct, mean_velocity_mm_s=u_mean))
        T, n = _period(sol, d)
        v = float(sol.cell_velocity_mm_s[:, 0].mean())
        res["rigid"].append((d, v, T))
        print(f"{d:7.1f}  rigid    {v:11.4f} {T * 1e3:7.2f} {n:5d}/9 {time.perf_counter() - t0:9.1f}", flush=True)
    print("model     v_t mm/s  v_t/v_RBC")
    for k, rows in list(res.items()):
        if len(rows) < 2:
            continue
        d, v, T = (np.array(x) for x in zip(*rows))
        fit = fit_period_law(d, T, a_um=3.0)
        vt = fit.v_t_mm_s if fit else np.nan
        res[k + "_ratio"] = vt / v.mean()
        print(f"{k:8s} {vt:9.3f} {vt / v.mean():10.3f}   {'' if fit else fit.reason}")
    return res


def load_pair(path, viscosity_ratio=1.0):
    """The two cells of a pair saved by ``pair_relax(..., save=...)`` and its joint time (ms)
    (default membrane at ``viscosity_ratio``)."""
    z = np.load(path)
    t = z["triangles"]
    cells = [bim.Cell(bim.Shape(z[f"vertices_{i}"], t, name="settled"), position_um=z["positions"][i],
                      membrane=bim.Membrane(**{**MEMBRANE_KW, "viscosity_ratio": viscosity_ratio}),
                      reference_shape=bim.Shape(z[f"reference_{i}"], t, name="reference"))
             for i in range(2)]
    return cells, float(z["t_ms"])


def pair_relax(path, gaps=(10.0, 20.0), chunks_ms=(5.0, 5.0, 5.0), u_mean=U_MEAN, flow_cfl=None, save=None,
               rigid=True, resume=None, viscosity_ratio=1.0):
    """Lever: longer joint settling.  Pairs of copies of the settled cell at ``gaps``
    settled together in chunks (each continuing from the last; the wall window follows
    the cells), and after each chunk T(d) and v_t / v_RBC of the elastic pairs and of
    the same shapes frozen rigid, printed as soon as every gap has reached the chunk.
    ``flow_cfl``: the settle's strain cap per step (default 0.05); a steadily
    translating shape is a fixed point of the ROS2 step for any step (k1 = U, k2 = -U:
    rigid motions are in W's null space), so a larger cap changes the path to the
    steady pair, not the pair.  ``save``: after each chunk the pairs' cells go to
    ``{save}_d{gap}.npz`` (vertices_0/1, reference_0/1, triangles, positions).
    ``rigid=False``: the elastic pairs only (the tracers of the frozen pairs cost as much
    as the elastic ones'; at 252 vertices they, not the settle, set the time).
    ``resume``: a ``save`` prefix to continue from (its pairs and joint time; ``path``
    is then not read; travel and area change are counted from the resumed state).
    ``viscosity_ratio``: the pairs' membranes get this inner / outer viscosity ratio (the
    saved cell's shape and stress-free state kept; default membrane otherwise)."""
    from ptv.analysis import fit_period_law

    cell = None if resume else load_settled(path) if isinstance(path, str) else path
    duct = bim.Channel.rectangular(*DUCT)
    print(f"## pair, longer joint settling: u_mean = {u_mean:.3f} mm/s, chunks {chunks_ms} ms, gaps {gaps} um, "
          f"viscosity ratio {viscosity_ratio:g}")
    print("  t ms  model     " + "  ".join(f"T({g:g}) ms" for g in gaps) + "  v_RBC mm/s  v_t/v_RBC  x travelled um"
          "  area change  time s   (largest orbit; d between outlines; d on the axis um)")
    t_ms = 0.0
    if resume:
        loaded = {d: load_pair(f"{resume}_d{d:g}.npz", viscosity_ratio) for d in gaps}
        cells = {d: c for d, (c, _) in loaded.items()}
        t_ms = loaded[gaps[0]][1]
    else:
        mem = bim.Membrane(**{**MEMBRANE_KW, "viscosity_ratio": viscosity_ratio})
        cells = {d: [bim.Cell(c.shape, position_um=c.position_um, membrane=mem, reference_shape=c.reference_shape)
                     for c in _pair_cells(cell, d)] for d in gaps}
    a0 = {d: sum(c.shape.area() for c in cells[d]) for d in gaps}
    x0 = {d: np.mean([c.shape.centroid()[0] + c.position_um[0] for c in cells[d]]) for d in gaps}
    t0, out = time.perf_counter(), []
    for ch in chunks_ms:
        t_ms += ch
        rows = {"elastic": [], "rigid": []} if rigid else {"elastic": []}
        info = []
        for d in gaps:
            r = bim.settle(bim.Scene(cells[d], channel=duct, mean_velocity_mm_s=u_mean), duration_s=ch * 1e-3,
                           flow_cfl=flow_cfl)
            if not r:
                print(f"{t_ms:6.1f}  d = {d:g}: settle stopped: {r.reason}", flush=True)
                return out
            cells[d] = r.cells
            if save:
                np.savez(f"{save}_d{d:g}.npz", triangles=r.cells[0].shape.triangles, t_ms=t_ms,
                         positions=np.array([c.position_um for c in r.cells]),
                         **{f"vertices_{i}": c.shape.vertices for i, c in enumerate(r.cells)},
                         **{f"reference_{i}": c.reference_shape.vertices for i, c in enumerate(r.cells)})
            gap = pair_gaps(r.cells)
            sols = {"elastic": r.solution}
            if rigid:
                frozen = [bim.Cell(c.shape, position_um=c.position_um) for c in r.cells]
                sols["rigid"] = bim.solve(bim.Scene(frozen, channel=duct, mean_velocity_mm_s=u_mean))
            for k, sol in sols.items():
                _, span, T = orbit_table(sol, d)
                rows[k].append((float(np.median(T)) if len(T) else np.nan,
                                float(T[np.argmax(span)]) if len(T) else np.nan,
                                float(sol.cell_velocity_mm_s[:, 0].mean()), gap))
            x = np.mean([c.shape.centroid()[0] + c.position_um[0] for c in r.cells]) - x0[d]
            info.append((x, sum(c.shape.area() for c in r.cells) / a0[d] - 1))
        for k, rr in rows.items():
            Tm, Tl, v, g = (np.array(a) for a in zip(*rr))
            v = float(v.mean())
            # d: the on-axis gap each pair actually has after the chunk (DESIGN's d_RBC;
            # it drifts by < 0.1 um over 50 ms, measured); beside it the two readings of
            # the paper's definition that it does not fix: T of the largest orbit (its
            # "largest ellipse") and d between the outlines (as a projected image shows
            # the gap).  Printed, not adopted.
            r3 = []
            for T, dd in ((Tm, g[:, 0]), (Tl, g[:, 0]), (Tm, g[:, 1])):
                fit = fit_period_law(dd, T, a_um=3.0)
                r3.append(fit.v_t_mm_s / v if fit else np.nan)
            out.append((t_ms, k, r3[0]))
            Ts = "  ".join(f"{x * 1e3:9.2f}" for x in Tm)
            print(f"{t_ms:6.1f}  {k:8s}  {Ts}  {v:10.4f}  {r3[0]:9.3f}  {max(i[0] for i in info):14.1f}  "
                  f"{max(abs(i[1]) for i in info):+11.2%}  {time.perf_counter() - t0:6.0f}   ({r3[1]:.3f}; {r3[2]:.3f}; "
                  + " ".join(f"{x:.2f}" for x in g[:, 0]) + ")", flush=True)
    return out


def _rigid_fit(x, u, w):
    """The rigid motion U + Omega x (x - c) nearest ``u`` (weights ``w``, the vertex
    areas; c the weighted mean of x): U, Omega, and the residual u - rigid."""
    c = (w[:, None] * x).sum(0) / w.sum()
    r = x - c
    # u_i ~ U + Omega x r_i = U - [r_i]_x Omega; weighted least squares in (U, Omega).
    A = np.zeros((len(x), 3, 6))
    A[:, :, :3] = np.eye(3)
    A[:, 0, 4], A[:, 0, 5] = r[:, 2], -r[:, 1]
    A[:, 1, 3], A[:, 1, 5] = -r[:, 2], r[:, 0]
    A[:, 2, 3], A[:, 2, 4] = r[:, 1], -r[:, 0]
    sw = np.sqrt(w)[:, None, None]
    sol = np.linalg.lstsq((sw * A).reshape(-1, 6), (sw[:, :, 0] * u).ravel(), rcond=None)[0]
    return sol[:3], sol[3:], u - np.einsum("nij,j->ni", A, sol)


def _centroid_velocities(flow, xs):
    """The elastic solve's velocity at the triangle centroids (viscosity ratio 1), before
    ``ElasticFlow.solve`` spreads it to the vertices (an area average, which would hide
    a triangle-scale pattern): the same three parts, membranes, wall, background."""
    import scipy.linalg

    from ptv.bim import _kernels as K
    from ptv.bim._solver import _Mesh

    _, q = flow.densities(xs)
    qm = np.ascontiguousarray(np.concatenate(q))
    V = np.ascontiguousarray(np.concatenate(xs))
    offs = np.cumsum([0] + [len(x) for x in xs])
    T = np.ascontiguousarray(np.concatenate([t + o for t, o in zip(flow.tris, offs[:-1])]))
    cen = np.ascontiguousarray(V[T].mean(1))
    ut = np.zeros_like(cen)
    E.membrane_apply(cen, np.full(len(cen), -1, np.int64), np.arange(len(T), dtype=np.int64), V, T, qm, ut)
    wall = flow.wall0.copy()
    wall[:, :, 0] += flow.shift(xs)
    wm = _Mesh([], wall)
    Xw = np.ascontiguousarray(wm.cen)
    uw = np.zeros_like(Xw)
    none = np.full(len(Xw), -1, np.int64)
    E.membrane_apply(Xw, none, none, V, T, qm, uw)
    c = 1.0 / (8 * np.pi * flow.mu)
    qw = scipy.linalg.lu_solve(flow.lu, -(c * uw).ravel(), check_finite=False).reshape(-1, 3)
    uc = np.empty_like(cen)
    K.apply(cen, np.full(len(cen), -1, np.int64), *wm.args(), np.ascontiguousarray(qw), uc)
    u = flow.scene.background(cen) + c * (ut + uc)
    nt = [len(t) for t in flow.tris]
    o = np.cumsum([0] + nt)
    return [cen[a:b] for a, b in zip(o[:-1], o[1:])], [u[a:b] for a, b in zip(o[:-1], o[1:])]


def membrane_motion(paths, viscosity_ratio=1.0, u_mean=U_MEAN, flow_cfl=None, relax_ms=0.0):
    """Lever: the membrane's motion in the elastic field.  For each pair saved by
    ``--pair-relax --save`` (its cells at ``viscosity_ratio``): the vertex velocities of
    the elastic solve (``ElasticFlow``, as ``settle``'s last solve), less each cell's
    nearest rigid motion: the rms normal and tangential residual (mm/s, and of v_RBC),
    over the whole cell and over its face towards the gap; then the pocket's flow in
    the cells' frame (the mid-plane z = 0 between the outlines, y 0-5 um) of the elastic
    solution against the same shapes frozen rigid (``bim.solve``): rms of the
    difference over rms of the frozen flow.  ``relax_ms`` > 0: first settle the pair
    that long at ``flow_cfl`` (the step's fixed point vs the ODE's: a smaller step)."""
    from ptv.bim._settle import _centroid_velocity

    duct = bim.Channel.rectangular(*DUCT)
    print(f"## membrane motion in the elastic field: u_mean = {u_mean:.3f} mm/s, viscosity ratio "
          f"{viscosity_ratio:g}" + (f", after {relax_ms} ms more at cap {flow_cfl}" if relax_ms else ""))
    print("pair                    cell  v_RBC mm/s  spin 1/s  rms normal  rms tangential (of v_RBC)  "
          "gap face: normal  tangential   max |res| mm/s")
    out = {}
    for path in paths:
        t0 = time.perf_counter()
        cells, t_ms = load_pair(path, viscosity_ratio)
        if relax_ms:
            r = bim.settle(bim.Scene(cells, channel=duct, mean_velocity_mm_s=u_mean), duration_s=relax_ms * 1e-3,
                           flow_cfl=flow_cfl)
            print(f"   relaxed {relax_ms} ms: {r.info['steps']} steps of {r.info['time_step_s'] * 1e6:.2f} us, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
            cells = r.cells
        scene = bim.Scene(cells, channel=duct, mean_velocity_mm_s=u_mean)
        mechs = [E.make_mechanics(c.shape, c.reference_shape, c.membrane) for c in cells]
        xs = [np.asarray(c.shape.vertices) + c.position_um for c in cells]
        tris = [np.asarray(c.shape.triangles) for c in cells]
        h_cell = min(float(np.linalg.norm(x[t] - np.roll(x[t], -1, axis=1), axis=-1).mean())
                     for x, t in zip(xs, tris))
        allv = np.concatenate(xs)
        wall = duct.wall_nodes(allv[:, 0].min(), allv[:, 0].max(), 1.5 * h_cell, 2e-3)
        flow = E.ElasticFlow(scene, mechs, wall, float(np.mean([x.mean(0)[0] for x in xs])))
        us = flow.solve(xs)[0]
        if all(lam == 1.0 for lam in flow.lams):
            for i, (cx, cu, t) in enumerate(zip(*_centroid_velocities(flow, xs), tris)):
                P = xs[i][t]
                At = 0.5 * np.linalg.norm(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]), axis=1)
                nt = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]) / (2 * At[:, None])
                _, _, rc = _rigid_fit(cx, cu, At)
                rcn = np.einsum("nd,nd->n", rc, nt)
                rct = np.linalg.norm(rc - rcn[:, None] * nt, axis=1)
                v0 = _centroid_velocity(xs[i], t, us[i])[0]
                print(f"   cell {i} at the triangle centroids (before the spread to the vertices): rms normal "
                      f"{np.sqrt((At * rcn ** 2).sum() / At.sum()):.5f}, tangential "
                      f"{np.sqrt((At * rct ** 2).sum() / At.sum()):.5f} mm/s "
                      f"({np.sqrt((At * rct ** 2).sum() / At.sum()) / v0:.2%} of v_RBC)", flush=True)
        gap_lo, gap_hi = xs[0][:, 0].max(), xs[1][:, 0].min()
        res_cells = []
        for i, (x, t, u) in enumerate(zip(xs, tris, us)):
            n, Ai = E.vertex_normals(x, t)
            U = _centroid_velocity(x, t, u)
            U0, Om, res = _rigid_fit(x, u, Ai)
            rn = np.einsum("nd,nd->n", res, n)
            rt = res - rn[:, None] * n
            c = E.second_moment(x, t)[0]
            face = x[:, 0] > c[0] if i == 0 else x[:, 0] < c[0]

            def rms(a, m=slice(None), w=Ai):
                a = a if a.ndim == 1 else np.linalg.norm(a, axis=1)
                return float(np.sqrt((w[m] * a[m] ** 2).sum() / w[m].sum()))
            res_cells.append(rms(rt, face))
            print(f"{os.path.basename(path):22s} {i:5d} {U[0]:11.4f} {np.linalg.norm(Om) * 1e3:9.2f} "
                  f"{rms(rn):11.5f} {rms(rt):11.5f} ({rms(rt) / U[0]:.2%})   {rms(rn, face):15.5f} "
                  f"{rms(rt, face):11.5f} ({rms(rt, face) / U[0]:.2%})  {np.abs(res).max():9.4f}", flush=True)
        # The pocket's flow, cells' frame, elastic vs frozen.
        r = bim.settle(scene, duration_s=1e-9, flow_cfl=flow_cfl)
        frozen = bim.solve(bim.Scene([bim.Cell(c.shape, position_um=c.position_um) for c in cells], channel=duct,
                                     mean_velocity_mm_s=u_mean))
        gx, gy = np.meshgrid(np.linspace(gap_lo + 0.3, gap_hi - 0.3, 15), np.linspace(0.0, 5.0, 11))
        pts = np.column_stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)])
        ue = r.solution.velocity(pts) - [r.solution.cell_velocity_mm_s[:, 0].mean(), 0, 0]
        uf = frozen.velocity(pts) - [frozen.cell_velocity_mm_s[:, 0].mean(), 0, 0]
        ok = np.all(np.isfinite(ue), 1) & np.all(np.isfinite(uf), 1)
        diff = np.sqrt((np.linalg.norm(ue[ok] - uf[ok], axis=1) ** 2).mean())
        ref = np.sqrt((np.linalg.norm(uf[ok], axis=1) ** 2).mean())
        # The swirl: the flow back along the axis (y < 1.5 um) in the cells' frame.
        ax = ok & (pts[:, 1] < 1.5)
        print(f"   pocket (mid-plane, {ok.sum()} points): rms |u_el - u_frozen| {diff:.4f} mm/s = {diff / ref:.2%} of "
              f"the frozen pocket flow's rms {ref:.4f}; on the axis u_x elastic {ue[ax, 0].mean():+.4f}, frozen "
              f"{uf[ax, 0].mean():+.4f} mm/s; v_RBC elastic {r.solution.cell_velocity_mm_s[:, 0].mean():.4f}, frozen "
              f"{frozen.cell_velocity_mm_s[:, 0].mean():.4f}; {time.perf_counter() - t0:.0f} s", flush=True)
        out[path] = (res_cells, diff / ref)
    return out


def _triangle_neighbours(t, n):
    """Pairs of triangles sharing an edge (e, 2)."""
    e = np.sort(np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]]), axis=1)
    o = np.argsort(e[:, 0] * n + e[:, 1], kind="stable")
    return np.tile(np.arange(len(t)), 3)[o].reshape(-1, 2)


def fold_measures(cell):
    """Mesh-scale fold measures of a settled cell (docs/bim.md, "Mesh-scale folds: the
    cause"): bending energy (pN um), mean curvature min / max (1/um), the largest and
    rms jump of H across an edge (1/um), the triangles' area dilatation J: its rms
    deviation and the rms difference across an edge / sqrt(2) over that rms (~1: a
    triangle-scale checkerboard, white noise; << 1: a smooth field), the most
    compressive principal tension (pN/um, Skalak; with ``area_law="vertex"`` the
    isotropic part is the rings' dE/dA of each triangle) and the fraction of triangles
    with a compressive one, and the lowest eigenvalue (pN/um) of the membrane's Hessian
    (elastic + bending, central differences of the exact forces) restricted to normal
    displacements of the vertices: negative = a mesh-scale buckling mode is growing.
    Last, the same two measures of the vertex rings' dilatation J_i (ring area over
    its stress-free area: what ``area_law="vertex"`` penalises), the checker over the
    mesh edges."""
    x = np.asarray(cell.shape.vertices, float)
    t = np.asarray(cell.shape.triangles)
    m = E.make_mechanics(cell.shape, cell.reference_shape, cell.membrane)
    H = m.mean_curvature(x)
    ed = m.edges[:, :2]
    jump = np.abs(H[ed[:, 0]] - H[ed[:, 1]])
    _, Cg, detC, _, _ = m._strain(x)
    J = np.sqrt(detC)
    pr = _triangle_neighbours(t, len(x))
    checker = np.sqrt(((J[pr[:, 0]] - J[pr[:, 1]]) ** 2).mean() / 2) / J.std() if J.std() > 1e-12 else np.nan
    l2 = np.linalg.eigvalsh(Cg)[:, 0]
    if m.area_law == "vertex":     # the isotropic tension of the ring law: dE/dA_t over the three rings
        Jr = m._ring_areas(x) / m.A0_ring
        Tmin = m.G / J * l2 * (l2 - 1) + (m.C * m.G / 3.0 * (Jr ** 2 - 1.0) * Jr)[t].sum(1)
    else:
        Tmin = m.G / J * (l2 * (l2 - 1) + m.C * J ** 2 * (J ** 2 - 1))
    n = len(x)
    nv, _ = E.vertex_normals(x, t)
    eps = 1e-6
    Hn = np.zeros((n, n))
    for i in range(n):
        d = np.zeros_like(x)
        d[i] = eps * nv[i]
        Hn[:, i] = -np.einsum("nd,nd->n", m.forces(x + d) - m.forces(x - d), nv) / (2 * eps)
    lowest = float(np.linalg.eigvalsh(0.5 * (Hn + Hn.T))[0])
    Jr = m._ring_areas(x) / m.A0_ring
    ring_checker = (np.sqrt(((Jr[ed[:, 0]] - Jr[ed[:, 1]]) ** 2).mean() / 2) / Jr.std() if Jr.std() > 1e-12
                    else np.nan)
    return (m.bending_energy(x), H.min(), H.max(), jump.max(), float(np.sqrt((jump ** 2).mean())), J.std(), checker,
            Tmin.min(), float((Tmin < 0).mean()), lowest, Jr.std(), ring_checker)


def folds(paths):
    """``fold_measures`` of saved cells (``--settle --save``) or pairs (``--pair-relax
    --save``: both cells), with the membrane of ``--area-law``."""
    print("## mesh-scale folds of saved cells (fold_measures)")
    print("cell                         bendE pN um   H min/max 1/um  H jump max/rms   J-1 rms  checker  "
          "T min pN/um  compressive  lowest normal mode pN/um  ring J-1 rms  ring checker")
    for p in paths:
        z = np.load(p)
        cells = [load_settled(p)] if "reference" in z else load_pair(p)[0]
        for i, c in enumerate(cells):
            b, h0, h1, jm, jr, js, ch, tm, fc, lo, rs, rc = fold_measures(c)
            name = os.path.basename(p) + ("" if len(cells) == 1 else f"[{i}]")
            print(f"{name:28s} {b:11.1f}   {h0:+6.2f}/{h1:+5.2f}   {jm:6.2f}/{jr:5.2f}   {js:8.4f} {ch:8.2f}  "
                  f"{tm:11.1f}  {fc:11.0%}  {lo:+10.2f}  {rs:12.4f} {rc:13.2f}", flush=True)


def pair_gaps(cells):
    """Interior gap of a pair (trailing cell first), um: on the axis (DESIGN's d_RBC,
    the leading cell's rear dimple included) and between the outlines (the leading
    cell's rearmost vertex less the trailing cell's frontmost: the gap a projected
    image shows)."""
    trail, lead = (c.shape.translated(c.position_um) for c in cells)
    return (lead.axis_extent()[0] - trail.axis_extent()[1],
            float(lead.vertices[:, 0].min() - trail.vertices[:, 0].max()))


def orbit_table(sol, d, n_seeds=9):
    """Every trapped orbit of the pair at gap ``d``: seed y (um), x-extent (um) and
    period (s), from the set-up of bench_bim.trapped_orbit_period."""
    from ptv.analysis import orbit_periods, trapped_tracers

    u0 = sol.cell_velocity_mm_s[0, 0]
    c_um = np.pi * (3 * (3.0 + d / 2) - np.sqrt((3 * 3.0 + d / 2) * (3.0 + 3 * d / 2)))
    trail, lead = (c.shape.translated(c.position_um) for c in sol.scene.cells)
    x_seed = 0.5 * (trail.axis_extent(2.5)[1] + lead.axis_extent(2.5)[0])
    seeds = np.column_stack([np.full(n_seeds, x_seed), np.linspace(0.5, 4.5, n_seeds), np.zeros(n_seeds)])
    tr = sol.trace(seeds, 3 * c_um / (0.12 * u0 * 1e3), zero_out_of_plane="z", n_samples=600)
    # Positions relative to the gap centre on the axis (the cells of a settled pair
    # have travelled: bench_bim.trapped_orbit_period assumes the centre at x = 0).
    tr["x_um"] -= 0.5 * (trail.axis_extent()[1] + lead.axis_extent()[0])
    trapped = trapped_tracers(tr, half_gap_um=d / 2 + 1.5, id="seed")
    per = orbit_periods(tr, id="seed").merge(trapped[["particle", "trapped"]], on="particle")
    span = tr.groupby("seed").x_um.agg(np.ptp).to_numpy()
    ok = (per.success & per.trapped).to_numpy()
    idx = per.particle.to_numpy()[ok].astype(int)
    return seeds[idx, 1], span[idx], per.period_s.to_numpy()[ok]


def scaled_cell(cell, s):
    """The cell scaled by ``s`` about its centroid (shape and stress-free state): the
    cell-size lever (volume x s^3, area x s^2)."""
    def sc(shape):
        c = shape.centroid()
        return bim.Shape(c + s * (np.asarray(shape.vertices) - c), shape.triangles, name=shape.name)
    return bim.Cell(sc(cell.shape), membrane=cell.membrane, reference_shape=sc(cell.reference_shape))


def levers(gaps=(10.0, 20.0), u_mean=U_MEAN, cells=None, parametric=True):
    """What moves v_t / v_RBC at v_RBC ~ 2.83 mm/s: each saved settled cell (``cells``:
    label -> npz, or npz@s for the cell scaled by s, :func:`scaled_cell`) and the
    parametric croissant (``parametric``), as frozen rigid pairs (bim.solve) at
    ``gaps``; T from the median trapped orbit and from the largest one (the paper's
    "largest ellipse"), the median fitted with d less the rear dimple (d between the
    outlines, as a projected image shows it, instead of DESIGN's on-axis gap), and the
    cells' speed v_RBC / u_mean, in the same run."""
    from ptv.analysis import fit_period_law

    duct = bim.Channel.rectangular(*DUCT)
    shapes = {"parametric croissant (0.8 um)": bim.Cell(bim.croissant())} if parametric else {}
    for k, path in (cells or {}).items():
        path, _, s = path.partition("@")
        shapes[k] = scaled_cell(load_settled(path), float(s)) if s else load_settled(path)
    print(f"## what moves v_t / v_RBC: frozen rigid pairs at d = {gaps} um, u_mean = {u_mean:.3f} mm/s")
    print("shape                                 v_RBC/u_mean  " + " ".join(f"T({g:g}) med/max ms" for g in gaps)
          + "  ratio (median)  ratio (largest orbit)  ratio, d - dimple (um)  time s")
    for k, cell in shapes.items():
        t0 = time.perf_counter()
        Tm, Tl, vs = [], [], []
        for d in gaps:
            cs = [bim.Cell(c.shape, position_um=c.position_um) for c in _pair_cells(cell, d)]
            sol = bim.solve(bim.Scene(cs, channel=duct, mean_velocity_mm_s=u_mean))
            y, span, T = orbit_table(sol, d)
            vs.append(float(sol.cell_velocity_mm_s[:, 0].mean()))
            Tm.append(np.median(T) if len(T) else np.nan)
            Tl.append(T[np.argmax(span)] if len(T) else np.nan)
        v = np.mean(vs)
        dimple = shape_metrics(cell.shape)[3]
        r = []
        for T, dd in ((Tm, 0.0), (Tl, 0.0), (Tm, dimple)):
            fit = fit_period_law(np.array(gaps) - dd, np.array(T), a_um=3.0)
            r.append(fit.v_t_mm_s / v if fit else np.nan)
        Ts = "  ".join(f"{a * 1e3:7.2f}/{b * 1e3:7.2f}" for a, b in zip(Tm, Tl))
        print(f"{k:38s} {v / u_mean:12.4f}  {Ts}   {r[0]:13.3f}  {r[1]:20.3f}  {r[2]:14.3f} ({dimple:4.2f})"
              f"  {time.perf_counter() - t0:7.0f}", flush=True)


def periodic(h=1.0, box_um=42.0, gaps=(10.0, 20.0), u_mean=U_MEAN):
    """Lever: the paper's periodic 42 um box against our open window, on frozen rigid
    pairs of the parametric croissant: the pair alone, and with its nearest periodic
    images (the trailing cell's copy box_um ahead of it, the leading one's box_um
    behind), in the same run; T from the median trapped orbit (orbit_table's set-up)."""
    from ptv.analysis import fit_period_law

    duct = bim.Channel.rectangular(*DUCT)
    cell = bim.Cell(bim.croissant(element_size_um=h))
    print(f"## periodic images vs open window: rigid parametric croissant pairs (h {h} um), "
          f"u_mean {u_mean:.3f}, box {box_um} um")
    print("layout      d um  v_RBC mm/s   T ms  trapped  unknowns  time s")
    res = {}
    for layout in ("open", "images"):
        rows = []
        for d in gaps:
            t0 = time.perf_counter()
            pair = _pair_cells(cell, d)
            cs = [bim.Cell(c.shape, position_um=c.position_um) for c in pair]
            if layout == "images":
                cs += [bim.Cell(pair[0].shape, position_um=pair[0].position_um + (box_um, 0, 0)),
                       bim.Cell(pair[1].shape, position_um=pair[1].position_um - (box_um, 0, 0))]
            sol = bim.solve(bim.Scene(cs, channel=duct, mean_velocity_mm_s=u_mean))
            sol2 = sol if layout == "open" else _first_two(sol)
            _, _, T = orbit_table(sol2, d)
            Tm = float(np.median(T)) if len(T) else np.nan
            v = float(sol.cell_velocity_mm_s[:2, 0].mean())
            rows.append((d, v, Tm))
            print(f"{layout:9s} {d:6.1f} {v:11.4f} {Tm * 1e3:7.2f} {len(T):5d}/9 {sol.info.get('unknowns', 0):9d} "
                  f"{time.perf_counter() - t0:7.0f}", flush=True)
        d, v, T = (np.array(x) for x in zip(*rows))
        fit = fit_period_law(d, T, a_um=3.0)
        res[layout] = fit.v_t_mm_s / v.mean() if fit else np.nan
        print(f"{layout}: v_t/v_RBC = {res[layout]:.3f}", flush=True)
    print(f"images / open - 1 = {res['images'] / res['open'] - 1:+.1%}")


def _first_two(sol):
    """A view of ``sol`` whose scene lists only its first two cells (the pair), for
    orbit_table (its field is still the whole solution's)."""
    import copy

    view = copy.copy(sol)
    view.scene = copy.copy(sol.scene)
    view.scene.cells = list(sol.scene.cells[:2])
    return view


#: The paper's simulated v_t / v_RBC at its three speeds (supplement: v_t = 0.283,
#: 0.556, 0.976 mm/s at v_RBC = 2.2, 4.7, 8.6 mm/s).
PAPER_SIM = {2.2: 0.283 / 2.2, 4.7: 0.556 / 4.7, 8.6: 0.976 / 8.6}


def fig4(speeds=(2.2, 4.7, 8.6), h=1.2, gaps=(10.0, 15.0, 20.0), travel_um=45.0, beta=1.60, save=None):
    """The paper's Fig. 4 from elastic cells: at each speed one red cell settled in the
    duct (u_mean = v_RBC / beta, ``travel_um`` of travel at most, chunks of 5.7 um),
    copied into pairs at ``gaps``, settled together for 2.8 um of travel and frozen
    (``pair``); v_t / v_RBC beside the paper's simulated value."""
    out = []
    for v in speeds:
        t0 = time.perf_counter()
        u = v / beta
        path = f"{save}_{v:g}.npz" if save else None
        if path and os.path.exists(path):       # settled before: reuse (its time not counted)
            cell = load_settled(path)
            v_cell = float(np.load(path)["history"][-1, 5])
            print(f"v_RBC {v}: settled cell from {path}")
        else:
            r = settle_one(h=h, chunk_ms=5.66 / v, max_ms=travel_um / v, u_mean=u)
            if not r:
                print(f"v_RBC {v}: settle failed: {r.reason}")
                continue
            cell = r.cells[0]
            if path:
                np.savez(path, vertices=cell.shape.vertices, triangles=cell.shape.triangles,
                         reference=cell.reference_shape.vertices, history=r.history.to_numpy())
            v_cell = float(r.solution.cell_velocity_mm_s[0, 0])
        L, W, H, dimple = shape_metrics(cell.shape)
        res = pair(cell, gaps, relax_ms=2.83 / v, u_mean=u)
        out.append((v, v_cell, L, W, H, dimple, res, time.perf_counter() - t0))
    print(f"## Fig. 4 from settled elastic croissant pairs, h = {h} um, gaps {gaps} um")
    print("v_RBC  cell v/u_mean  L/W/H/dimple um       " + " ".join(f"T({g:g}) ms" for g in gaps)
          + "  v_t/v_RBC elastic  rigid  paper sim.  vs paper  time s")
    for v, vc, L, W, H, dm, res, dt in out:
        Ts = " ".join(f"{x[2] * 1e3:9.2f}" for x in res["elastic"])
        re, rr = res.get("elastic_ratio", np.nan), res.get("rigid_ratio", np.nan)
        print(f"{v:5.1f} {vc / (v / beta):13.4f}  {L:4.2f}/{W:4.2f}/{H:4.2f}/{dm:4.2f}  {Ts} {re:17.3f} {rr:6.3f} "
              f"{PAPER_SIM[v]:10.3f} {re / PAPER_SIM[v] - 1:+9.1%} {dt:7.0f}", flush=True)
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--shear", action="store_true")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--shear-nh", action="store_true", help="neo-Hookean capsule vs the published curves")
    ap.add_argument("--shear-nh-conv", action="store_true", help="neo-Hookean capsule: mesh / time-step convergence")
    ap.add_argument("--shear-bending", action="store_true", help="capsule with bending vs Pozrikidis 2001")
    ap.add_argument("--settle", action="store_true")
    ap.add_argument("--ratio", action="store_true", help="viscosity ratio 1 vs 5: capsule in shear, cost per step")
    ap.add_argument("--area", action="store_true", help="area change of a red cell vs K_a at 8.6 and 4.7 mm/s")
    ap.add_argument("--periodic", action="store_true", help="lever: periodic images vs the open window")
    ap.add_argument("--levers", nargs="*", metavar="LABEL=NPZ", default=None,
                    help="frozen rigid pairs of saved cells (NPZ@s: scaled by s): what moves v_t / v_RBC")
    ap.add_argument("--no-parametric", action="store_true", help="--levers without the parametric croissant")
    ap.add_argument("--slipper", action="store_true", help="a cell released off the axis at 6.50 mm/s")
    ap.add_argument("--fig4", action="store_true", help="three speeds: settled pairs, v_t / v_RBC")
    ap.add_argument("--speeds", type=float, nargs="+", default=(2.2, 4.7, 8.6), help="--fig4: v_RBC (mm/s)")
    ap.add_argument("--pair", default=None, metavar="NPZ", help="settled cell saved by --settle --save")
    ap.add_argument("--pair-relax", default=None, metavar="NPZ",
                    help="lever: pairs of the saved cell settled together in chunks (--chunks-ms)")
    ap.add_argument("--chunks-ms", type=float, nargs="+", default=(5.0, 5.0, 5.0), help="--pair-relax chunks")
    ap.add_argument("--resume", default=None, metavar="PREFIX", help="--pair-relax: continue from saved pairs")
    ap.add_argument("--viscosity-ratio", type=float, default=1.0, help="the red cells' viscosity ratio (--settle, --pair-relax, --membrane-motion)")
    ap.add_argument("--area-law", default="triangle", choices=("triangle", "vertex"),
                    help="the membranes' area_law (--settle, --pair-relax, --slipper, --fig4, --folds, --shear)")
    ap.add_argument("--shear-modulus", type=float, default=None, metavar="UN_M",
                    help="the red cells' Membrane(shear_modulus_uN_m=...) (default 5; K_a stays 500 uN/m)")
    ap.add_argument("--folds", nargs="+", default=None, metavar="NPZ",
                    help="mesh-scale folds of saved cells or pairs: bending energy, area checkerboard, buckling")
    ap.add_argument("--membrane-motion", nargs="+", default=None, metavar="NPZ",
                    help="pairs saved by --pair-relax --save: the membrane's non-rigid motion, elastic vs frozen pocket")
    ap.add_argument("--relax-ms", type=float, default=0.0, help="--membrane-motion: settle the pair this long first")
    ap.add_argument("--elastic-only", action="store_true", help="--pair-relax: without the frozen rigid pairs")
    ap.add_argument("--flow-cfl", type=float, default=None,
                    help="--pair-relax / --settle: strain cap per step (0.05)")
    ap.add_argument("--u-mean", type=float, default=U_MEAN,
                    help="--settle / --pair-relax: mean flow (mm/s; v_RBC ~ 1.60-1.66 u_mean)")
    ap.add_argument("--chunk-ms", type=float, default=2.0, help="--settle: chunk length (ms)")
    ap.add_argument("--h", type=float, default=None, help="element size (um) of --speed / --settle")
    ap.add_argument("--save", default=None, help="--settle: save the settled cell (npz) here; --pair-relax: prefix")
    ap.add_argument("--max-ms", type=float, default=40.0, help="--settle: stop after this many ms")
    ap.add_argument("--start", default=None, metavar="NPZ", help="--settle: continue from a saved cell")
    ap.add_argument("--keep-going", action="store_true", help="--settle: do not stop when steady")
    a = ap.parse_args()
    MEMBRANE_KW["area_law"] = a.area_law
    if a.shear_modulus is not None:
        MEMBRANE_KW["shear_modulus_uN_m"] = a.shear_modulus
    if a.viscosity_ratio != 1.0:        # the red cells of --settle, --pair-relax, --membrane-motion
        MEMBRANE_KW["viscosity_ratio"] = a.viscosity_ratio
    if a.folds:
        folds(a.folds)
    if a.shear:
        shear()
    if a.shear_nh:
        shear_nh()
    if a.shear_nh_conv:
        shear_nh_convergence()
    if a.shear_bending:
        shear_bending()
    if a.ratio:
        ratio()
    if a.area:
        area()
    if a.periodic:
        periodic()
    if a.speed:
        speed(**({} if a.h is None else {"h": a.h}))
    if a.pair:
        pair(a.pair)
    if a.pair_relax:
        pair_relax(a.pair_relax, chunks_ms=a.chunks_ms, flow_cfl=a.flow_cfl, save=a.save, rigid=not a.elastic_only,
                   resume=a.resume, u_mean=a.u_mean, viscosity_ratio=a.viscosity_ratio)
    if a.membrane_motion:
        membrane_motion(a.membrane_motion, viscosity_ratio=a.viscosity_ratio, u_mean=a.u_mean, flow_cfl=a.flow_cfl,
                        relax_ms=a.relax_ms)
    if a.levers is not None:
        levers(cells=dict(x.rsplit("=", 1) for x in a.levers), parametric=not a.no_parametric)
    if a.slipper:
        slipper(max_ms=a.max_ms if a.max_ms != 40.0 else 20.0, cfl=a.flow_cfl or 0.2, **({} if a.h is None else {"h": a.h}))
    if a.fig4:
        fig4(speeds=a.speeds, save=a.save, **({} if a.h is None else {"h": a.h}))
    if a.settle:
        r = settle_one(max_ms=a.max_ms, start=a.start, keep_going=a.keep_going, cfl=a.flow_cfl, u_mean=a.u_mean,
                       chunk_ms=a.chunk_ms, **({} if a.h is None else {"h": a.h}))
        if a.save:
            c = r.cells[0]
            np.savez(a.save, vertices=c.shape.vertices, triangles=c.shape.triangles,
                     reference=c.reference_shape.vertices, history=r.history.to_numpy())
