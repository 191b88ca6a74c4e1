"""Elastic cells (ptv.bim.settle): accuracy and time, each beside a finer run.

    python benchmarks/bench_elastic.py --shear    # capsule in simple shear
    python benchmarks/bench_elastic.py --speed    # explicit vs semi-implicit step, same run
    python benchmarks/bench_elastic.py --settle   # a red cell settled in the duct
    python benchmarks/bench_elastic.py --pair     # a settled croissant pair: T(d), v_t / v_RBC

1. A spherical Skalak capsule (C = 1, no bending, viscosity ratio 1) in simple shear:
   Taylor deformation D at gamma t = 2 on three meshes, against the small-deformation
   law D = 25/12 Ca (Barthes-Biesel & Rallison 1981) and against the finest mesh.
2. Speed: a red cell (default Membrane) released on the axis of the 12 x 10 um duct,
   0.5 ms with the explicit Heun step at its limit (the fine-step reference) and with
   the semi-implicit ROS2 step at the default and at larger strain caps: time per
   simulated ms and the difference of the final shape and speed from the reference.
3. Settle: the red cell until steady at v_RBC ~ 2.83 mm/s: v_RBC / u_mean, area and
   volume drift, length / width / height and the rear dimple, time.
"""

import argparse
import time

import numpy as np

from ptv import bim
from ptv.bim import _elastic as E

DUCT = (12.0, 10.0)
#: u_mean for v_RBC ~ 2.83 mm/s (a settling red cell moves at ~1.60 u_mean, measured).
U_MEAN = 2.83 / 1.60


def shear(Ca_list=(0.05,), sizes=(0.5, 0.35, 0.25), gamma_t=2.0, scheme="semi-implicit"):
    print(f"## 1. spherical Skalak capsule (C = 1) in simple shear, D at gamma t = {gamma_t:.1f}, {scheme}")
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
            r = bim.settle(scene, duration_s=gamma_t / gamma, scheme=scheme)
            dt = time.perf_counter() - t0
            D = E.taylor_deformation(r.shapes[0].vertices, r.shapes[0].triangles) if r else np.nan
            h_ = r.history
            res.append((len(s.vertices), r.info["steps"], D, h_.area_um2.iloc[-1] / h_.area_um2.iloc[0] - 1, dt))
        Dref = res[-1][2]
        for nv, steps, D, da, dt in res:
            print(f"{Ca:5.3f} {nv:8d} {steps:6d} {D:8.4f} {D / (25 / 12 * Ca) - 1:+13.2%} {D / Dref - 1:+10.2%} "
                  f"{da:+11.2%} {dt:8.1f}")


def _red_cell_scene(h, u_mean=U_MEAN):
    c = bim.Cell(bim.biconcave(element_size_um=h), membrane=bim.Membrane())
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


def speed(h=1.4, duration_ms=0.5, cfls=(0.05, 0.2, 0.5)):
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


def settle_one(h=1.2, cfl=None, max_steps=3000):
    print(f"## 3. red cell settled in the duct, h = {h} um, u_mean = {U_MEAN:.3f} mm/s, until steady")
    t0 = time.perf_counter()
    r = bim.settle(_red_cell_scene(h), max_steps=max_steps, flow_cfl=cfl)
    dt = time.perf_counter() - t0
    hh = r.history
    L, W, Hh, dimple = shape_metrics(r.shapes[0])
    print("  vertices  steps   t ms   v_RBC mm/s  v_RBC/u_mean  area drift  vol drift   L um   W um   H um  "
          "dimple um   time s")
    print(f"{sum(r.info['vertices']):9d} {r.info['steps']:6d} {r.info['t_s'] * 1e3:6.2f} {hh.vx_mm_s.iloc[-1]:11.4f} "
          f"{hh.vx_mm_s.iloc[-1] / U_MEAN:13.4f} {hh.area_um2.iloc[-1] / hh.area_um2.iloc[0] - 1:+11.3%} "
          f"{hh.volume_um3.iloc[-1] / hh.volume_um3.iloc[0] - 1:+10.1e} {L:6.2f} {W:6.2f} {Hh:6.2f} {dimple:10.2f} "
          f"{dt:8.1f}")
    print("  ", r.reason)
    return r


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--shear", action="store_true")
    ap.add_argument("--speed", action="store_true")
    ap.add_argument("--settle", action="store_true")
    ap.add_argument("--h", type=float, default=None, help="element size (um) of --speed / --settle")
    ap.add_argument("--save", default=None, help="--settle: save the settled cell (npz) here")
    a = ap.parse_args()
    if a.shear:
        shear()
    if a.speed:
        speed(**({} if a.h is None else {"h": a.h}))
    if a.settle:
        r = settle_one(**({} if a.h is None else {"h": a.h}))
        if a.save:
            c = r.cells[0]
            np.savez(a.save, vertices=c.shape.vertices, triangles=c.shape.triangles,
                     reference=c.reference_shape.vertices, history=r.history.to_numpy())
