"""Channel-wall footage drawn here with numpy, independent of ptv.synth's look.

A wall is at the row of the physical wall (y = +-width/2 about the axis).  Across each
wall the background is ``level(d) * (1 - line * exp(-d^2 / 2 w^2))``: ``level`` a step
from 1 inside to ``outside`` beyond the wall, blurred by an error function of width
``step_px`` (``d`` the signed distance beyond the wall), and a refraction line of depth
``line`` (> 0 dark, < 0 a bright halo) and width ``line_px``, drawn on an 8x finer
grid and averaged over each pixel.  Illumination: a cos^4-like vignetting fall-off
(``vignetting`` at the corners), a gradient along x, a per-frame flicker.  Frames
carry dark Gaussian tracers moving along the channel (Poiseuille speeds), optional
dark cell-sized ellipses, shot and read noise, 8- or 16-bit output (16-bit with an
offset and a gain, as an sCMOS), optionally MJPEG-compressed (OpenCV, quality 60).
"""

import dataclasses

import cv2
import numpy as np
from scipy.special import ndtr


@dataclasses.dataclass(frozen=True)
class WallScene:
    rows: int = 80
    cols: int = 256
    um_per_px: float = 0.23
    width_um: float = 12.0
    axis_offset_px: float = 1.3  # the axis below the image's middle row at x = 0
    tilt: float = 0.004
    line: float = 0.0
    line_px: float = 1.3
    outside: float = 1.0
    step_px: float = 0.6
    step_shape: str = "erf"  # or "tanh", "ramp" (linear over 4 step_px)
    line_shape: str = "gauss"  # or "lorentz"
    vignetting: float = 0.0
    gradient_x: float = 0.0
    flicker: float = 0.0
    bit_depth: int = 8
    mjpeg: bool = False
    level_e: float = 2000.0  # photo-electrons of the unobstructed background
    read_noise_e: float = 8.0
    n_tracers: int = 12
    tracers_everywhere: bool = False  # beads on a slide: no channel, things move anywhere
    cells: int = 0
    cell_axes_px: tuple = (14.0, 16.0)  # semi-axes (x, y) of the dark ellipses
    walls: bool = True

    @property
    def width_px(self):
        return self.width_um / self.um_per_px

    @property
    def top(self):
        """True row of the top wall at x = 0."""
        return (self.rows - 1) / 2 + self.axis_offset_px - self.width_px / 2

    @property
    def bottom(self):
        return (self.rows - 1) / 2 + self.axis_offset_px + self.width_px / 2

    def rows_at(self, x):
        return self.top + self.tilt * x, self.bottom + self.tilt * x


def background_image(s, os=8):
    """Relative background (1 inside, away from the walls) before illumination."""
    fy = (np.arange(s.rows * os) + 0.5) / os - 0.5
    x = np.arange(s.cols)
    if not s.walls:
        return np.ones((s.rows, s.cols))
    yt, yb = s.rows_at(x)
    d = np.maximum(yt[None, :] - fy[:, None], fy[:, None] - yb[None, :])  # > 0 outside
    near = np.minimum(np.abs(fy[:, None] - yt[None, :]), np.abs(fy[:, None] - yb[None, :]))
    if s.step_shape == "erf":
        rise = ndtr(d / s.step_px)
    elif s.step_shape == "tanh":
        rise = 0.5 * (1 + np.tanh(d / s.step_px))
    else:
        rise = np.clip(0.5 + d / (4 * s.step_px), 0, 1)
    level = 1.0 + (s.outside - 1.0) * rise
    shape = (np.exp(-0.5 * (near / s.line_px) ** 2) if s.line_shape == "gauss"
             else 1.0 / (1.0 + (near / s.line_px) ** 2))
    b = level * (1.0 - s.line * shape)
    return b.reshape(s.rows, os, s.cols).mean(axis=1)


def illumination(s):
    yy = (np.arange(s.rows) - (s.rows - 1) / 2) / ((s.cols - 1) / 2)
    xx = (np.arange(s.cols) - (s.cols - 1) / 2) / ((s.cols - 1) / 2)
    r2 = yy[:, None] ** 2 + xx[None, :] ** 2
    r2c = ((s.rows - 1) / (s.cols - 1)) ** 2 + 1.0
    # cos^4-like fall-off, scaled to 1 - vignetting at the corners
    v = (1 + r2) ** -2
    vc = (1 + r2c) ** -2
    vig = 1.0 - s.vignetting * (1 - v) / (1 - vc)
    grad = 1.0 + s.gradient_x * (np.arange(s.cols) / (s.cols - 1) - 0.5)
    return vig * grad[None, :]


def frames(s, n_frames=60, seed=0):
    """(T, M, N) frames of the scene (uint8 or uint16)."""
    rng = np.random.default_rng(seed)
    base = background_image(s) * illumination(s) * s.level_e
    yy, xx = np.mgrid[0:s.rows, 0:s.cols].astype(float)
    n = s.n_tracers
    if s.tracers_everywhere:
        ty = rng.uniform(0, s.rows - 1, n)
    else:
        ty = rng.uniform(s.top + 0.5, s.bottom - 0.5, n)
    tx = rng.uniform(0, s.cols, n)
    half = s.width_px / 2
    u = 3.0 * (1 - ((ty - (s.top + half)) / half) ** 2)  # px/frame, Poiseuille
    if s.tracers_everywhere:
        u = np.zeros(n)
    cx = rng.uniform(-40, s.cols, s.cells)
    phase = rng.uniform(0, 2 * np.pi)
    gain = 0.6 * (2**s.bit_depth - 1) / s.level_e
    offset = 100.0 if s.bit_depth == 16 else 0.0
    out = []
    for k in range(n_frames):
        if s.tracers_everywhere:
            tx = tx + rng.normal(0, 0.7, n)
            ty = np.clip(ty + rng.normal(0, 0.7, n), 0, s.rows - 1)
        x = (tx + u * k) % (s.cols + 10) - 5
        if not s.tracers_everywhere and k:
            # a tracer leaving on the right comes back on another streamline (inflow)
            wrapped = x < (tx + u * (k - 1)) % (s.cols + 10) - 5
            ty = np.where(wrapped, rng.uniform(s.top + 0.5, s.bottom - 0.5, n), ty)
            u = 3.0 * (1 - ((ty - (s.top + half)) / half) ** 2)
        c = np.zeros((s.rows, s.cols))
        tilt = 0.0 if s.tracers_everywhere else s.tilt  # the streamlines follow the channel
        for xi, yi in zip(x, ty + tilt * x):
            sl = (slice(max(int(yi) - 5, 0), int(yi) + 6), slice(max(int(xi) - 5, 0), max(int(xi) + 6, 0)))
            c[sl] += 0.5 * np.exp(-((xx[sl] - xi) ** 2 + (yy[sl] - yi) ** 2) / 2.0)
        for ci in cx:
            xc = (ci + 2.0 * k) % (s.cols + 60) - 30
            yc = s.top + half + s.tilt * xc
            ax, ay = s.cell_axes_px
            c += 0.35 * (((xx - xc) / ax) ** 2 + ((yy - yc) / ay) ** 2 <= 1)
        mu = base * np.clip(1 - c, 0.05, 1) * (1 + s.flicker * np.sin(2 * np.pi * k / 90 * 10 + phase))
        e = rng.poisson(mu) + rng.normal(0, s.read_noise_e, mu.shape)
        adu = np.clip(np.rint(e * gain + offset), 0, 2**s.bit_depth - 1)
        f = adu.astype(np.uint8 if s.bit_depth == 8 else np.uint16)
        if s.mjpeg:
            ok, buf = cv2.imencode(".jpg", f, [cv2.IMWRITE_JPEG_QUALITY, 60])
            f = cv2.imdecode(buf, cv2.IMREAD_GRAYSCALE)
        out.append(f)
    return np.array(out)


def wall_error(walls, s):
    """Largest error (px) of either wall's row, at the first and the last column."""
    err = 0.0
    for x in (0.0, s.cols - 1.0):
        t, b = s.rows_at(x)
        err = max(err, abs(walls.top[0] + walls.top[1] * x - t), abs(walls.bottom[0] + walls.bottom[1] * x - b))
    return err


# the appearance matrix: name -> scene
CASES = {
    "dark line": WallScene(line=0.5),
    "bright halo": WallScene(line=-0.3),
    "step, darker outside": WallScene(outside=0.7),
    "step, brighter outside": WallScene(outside=1.3),
    "weak step (8 %)": WallScene(outside=0.92),
    "soft step (blur 2 px)": WallScene(outside=0.7, step_px=2.0),
    "wide dark line (3 px)": WallScene(line=0.4, line_px=3.0),
    "dark line + darker step": WallScene(line=0.55, outside=0.85),
    "dark line + brighter step": WallScene(line=0.4, outside=1.25),
    "bright halo + darker step": WallScene(line=-0.3, outside=0.75),
    "step + vignetting 20 %": WallScene(outside=0.8, vignetting=0.2),
    "line + vignetting 20 %": WallScene(line=0.4, vignetting=0.2),
    "step + gradient along x 30 %": WallScene(outside=0.75, gradient_x=0.3),
    "line + flicker 5 %": WallScene(line=0.4, flicker=0.05),
    "step + flicker 5 % + vignetting 15 %": WallScene(outside=0.75, flicker=0.05, vignetting=0.15),
    "step, 16-bit": WallScene(outside=0.7, bit_depth=16, level_e=20000.0),
    "halo, 16-bit": WallScene(line=-0.25, bit_depth=16, level_e=20000.0),
    "step, MJPEG": WallScene(outside=0.7, mjpeg=True),
    "halo, MJPEG": WallScene(line=-0.3, mjpeg=True),
    "line + step, MJPEG": WallScene(line=0.5, outside=0.85, mjpeg=True),
    "step, tilted 2 deg": WallScene(outside=0.7, tilt=0.035),
    "tanh step (1.5 px)": WallScene(outside=0.7, step_shape="tanh", step_px=1.5),
    "ramp step (6 px)": WallScene(outside=0.75, step_shape="ramp", step_px=1.5),
    "Lorentzian dark line": WallScene(line=0.4, line_shape="lorentz", line_px=1.5),
    "Lorentzian halo + tanh step": WallScene(line=-0.3, line_shape="lorentz", outside=0.8, step_shape="tanh",
                                             step_px=1.0),
}
