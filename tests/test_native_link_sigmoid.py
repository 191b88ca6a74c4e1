"""The linker's and the sigmoid fit's compiled kernels (Cython, built at install time) give
the numba kernels' outputs bit for bit.

tests/data/link_sigmoid_reference.npz holds the outputs of the numba kernels they replace
(main at 56b9958), on fixed inputs stored beside them, made by
tests/data/make_link_sigmoid_reference.py: ``link_arrays`` on scenes (empty, one
position, a channel with and without a prior, the ambiguity rule on, no memory, a dense
scene whose frames go partly by the k-d tree path, tracers on whole pixels whose distances
tie exactly): its ids and the per-frame kernel's final track state; ``_components`` on
ambiguous pairs (none, one, sparse, dense); ``_fit_scaled`` and ``_jacobian`` on the
inputs ``fit_sigmoid`` gave them (noisy steps of 6 to 400 samples, a step sharper than
the sampling, noise, outliers, weights, repeated times, a line; the kernel on constant
data, where every grid level is NaN) and ``fit_sigmoid``'s result.  Expected identical:
the kernels do the same IEEE operations (+, -, *, /, sqrt, exp, ceil, floor) in the same
order, with no FMA contraction (setup.py), so any difference is a porting error.
"""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from ptv.analysis import _sigmoid
from ptv.track import _link

DATA = Path(__file__).parent / "data"
REF = np.load(DATA / "link_sigmoid_reference.npz")
_spec = importlib.util.spec_from_file_location("make_ref", DATA / "make_link_sigmoid_reference.py")
make_ref = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_ref)


def _cases(prefix):
    return sorted({k.split("/")[1] for k in REF.files if k.startswith(prefix + "/")})


def _same(a, b):
    """Bit-identical arrays (NaN where NaN), same dtype and shape."""
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")


def test_the_reference_covers_the_cases():
    assert len(_cases("link")) == 9 and len(_cases("comp")) == 5 and len(_cases("sig")) == 11
    assert REF["link/dense-mixed/params"][5] < 120 * 110  # some frames by the k-d tree path


@pytest.mark.parametrize("case", _cases("link"))
def test_link_arrays_and_the_track_state_as_numbas(case):
    k = f"link/{case}/"
    sr, memory, sx, sy, amb, brute = REF[k + "params"]
    step = None if np.isnan(sx) else (sx, sy)
    ids, state = make_ref.run_link(_link, REF[k + "frames"], REF[k + "coords"], sr, int(memory), step,
                                   None if np.isnan(amb) else amb, int(brute))
    assert _same(ids, REF[k + "ids"])
    if len(REF[k + "ids"]) == 0:
        assert state == {}  # no frame: the kernel is not called
        return
    for key in ("pos", "vel", "last", "seen"):
        assert _same(state[key], REF[k + key]), key
    if case == "channel-ambiguity":
        # the rule acted (ended tracks), as it did in the numba kernels' run
        assert (state["last"] == _link._ENDED).any()


@pytest.mark.parametrize("case", _cases("comp"))
def test_components_as_numbas(case):
    k = f"comp/{case}/"
    n, m, r2 = REF[k + "nmr2"]
    got = _link._components(REF[k + "rows"], REF[k + "cols"], REF[k + "cost"], int(n), int(m), r2)
    for key, val in zip(("mats", "off", "na", "nb", "ur", "uc", "a_off", "b_off"), got):
        assert _same(val, REF[k + key]), key


@pytest.mark.parametrize("case", _cases("sig"))
def test_fit_scaled_jacobian_and_fit_sigmoid_as_numbas(case):
    k = f"sig/{case}/"
    if k + "tau" in REF.files:
        tau, vs, ws = REF[k + "tau"], REF[k + "vs"], REF[k + "ws"]
        p_in, p_edge = _sigmoid._fit_scaled(tau, vs, ws, *REF[k + "args"])
        assert _same(p_in, REF[k + "p_in"]) and _same(p_edge, REF[k + "p_edge"])
        jac, fun = _sigmoid._jacobian(tau, vs, ws, REF[k + "jac_p"])
        assert _same(jac, REF[k + "jac"]) and _same(fun, REF[k + "fun"])
    sigma = REF[k + "sigma"]
    result, calls = make_ref.run_fit(_sigmoid, REF[k + "t"], REF[k + "v"], None if np.isnan(sigma).all() else sigma)
    assert len(calls["fit"]) == (k + "tau" in REF.files)
    summary = np.array([float(bool(result)), result.offset, result.amplitude, result.centre, result.width,
                        result.offset_stderr, result.amplitude_stderr, result.centre_stderr, result.width_stderr,
                        result.rms])
    assert _same(summary, REF[k + "summary"])


def test_fit_scaled_on_constant_data_as_numbas():
    lo, hi, h = REF["const/args"]
    p_in, p_edge = _sigmoid._fit_scaled(REF["const/tau"], REF["const/vs"], REF["const/ws"], lo, hi, h)
    assert _same(p_in, REF["const/p_in"]) and _same(p_edge, REF["const/p_edge"])
    assert np.isnan(p_edge).all() and p_in[1] == 0.0  # no transition: amplitude 0


def test_the_compiled_kernels_refuse_what_would_read_out_of_bounds():
    with pytest.raises(ValueError):
        _sigmoid._fit_scaled(np.zeros(1), np.zeros(1), np.ones(1), -3.0, 0.0, 0.1)
    with pytest.raises(ValueError):
        _sigmoid._fit_scaled(np.arange(3.0), np.zeros(2), np.ones(3), -3.0, 0.0, 0.1)
    xs = np.zeros((2, 2))
    assigned = np.full(2, -1, np.int64)  # two unlinked features, one start velocity
    args = (np.empty((4, 2)), np.zeros((4, 2)), np.empty(4, np.int64), np.zeros(4, np.int64), assigned,
            np.empty(4, np.int64), np.zeros(2, np.int64))
    with pytest.raises(ValueError):
        _link._add(0, xs, 0, 2, np.zeros((1, 2)), *args)


def test_the_kernels_are_compiled_not_numba():
    from numba.core.registry import CPUDispatcher

    for fn in (_link._run, _link._add, _link._components, _sigmoid._fit_scaled, _sigmoid._jacobian):
        assert not isinstance(fn, CPUDispatcher) and type(fn).__name__ == "cython_function_or_method", fn
