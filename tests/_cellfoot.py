"""Cell footage rendered here with numpy, independently of ``ptv.synth`` (imported as
``_cellfoot``).

The geometry is a cup (croissant) of our own numbers, or an off-axis tilted ellipsoid
(slipper), in a 12 um channel at 0.23 um/px; the look is one of the appearances of
bright-field footage of red cells (issue 15):

- ``"filled"``: the body darker with its thickness, plus a dark rim line at the outline;
- ``"rim"``: only the dark rim line, the body at the background level;
- ``"halo"``: a faint body and rim, a bright halo ring just outside the outline;
- ``"low"``: filled, but the darkest contrast about 0.1;
- ``"section"``: a shallow depth of field focused on the central plane z = 0: the
  body's section within 0.7 um of it dark, the rest of the body faint.

Ground truth on the channel axis (y = z = 0): the nose is the front surface, the rear
is the rear surface there (for the cup, the bottom of its dimple; for the slipper, the
outline where the axis row crosses it, which is what the projection shows), in px.
Flicker, vignetting and a 16-bit camera are options; tracers (dark Gaussian spots) can
be placed touching the cells on the axis.
"""

import dataclasses

import numpy as np
from scipy import ndimage

UM = 0.23  # um per px
FPS = 9000.0
SUB = 4  # fine samples per px (the template is rendered at 1/4 px)


@dataclasses.dataclass
class Cell:
    shape: str = "croissant"  # or "slipper"
    x0_um: float = 10.0  # reference position at frame 0 (um, lab)
    y_um: float = 0.0  # offset across the channel
    tilt_deg: float = 0.0


def _croissant_xyz(ry=4.4, rz=3.9, dome=2.7, t_axis=1.4, t_rim=2.3, bend=1.1):
    """Front and rear surfaces x_f, x_r (um, local) of the cup on (y, z), and the mask."""
    def surf(y, z):
        rho2 = (y / ry) ** 2 + (z / rz) ** 2
        r = np.clip(rho2, 0, 1)
        front = dome * (1 - r) - bend * (y / ry) ** 2
        thick = (t_axis + (t_rim - t_axis) * r) * np.sqrt(np.clip(1 - r**2, 0, None))
        return front, front - thick, rho2 < 1
    return surf


def _slipper_xyz(a=4.4, b=1.7, c=3.2):
    def surf(y, z):
        q = 1 - (y / b) ** 2 - (z / c) ** 2
        h = a * np.sqrt(np.clip(q, 0, None))
        return h, -h, q > 0
    return surf


def _template(cell, style, blur_um, motion_px):
    """Contrast template of one cell on a fine grid (SUB per px), blurred.

    Returns the template, the fine-grid coordinates of the cell's reference point in
    it, and the nose and rear on the axis (um, relative to the reference point)."""
    f = UM / SUB
    half_x, half_y = 7.0, 7.0
    xs = np.arange(-half_x, half_x + 1e-9, f)
    ys = np.arange(-half_y, half_y + 1e-9, f)
    zs = np.arange(-5.0, 5.0 + 1e-9, 0.05)
    surf = _croissant_xyz() if cell.shape == "croissant" else _slipper_xyz()
    th, ts = np.cos(np.radians(cell.tilt_deg)), np.sin(np.radians(cell.tilt_deg))
    X, Y = np.meshgrid(xs, ys)
    # local coordinates of the body (rotated by the tilt, offset across)
    Xl = th * X + ts * (Y - cell.y_um)
    Yl = -ts * X + th * (Y - cell.y_um)
    thick = np.zeros(X.shape)
    sect = np.zeros(X.shape)
    for z in zs:
        xf, xr, ok = surf(Yl, np.full_like(Yl, z))
        inside = ok & (Xl <= xf) & (Xl >= xr)
        thick += inside * 0.05
        if abs(z) <= 0.7:
            sect += inside * 0.05
    body = thick > 0
    d_in = ndimage.distance_transform_edt(body) * f
    d_out = ndimage.distance_transform_edt(~body) * f
    d_edge = np.where(body, d_in, -d_out)  # > 0 inside
    rim = np.exp(-0.5 * ((d_edge - 0.1) / 0.22) ** 2)
    fill = 1 - np.exp(-thick / 3.0)
    if style == "filled":
        c = 0.30 * fill + 0.25 * rim
    elif style == "rim":
        c = 0.35 * rim
    elif style == "halo":
        halo = np.exp(-0.5 * ((d_edge + 0.55) / 0.3) ** 2) * (d_edge < 0)
        c = 0.10 * fill + 0.22 * rim - 0.30 * halo
    elif style == "low":
        c = 0.07 * fill + 0.05 * rim
    elif style == "section":
        sb = sect > 0
        c = 0.40 * ndimage.gaussian_filter(sb.astype(float), 0.15 / f) + 0.06 * fill
    else:
        raise ValueError(style)
    c = ndimage.gaussian_filter(c, blur_um / f)
    n = int(round(motion_px * SUB))
    if n > 1:
        c = ndimage.uniform_filter1d(c, n, axis=1)
    # truth on the axis row y = 0 (z = 0 is the front-most and the rear surface there)
    xf0, xr0, ok0 = surf(np.array(-ts * 0 - th * cell.y_um), np.array(0.0))
    if cell.shape == "croissant":
        nose, rear = float(xf0), float(xr0)
    else:
        # the slipper: where the axis row y = 0 enters and leaves the projection
        row = thick[np.argmin(np.abs(ys)), :] > 0
        on = np.flatnonzero(row)
        nose, rear = (xs[on[-1]] + f / 2, xs[on[0]] - f / 2) if on.size else (np.nan, np.nan)
    i_ref = (np.argmin(np.abs(ys)), np.argmin(np.abs(xs)))
    return c, i_ref, nose, rear


def render(cells, *, style="filled", n_frames=240, shape=(80, 320), v_mm_s=2.5, flicker=0.0, vignetting=0.0,
           bits=8, photons=2500.0, read_noise_e=6.0, tracers_touching=False, seed=0):
    """Frames (T, M, N) and the truth table (frame, cell, x, nose_x, rear_x in px).

    The channel (12 um, dark wall lines) is centred on the middle row.  The cells move
    at ``v_mm_s`` along +x.  ``flicker``: the lamp's relative change per frame (uniform
    in +-flicker); ``vignetting``: the relative fall of the illumination at the
    corners; ``bits``: 8 (gain 0.07 DN/e) or 16 (offset 100, 1 DN/e)."""
    rng = np.random.default_rng(seed)
    H, W = shape
    ax = (H - 1) / 2.0
    v_px = v_mm_s * 1e3 / FPS / UM
    motion = 0.3 * v_px  # exposure a third of the frame interval
    yy, xx = np.mgrid[0:H, 0:W].astype(float)
    half_w = 6.0 / UM
    wall = (0.35 * np.exp(-0.5 * ((yy - (ax - half_w)) / 1.2) ** 2)
            + 0.35 * np.exp(-0.5 * ((yy - (ax + half_w)) / 1.2) ** 2))
    outside = np.abs(yy - ax) > half_w + 1.5
    illum = 1 - vignetting * (((yy - ax) / (H / 2)) ** 2 + ((xx - W / 2) / (W / 2)) ** 2) / 2
    base = photons * illum * (1 - wall) * np.where(outside, 0.8, 1.0)
    temps = [_template(c, style, 0.3, motion) for c in cells]
    truth = []
    frames = np.empty((n_frames, H, W), np.uint8 if bits == 8 else np.uint16)
    for t in range(n_frames):
        trans = np.ones((H * SUB, W * SUB))
        for k, (c, (tmp, (iy, ix), nose, rear)) in enumerate(zip(cells, temps)):
            x_um = c.x0_um + v_px * UM * t
            # paste at the fine sample nearest the true position (the truth is that sample)
            X0 = int(round(x_um / UM * SUB))
            Y0 = int(round(ax * SUB + (SUB - 1) / 2))  # fine row of the axis y = 0
            r0, c0 = Y0 - iy, X0 - ix + SUB // 2
            x_ref_px = (c0 + ix + 0.5) / SUB - 0.5
            a0, a1 = max(r0, 0), min(r0 + tmp.shape[0], H * SUB)
            b0, b1 = max(c0, 0), min(c0 + tmp.shape[1], W * SUB)
            if b1 > b0 and a1 > a0:
                trans[a0:a1, b0:b1] *= 1 - tmp[a0 - r0:a1 - r0, b0 - c0:b1 - c0]
            truth.append((t, k, x_ref_px, x_ref_px + nose / UM, x_ref_px + rear / UM))
        img = trans.reshape(H, SUB, W, SUB).mean(axis=(1, 3))
        img = np.where(outside, 1.0, img)  # the cells stay inside the channel
        mu = base * img
        if tracers_touching:
            for k, (_c, (_, _, nose, rear)) in enumerate(zip(cells, temps)):
                x_ref = truth[-len(cells) + k][2]
                for xt, yt in ((x_ref + nose / UM + 1.5, ax + 0.3), (x_ref + rear / UM - 2.0, ax - 0.4)):
                    mu *= 1 - 0.35 * np.exp(-0.5 * ((xx - xt) ** 2 + (yy - yt) ** 2) / 1.1**2)
        mu = mu * (1 + flicker * rng.uniform(-1, 1))
        e = rng.poisson(mu) + rng.normal(0, read_noise_e, mu.shape)
        if bits == 8:
            dn = np.clip(np.round(e * 0.07), 0, 255)
        else:
            dn = np.clip(np.round(100 + e * 1.0), 0, 65535)
        frames[t] = dn
    truth = np.array(truth)
    return frames, {"frame": truth[:, 0].astype(int), "cell": truth[:, 1].astype(int), "x": truth[:, 2],
                    "nose_x": truth[:, 3], "rear_x": truth[:, 4]}


def pair(d_um=10.0, **kw):
    """Two croissants with the interior gap ``d_um`` on the axis (rear of the leader to
    the nose of the follower)."""
    surf = _croissant_xyz()
    xf, xr, _ = surf(np.array(0.0), np.array(0.0))
    trail = Cell("croissant", -20.0)
    lead = Cell("croissant", -20.0 + float(xf) + d_um - float(xr))
    return [trail, lead]
