"""The first run's compilation step (ptv._compile): its table of kernels and the call sites agree.

After :func:`ensure_compiled` the README's main job must compile nothing more: every
kernel it calls is in the table with the argument types it is called with (else the
job would still stall on a compilation inside a stage, unannounced).
"""

import importlib
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

from ptv._compile import KERNELS, _shares, _signature, ensure_compiled

CLUSTER = Path(__file__).resolve().parents[1] / "sample_videos" / "cluster.avi"
MODULES = sorted({key.split(":")[0] for key, _, _ in KERNELS} | {"ptv.detect._locate", "ptv.detect._background"})


def _signatures():
    out = {}
    for name in MODULES:
        mod = importlib.import_module(name)
        for attr, obj in vars(mod).items():
            if isinstance(obj, CPUDispatcher):
                out[f"{name}:{attr}"] = set(obj.signatures)
    return out


def test_the_table_parses_and_names_real_kernels():
    for key, weight, sig in KERNELS:
        module, name = key.split(":")
        assert isinstance(getattr(importlib.import_module(module), name), CPUDispatcher), key
        assert isinstance(_signature(sig), tuple) and weight > 0
    assert len({key for key, _, _ in KERNELS}) == len(KERNELS)  # one specialisation each


def test_shares_balance_the_workers():
    items = [("a", 10.0, "s"), ("b", 6.0, "s"), ("c", 5.0, "s"), ("d", 1.0, "s")]
    shares = _shares(items, 2)
    assert sorted(len(s) for s in shares) == [1, 3] or sorted(len(s) for s in shares) == [2, 2]
    assert {k for s in shares for k, _ in s} == {"a", "b", "c", "d"}
    assert _shares(items[:1], 4) == [[("a", "s")]]


@pytest.mark.slow
def test_after_ensure_compiled_the_main_job_compiles_nothing():
    from ptv.pipeline import analyze_video

    ensure_compiled()
    assert ensure_compiled() == 0.0  # all loaded now: nothing left to compile
    before = _signatures()
    analyze_video(CLUSTER, processes=1)
    after = _signatures()
    new = {k: sorted(map(str, after[k] - before.get(k, set()))) for k in after if after[k] - before.get(k, set())}
    assert not new, f"compiled during the job (add to ptv._compile.KERNELS, or fix the call's dtypes): {new}"
