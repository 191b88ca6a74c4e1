"""Elastic cells (ptv.bim.settle): accuracy and time, each beside a finer run.

    python benchmarks/bench_elastic.py            # both sections
    python benchmarks/bench_elastic.py --shear    # capsule in simple shear only
    python benchmarks/bench_elastic.py --duct     # red cell in the 12 x 10 um duct only

1. A spherical Skalak capsule (C = 1, no bending, viscosity ratio 1) in simple shear:
   Taylor deformation D at gamma t = 2 (steady to 1e-3 from gamma t ~ 1.5) on three
   meshes, against the small-deformation law D = 25/12 Ca (Barthes-Biesel & Rallison
   1981) and against the finest mesh.
2. A red cell (biconcave rest shape, default Membrane) released on the axis of the
   12 x 10 um duct, u_mean chosen so that it moves at about 2.83 mm/s, settled for
   ``--duration`` ms at two resolutions: its velocity, area and volume drift, time.
"""

import argparse
import time

import numpy as np

from ptv import bim
from ptv.bim import _elastic as E


def shear(Ca_list=(0.05,), sizes=(0.5, 0.35, 0.25), gamma_t=2.0):
    print("## 1. spherical Skalak capsule (C = 1) in simple shear, D at gamma t = %.1f" % gamma_t)
    print(" Ca  vertices  steps      D   D/(25/12 Ca)-1  vs finest   area drift   time s")
    for Ca in Ca_list:
        res = []
        for h in sizes:
            a, G, mu = 1.0, 1.0, 1.0
            gamma = Ca * G / (mu * a) * 1e3
            s = bim.sphere(a, element_size_um=h)
            mem = bim.Membrane(shear_modulus_uN_m=G, area_modulus_uN_m=3 * G, bending_modulus_J=0.0)
            scene = bim.Scene([bim.Cell(s, membrane=mem)], viscosity_mpa_s=mu, shear_rate_1_s=gamma)
            t0 = time.perf_counter()
            r = bim.settle(scene, duration_s=gamma_t / gamma)
            dt = time.perf_counter() - t0
            D = E.taylor_deformation(r.shapes[0].vertices, r.shapes[0].triangles) if r else np.nan
            h_ = r.history
            res.append((len(s.vertices), r.info["steps"], D, h_.area_um2.iloc[-1] / h_.area_um2.iloc[0] - 1, dt))
        Dref = res[-1][2]
        for nv, steps, D, da, dt in res:
            print(f"{Ca:5.3f} {nv:8d} {steps:6d} {D:8.4f} {D / (25 / 12 * Ca) - 1:+13.2%} {D / Dref - 1:+10.2%} "
                  f"{da:+11.2%} {dt:8.1f}")


def duct(sizes=(1.2, 0.9), duration_ms=5.0, v_rbc=2.83):
    print(f"## 2. red cell in the 12 x 10 um duct, default Membrane, {duration_ms} ms, v_RBC ~ {v_rbc} mm/s")
    print("  h um  vertices  wall  steps    dt us   vx mm/s  area drift  vol drift  vs finer   time s")
    out = []
    for h in sizes:
        c = bim.Cell(bim.biconcave(element_size_um=h), membrane=bim.Membrane())
        # A rigid biconcave disc moves at about 1.6 u_mean on the duct axis.
        scene = bim.Scene([c], channel=bim.Channel.rectangular(12, 10), mean_velocity_mm_s=v_rbc / 1.6)
        t0 = time.perf_counter()
        r = bim.settle(scene, duration_s=duration_ms * 1e-3)
        dt = time.perf_counter() - t0
        hh = r.history
        out.append((h, sum(r.info["vertices"]), r.info["wall_elements"], r.info["steps"], r.info["time_step_s"],
                    hh.vx_mm_s.iloc[-1], hh.area_um2.iloc[-1] / hh.area_um2.iloc[0] - 1,
                    hh.volume_um3.iloc[-1] / hh.volume_um3.iloc[0] - 1, dt, r))
    vref = out[-1][5]
    for h, nv, nw, steps, tstep, vx, da, dv, dt, r in out:
        print(f"{h:6.2f} {nv:9d} {nw:5d} {steps:6d} {tstep * 1e6:8.2f} {vx:9.4f} {da:+11.3%} {dv:+10.1e} "
              f"{vx / vref - 1:+9.2%} {dt:8.1f}   {r.reason}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--shear", action="store_true")
    ap.add_argument("--duct", action="store_true")
    ap.add_argument("--duration", type=float, default=5.0, help="duct settle, ms")
    a = ap.parse_args()
    both = not (a.shear or a.duct)
    if a.shear or both:
        shear()
    if a.duct or both:
        duct(duration_ms=a.duration)
