"""`ptv simulate` with elastic cells: a [[cells]] membrane table runs ptv.bim.settle."""

import argparse
import json

import pandas as pd
import pytest

from ptv.bim import _cli
from ptv.errors import InputError


def _run(argv):
    p = argparse.ArgumentParser()
    _cli.register(p.add_subparsers())
    args = p.parse_args(argv)
    return args.func(args)


def test_simulate_settles_an_elastic_cell(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text("""
[flow]
mean_velocity_mm_s = 1.0
viscosity_mpa_s = 1.0

[[cells]]
shape = "sphere"
params = { radius_um = 1.0, element_size_um = 0.5 }
membrane = { shear_modulus_uN_m = 1.0, area_modulus_uN_m = 3.0, bending_modulus_J = 0.0 }

[settle]
duration_s = 0.001

[grid]
plane = "xy"
u_um = [-2.0, 2.0, 5]
v_um = [-2.0, 2.0, 5]
frame = "lab"
""")
    assert _run(["simulate", str(scene), "-o", str(tmp_path / "out"), "--no-figures"]) == 0
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["settle"]["converged"] is True
    assert summary["settle"]["time_step_s"] <= summary["settle"]["stability_limit_s"]
    hist = pd.read_parquet(tmp_path / "out" / "settle_history.parquet")
    assert {"t_s", "cell", "x_um", "vx_mm_s", "area_um2", "volume_um3"} <= set(hist.columns)
    # A stress-free capsule in a uniform stream is carried along unchanged: 1 mm/s
    # (uniform stream, no forces arise: exact up to round-off).
    assert summary["cells"][0]["velocity_mm_s"][0] == pytest.approx(1.0, abs=1e-9)
    grid = pd.read_parquet(tmp_path / "out" / "velocity_grid.parquet")
    assert grid.vx_mm_s.to_numpy() == pytest.approx(1.0, abs=1e-9)


def test_simulate_rejects_bad_membranes(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[cells]]\nshape = 'sphere'\nmembrane = { shear_modulus_uN_m = -1.0 }\n")
    with pytest.raises(InputError, match="shear_modulus"):
        _run(["simulate", str(bad), "-o", str(tmp_path / "o")])
    bad.write_text("[[cells]]\nshape = 'sphere'\nmembrane = { stiffness = 1.0 }\n")
    with pytest.raises(InputError, match="membrane"):
        _run(["simulate", str(bad), "-o", str(tmp_path / "o")])
    bad.write_text("[[cells]]\nshape = 'sphere'\nmembrane = {}\n[settle]\ntime_step_s = 1.0\n")
    with pytest.raises(InputError, match="stability limit"):
        _run(["simulate", str(bad), "-o", str(tmp_path / "o")])
