"""Record the linker's and the sigmoid fit's kernel outputs into link_sigmoid_reference.npz.

Run once from the numba kernels (main at 56b9958, before they were ported to Cython:
ptv/track/_link_cy.pyx, ptv/analysis/_sigmoid_cy.pyx); tests/test_native_link_sigmoid.py
compares the compiled kernels against it.  Each case stores its inputs and outputs:

- ``link/<case>/...``: ``link_arrays`` on a scene (inputs frames, coords, search range,
  memory, the prior's constant step or NaN for none, the ambiguity margin or NaN for off,
  the brute-force limit), its ids and the final track state the per-frame kernel ``_run``
  left (positions, velocities, last frame and count seen of every track);
- ``comp/<case>/...``: ``_components`` on ambiguous pairs, its eight arrays;
- ``sig/<case>/...``: ``_fit_scaled`` on the scaled inputs ``fit_sigmoid`` gave it (its
  two parameter vectors) and ``_jacobian`` at the chosen end point.

    python tests/data/make_link_sigmoid_reference.py   # from a checkout of the numba kernels
"""

from pathlib import Path

import numpy as np

from ptv.analysis import _sigmoid
from ptv.track import _link, channel_trajectories

OUT = Path(__file__).with_name("link_sigmoid_reference.npz")


def link_cases():
    """(name, frames, coords, search_range, memory, step or None, ambiguity or None, brute_max)."""
    rng = np.random.default_rng(14)
    cases = [("empty", np.zeros(0, np.int64), np.zeros((0, 2)), 3.0, 3, None, None, _link._BRUTE_MAX),
             ("one", np.array([7]), np.array([[1.5, 2.5]]), 3.0, 3, None, None, _link._BRUTE_MAX)]
    f = channel_trajectories(60, 40, shape=(40, 300), rng=rng)
    fr, xy = f["frame"].to_numpy(), f[["x", "y"]].to_numpy(float)
    cases += [("channel", fr, xy, 3.0, 3, None, None, _link._BRUTE_MAX),
              ("channel-prior", fr, xy, 3.0, 3, (4.0, 0.0), None, _link._BRUTE_MAX),
              ("channel-ambiguity", fr, xy, 3.0, 3, (4.0, 0.0), 1.0, _link._BRUTE_MAX),
              ("channel-memory0", fr, xy, 6.0, 0, None, None, _link._BRUTE_MAX)]
    # dense: many ambiguous components; a brute-force limit between the frames' sizes
    # mixes the compiled path and the k-d tree path
    f = channel_trajectories(40, 120, shape=(30, 200), max_step_px=5.0, rng=rng)
    fr, xy = f["frame"].to_numpy(), f[["x", "y"]].to_numpy(float)
    cases += [("dense", fr, xy, 4.0, 2, None, None, _link._BRUTE_MAX),
              ("dense-mixed", fr, xy, 4.0, 2, (2.0, 0.0), None, 110 * 110)]
    # a grid of tracers on whole pixels: exactly equal distances (ties of the nearest
    # established tracks and of the assignment)
    g = np.stack(np.meshgrid(np.arange(6.0), np.arange(4.0)), -1).reshape(-1, 2) * 2.0
    fr = np.repeat(np.arange(8), len(g))
    xy = np.concatenate([g + [k * 1.0, 0.0] for k in range(8)])
    keep = rng.random(len(fr)) > 0.1
    cases += [("grid-ties", fr[keep], xy[keep], 1.5, 3, None, None, _link._BRUTE_MAX)]
    return cases


def run_link(link_module, frames, coords, search_range, memory, step, ambiguity, brute_max):
    """ids and the final state of the kernel's tracks (a spy on ``_run`` keeps its arrays)."""
    seen_args = []
    real_run = link_module._run

    def spy(*args):
        seen_args[:] = args
        return real_run(*args)

    old = link_module._run, link_module.AMBIGUITY, link_module._BRUTE_MAX
    link_module._run, link_module.AMBIGUITY, link_module._BRUTE_MAX = spy, ambiguity, brute_max
    try:
        prior = None if step is None else (lambda xy, frame: np.broadcast_to(np.asarray(step), xy.shape))
        ids = link_module.link_arrays(frames, coords, search_range, memory=memory, prior=prior)
    finally:
        link_module._run, link_module.AMBIGUITY, link_module._BRUTE_MAX = old
    if not seen_args:
        return ids, {}
    pos, vel, last, seen, act, state = seen_args[10:16]
    n = int(state[0])
    return ids, {"pos": pos[:n].copy(), "vel": vel[:n].copy(), "last": last[:n].copy(), "seen": seen[:n].copy()}


def comp_cases():
    """(name, rows, cols, cost, n, m, r2): pairs as _pairs returns them (sorted by row, then column)."""
    rng = np.random.default_rng(15)
    out = [("empty", np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), 4, 5, 9.0),
           ("one", np.array([2]), np.array([0]), np.array([1.25]), 3, 1, 9.0)]
    for name, n, m, p in (("sparse", 30, 35, 0.06), ("dense", 12, 10, 0.5), ("wide", 5, 40, 0.2)):
        mask = rng.random((n, m)) < p
        rows, cols = np.nonzero(mask)
        out.append((name, rows.astype(np.int64), cols.astype(np.int64), rng.uniform(0, 9.0, len(rows)), n, m, 9.0))
    return out


def sigmoid_cases():
    """(name, t, v, sigma): fit_sigmoid's inputs."""
    rng = np.random.default_rng(16)
    out = []
    for n in (6, 15, 60, 400):
        t = np.sort(rng.uniform(0, 0.1, n))
        v = 0.3 + 1.2 * _sigmoid.sigmoid(t, 0.0, 1.0, 0.05, 0.006) + rng.normal(0, 0.05, n)
        out.append((f"noisy-{n}", t, v, None))
    t = np.arange(30) / 300.0
    out.append(("step", t, np.where(t > 0.05, 1.0, 0.0) + rng.normal(0, 1e-3, 30), None))
    out.append(("noise", t, rng.normal(0, 1.0, 30), None))
    v = 1.0 * _sigmoid.sigmoid(t, 0.0, 1.0, 0.04, 0.01) + rng.normal(0, 0.02, 30)
    v[[3, 17]] += 2.0
    out.append(("outliers", t, v, None))
    out.append(("weighted", t, v, rng.uniform(0.01, 0.1, 30)))
    tr = np.repeat(np.arange(12) / 100.0, 3)  # repeated times
    out.append(("repeated", tr, _sigmoid.sigmoid(tr, 0.0, 1.0, 0.05, 0.01) + rng.normal(0, 0.01, tr.size), None))
    out.append(("five", t[:5], np.array([0.0, 0.0, 0.1, 1.0, 1.0]), None))
    out.append(("linear", t, 2.0 * t + rng.normal(0, 1e-3, 30), None))
    return out


def run_fit(sigmoid_module, t, v, sigma):
    """The (args, outputs) of every _fit_scaled and _jacobian call of fit_sigmoid."""
    calls = {"fit": [], "jac": []}
    real_fit, real_jac = sigmoid_module._fit_scaled, sigmoid_module._jacobian

    def fit(*args):
        res = real_fit(*args)
        calls["fit"].append((args, res))
        return res

    def jac(*args):
        res = real_jac(*args)
        calls["jac"].append((args, res))
        return res

    sigmoid_module._fit_scaled, sigmoid_module._jacobian = fit, jac
    try:
        result = sigmoid_module.fit_sigmoid(t, v, sigma=sigma)
    finally:
        sigmoid_module._fit_scaled, sigmoid_module._jacobian = real_fit, real_jac
    return result, calls


def main():
    data = {}
    for name, frames, coords, sr, memory, step, amb, brute in link_cases():
        ids, state = run_link(_link, frames, coords, sr, memory, step, amb, brute)
        k = f"link/{name}/"
        data.update({k + "frames": np.asarray(frames, np.int64), k + "coords": np.asarray(coords, float),
                     k + "params": np.array([sr, memory, np.nan if step is None else step[0],
                                             np.nan if step is None else step[1],
                                             np.nan if amb is None else amb, brute], float),
                     k + "ids": ids})
        data.update({k + key: val for key, val in state.items()})
    for name, rows, cols, cost, n, m, r2 in comp_cases():
        k = f"comp/{name}/"
        data.update({k + "rows": rows, k + "cols": cols, k + "cost": cost, k + "nmr2": np.array([n, m, r2], float)})
        for key, val in zip(("mats", "off", "na", "nb", "ur", "uc", "a_off", "b_off"),
                            _link._components(rows, cols, cost, n, m, r2)):
            data[k + key] = val
    # the kernel on constant data, which fit_sigmoid never gives it: every grid level NaN
    tau = np.linspace(-0.5, 0.5, 20)
    data.update({"const/args": np.array([np.log(0.05 / 19), 0.0, 0.25 / 19]), "const/tau": tau,
                 "const/vs": np.ones(20), "const/ws": np.ones(20)})
    data["const/p_in"], data["const/p_edge"] = _sigmoid._fit_scaled(tau, np.ones(20), np.ones(20),
                                                                     np.log(0.05 / 19), 0.0, 0.25 / 19)
    for name, t, v, sigma in sigmoid_cases():
        result, calls = run_fit(_sigmoid, t, v, sigma)
        k = f"sig/{name}/"
        data.update({k + "t": t, k + "v": v, k + "sigma": np.full(t.size, np.nan) if sigma is None else sigma,
                     k + "summary": np.array([float(bool(result)), result.offset, result.amplitude, result.centre,
                                              result.width, result.offset_stderr, result.amplitude_stderr,
                                              result.centre_stderr, result.width_stderr, result.rms])})
        assert len(calls["fit"]) <= 1 and len(calls["jac"]) <= len(calls["fit"])
        for (args, (p_in, p_edge)) in calls["fit"]:
            tau, vs, ws, lo, hi, h = args
            data.update({k + "tau": tau, k + "vs": vs, k + "ws": ws, k + "args": np.array([lo, hi, h]),
                         k + "p_in": p_in, k + "p_edge": p_edge})
        for (args, (jac, fun)) in calls["jac"]:
            data.update({k + "jac_p": args[3], k + "jac": jac, k + "fun": fun})
    np.savez_compressed(OUT, **data)
    print(f"{OUT}: {len(data)} arrays, {OUT.stat().st_size} bytes")


if __name__ == "__main__":
    main()
