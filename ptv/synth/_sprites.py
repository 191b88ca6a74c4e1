"""Pre-rendered cell images (sprites) of a synthetic scene: a cell translates rigidly at a
constant speed, so its blurred contrast map is computed once and shifted per frame."""

import math

import numpy as np
from scipy.ndimage import uniform_filter1d

from ptv.synth._cells import cell_axis_extent, cell_bounds, cell_sdf
from ptv.synth._optics import cell_contrast_template

__all__ = ["CellSprite", "OVERSAMPLE"]

OVERSAMPLE = 5  # fine grid of the sprites: 5 x 5 per pixel (odd: centred boxes)
_UM_PER_MM = 1000.0
_OVERSAMPLE = OVERSAMPLE


class CellSprite:
    """Pre-rendered contrast of one cell (it translates rigidly at constant speed)."""

    def __init__(self, scene, cell, index):
        s = scene.um_per_px
        fine = s / _OVERSAMPLE
        (x0, x1), (y0, y1), _ = cell_bounds(cell)
        motion = scene.v_rbc_mm_s * _UM_PER_MM * scene.camera.exposure
        pad = 4 * scene.optics.sigma0_um + 1.5 * s + 0.6
        xs = np.arange(x0 - pad - motion / 2, x1 + pad + motion / 2, fine)
        style = scene.optics.cell_style
        if style in ("halo", "section"):
            # The halo and the faint blur reach further out: 2 um more on every side.
            # The grid is extended around the default one, whose points stay the very
            # same numbers, so the truth read from it (centroid, tail) is unchanged.
            n = int(math.ceil(2.0 / fine))
            xs = np.concatenate([xs[0] - fine * np.arange(n, 0, -1), xs, xs[-1] + fine * np.arange(1, n + 1)])
            pad += 2.0
        rows = scene.frame_shape[0]
        r0 = max(int(math.floor(scene.y_axis_px + (y0 - pad) / s)) - 1, 0)
        r1 = min(int(math.ceil(scene.y_axis_px + (y1 + pad) / s)) + 2, rows)
        sub = np.arange(r0 * _OVERSAMPLE, r1 * _OVERSAMPLE)
        ys = ((sub + 0.5) / _OVERSAMPLE - 0.5 - scene.y_axis_px) * s
        b = scene.channel_depth_um / 2
        nz = 64
        zs = -b + (np.arange(nz) + 0.5) * (2 * b / nz)
        half_dof = scene.optics.depth_of_field_um / 2
        if hasattr(cell, "thickness"):
            # a mesh cell: the thickness of its curved elements along each column, exact
            # (64 slices would quantize it in 0.16 um steps: on ptv.bim's croissant the
            # summit on the axis row, where the dimple's hole closes, lay 0.03 um behind
            # the rear surface and was flat for 0.14 um)
            thick = cell.thickness(xs, ys, -b, b)
            section = None
            if style == "section":
                f = scene.optics.focus_z_um
                section = cell.thickness(xs, ys, max(f - half_dof, -b), min(f + half_dof, b))
        else:
            thick = np.zeros((len(ys), len(xs)))
            section = np.zeros_like(thick) if style == "section" else None
            for z in zs:  # 64 slices through the depth, each fully vectorized
                X, Y = np.meshgrid(xs, ys)
                pts = np.stack([X, Y, np.full_like(X, z)], -1)
                slab = (cell_sdf(cell, pts) < 0) * (2 * b / nz)
                thick += slab
                if section is not None and abs(z - scene.optics.focus_z_um) <= half_dof:
                    section += slab
        inside = thick > 0
        # Truth from the unblurred projection: outline centroid and rear end.
        wsum = inside.sum()
        Xg, Yg = np.meshgrid(xs, ys)
        self.centroid_um = (float(Xg[inside].sum() / wsum), float(Yg[inside].sum() / wsum))
        # The rear of the outline on the cell's axis line (the sub-row nearest to it).
        row = int(np.argmin(np.abs(ys - cell.y_um)))
        self.tail_um = float(xs[np.nonzero(inside[row])[0][0]])
        # a mesh cell (a bim flow's): the exposure's motion blur centred and of the path's
        # exact length (see cell_contrast_template)
        c = cell_contrast_template(thick, fine_um=fine, optics=scene.optics, blur_um=scene.optics.sigma0_um,
                                   motion_um=motion, section=section, centred_motion=hasattr(cell, "thickness"))
        # Integrate over the pixel: mean of the 5 sub-rows, centred 5-sample box along x.
        c = c.reshape(r1 - r0, _OVERSAMPLE, -1).mean(axis=1)
        self.contrast = uniform_filter1d(c, _OVERSAMPLE, axis=1, mode="constant")
        self.rows = (r0, r1)
        self.x_start = float(xs[0])
        self.fine = fine
        self.cell = cell
        self.index = index
        self.rear_um, self.nose_um = cell_axis_extent(cell)

    def apply(self, transmission, shift_um, um_per_px):
        """Multiply ``transmission`` (rows, cols) by ``1 - contrast`` of the cell shifted by ``shift_um``."""
        cols = transmission.shape[1]
        u0 = -(shift_um + self.x_start) / self.fine
        i0 = math.floor(u0)
        w = u0 - i0
        K = self.contrast.shape[1]
        j = np.arange(cols)
        idx = i0 + _OVERSAMPLE * j
        ok = (idx >= 0) & (idx + 1 < K)
        if not ok.any():
            return
        jj = j[ok]
        ii = idx[ok]
        c = (1 - w) * self.contrast[:, ii] + w * self.contrast[:, ii + 1]
        r0, r1 = self.rows
        transmission[r0:r1, jj] *= 1.0 - c


