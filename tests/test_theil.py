"""ptv._theil.theilslopes against scipy.stats.theilslopes: the same four doubles.

Written out so that the main job does not import scipy.stats (and with it scipy.signal's
peak finder's dependency): the camera's photon-transfer fit (ptv.detect._noise) and a
cell track's speed (ptv.track._cell_summary) use it.
"""

import numpy as np
import pytest
from scipy import stats

from ptv._theil import theilslopes


def _same(got, want):
    assert len(got) == 4
    for g, w in zip(got, tuple(want)):
        assert np.array_equal(g, w, equal_nan=True) and np.asarray(g).dtype == np.asarray(w).dtype, (g, w)


@pytest.mark.parametrize("alpha", [0.95, 0.9, 0.05, 0.5])
def test_theilslopes_is_scipys_bit_for_bit(alpha):
    rng = np.random.default_rng(11)
    for n in (2, 3, 6, 24, 261):
        x = np.sort(rng.uniform(0, 200, n))
        for y in (rng.normal(size=n).cumsum(), 0.37 * x + rng.normal(0, 2, n), np.round(rng.normal(size=n))):
            _same(theilslopes(y, x, alpha), stats.theilslopes(y, x, alpha=alpha))
        xr = np.round(x / 20.0)  # ties in x (and in y below): Sen's correction, pairs of one x left out
        _same(theilslopes(np.round(y), xr, alpha), stats.theilslopes(np.round(y), xr, alpha=alpha))


def test_nan_gives_nan_as_scipy():
    x = np.arange(8.0)
    y = x * 2.0
    y[3] = np.nan
    _same(theilslopes(y, x), stats.theilslopes(y, x))
