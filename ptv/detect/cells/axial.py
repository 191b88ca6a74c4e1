"""The axial measurement of a cell, compiled at install time (Cython: ``_axial_cy.pyx``):
its contrast profile along the channel axis, its outer edges, rim shifts and strong rim
lines.

The same steps as ``_outer_edge``, ``_rim_shift``, ``_gauss_vertex`` and ``_rim_peaks``
of :mod:`.measure` (which ``_measure`` runs instead on a profile that is not finite
everywhere), one for one in double precision: those are loops over a few dozen
samples, whose Python and numpy scalar overhead was most of a cell's measurement
time.  Python's min and max are spelled out (they keep the first argument on ties,
-0.0 included).
"""

# the kernels: _axis_edges (with _band_profile and _find_peaks) compiled at install time
# (issue 14: on a fresh install numba compiled _axis_edges for ~4.4 s of the first run)
from ._axial_cy import _axis_edges, _band_profile, _find_peaks

__all__ = ["_axis_edges", "_band_profile", "_find_peaks"]
