"""ptv.detect.cells: red blood cells in frames, by stage.

- :mod:`.segment`: the frame's gain (flicker), flat field, threshold and connected
  components;
- :mod:`.measure` (with its compiled axial steps in :mod:`.axial`): per cell the
  centroid, moments, mirror asymmetry, nose and tail on the channel axis, and the
  cuts of a train of touching cells; :mod:`.dimple`: the rear surface inside a cup;
- :mod:`.masks`: the cells' bodies, masks and near-label images for the tracer
  detector;
- :mod:`.detect`: :func:`detect_cells` (one frame), :func:`detect_cells_block` (a
  chunk of frames) and :func:`iter_detect_cells` (streaming), which run the stages.
"""

from .detect import CELL_COLUMNS, detect_cells, detect_cells_block, iter_detect_cells
from .dimple import dimple_position
from .masks import BODY_PX, cell_bodies, cell_mask, near_labels

__all__ = ["detect_cells", "detect_cells_block", "iter_detect_cells", "cell_mask", "cell_bodies", "near_labels",
           "BODY_PX", "dimple_position", "CELL_COLUMNS"]
