"""ptv.bim: boundary-integral Stokes solver for frozen cells in a channel.

Shapes (:func:`sphere`, :func:`ellipsoid`, :func:`biconcave`, :func:`croissant`,
:func:`slipper`, :func:`mesh`, and the graded :func:`graded_sphere` and
:func:`plate`) are closed curved triangle meshes in um; a
:class:`Scene` places :class:`Cell` objects in a :class:`Channel` (or unbounded fluid)
with a Poiseuille background flow; :func:`solve` returns a :class:`Solution` with cell
velocities, forces, torques, the velocity anywhere, plane fields and virtual tracers.
Elastic cells (``Cell(..., membrane=Membrane())``) are advanced to a steady shape by
:func:`settle` (any viscosity ratio), whose ``.solution`` has the same interface.
See docs/bim.md for the formulation, its validation and its limits.
"""

from ._channel import Channel
from ._duct import duct_max_over_mean, duct_profile
from ._graded import graded_sphere, plate
from ._membrane import Membrane
from ._shapes import (BICONCAVE_AREA_UM2, BICONCAVE_VOLUME_UM3, Shape, biconcave, croissant, ellipsoid,
                      mesh, slipper, sphere)
from ._scenes import pair_scene
from ._settle import ElasticSolution, SettleResult, settle
from ._solver import Cell, ResolutionWarning, Scene, Solution, VelocityTable, default_element_size, solve

__all__ = [
    "BICONCAVE_AREA_UM2", "BICONCAVE_VOLUME_UM3", "Cell", "Channel", "Membrane", "ResolutionWarning", "Scene",
    "Shape", "Solution", "biconcave", "croissant", "default_element_size", "duct_max_over_mean",
    "duct_profile", "ElasticSolution", "ellipsoid", "graded_sphere", "mesh", "pair_scene", "plate", "SettleResult", "settle", "slipper", "solve", "sphere",
    "VelocityTable",
]
