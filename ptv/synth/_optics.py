"""Microscope and camera models for synthetic videos, and the pure image-forming parts.

Pure numerics: arrays in, arrays out.  Intensities are expected photo-electrons per
pixel until :func:`digitize` turns them into camera counts.

Image model of one frame (bright field)::

    mu = background_e * B(y) * V(x, y) * f(t) * prod_cells (1 - C_cell) * (1 - D_tracers)

``B`` is the background across the image rows (by default the channel walls are dark
lines at y = +-width/2, the PDMS outside a slightly different grey; see
``Optics.wall_style`` for the other looks), ``V`` the static illumination (optional
vignetting and a gradient along x), ``f`` the lamp over time (optional flicker, jitter
and drift), ``C_cell`` the cell contrast (by default a grey body from the projected
thickness and a dark rim at the outline; see ``Optics.cell_style``), ``D_tracers``
the sum of the tracers' pixel-integrated spots (Gaussian, or with defocus rings: see
``Optics.tracer_style``).  In fluorescence the tracers add light to a dim background
and cells only shade it weakly.  Recorded values are ``Poisson(mu) + Normal(0,
read_noise)``, times the gain, plus the offset, rounded and clipped to the ADC's range
(``Camera.adc_bits``) in a container of ``Camera.bit_depth`` bits.

The spot of a tracer at defocus ``dz`` has the width
``sigma(dz) = sigma0 * sqrt(1 + (dz / z_defocus)^2)`` and keeps its integrated
signal, so its peak dims as ``(sigma0 / sigma)^2`` (a Gaussian stand-in for the
defocused point-spread function, which in reality develops rings).
"""

import dataclasses
import math

import numpy as np
from scipy import ndimage
from scipy.special import ndtr

from ptv.errors import InputError

__all__ = ["Optics", "Camera", "background_rows", "spot_sigma_px", "add_spots", "digitize",
           "vignetting_map", "illumination_map", "lamp_factor", "ring_spots", "add_rings",
           "WALL_STYLES", "CELL_STYLES", "TRACER_STYLES", "CAMERA_PRESETS"]

_MODES = ("bright_field", "fluorescence")
WALL_STYLES = ("line", "halo", "step", "none")
CELL_STYLES = ("filled", "rim", "halo", "low", "section")
TRACER_STYLES = ("gaussian", "rings")
_WALL_WIDTH_UM = 0.3  # Gaussian sigma of the wall line and of the blur of a step (um)
_HALO_WIDTH_UM = 0.45  # Gaussian sigma of the bright band of wall_style "halo" (um)


def _check_positive(owner, name, value, *, allow_none=False, allow_zero=False):
    if value is None and allow_none:
        return
    ok = value is not None and np.isfinite(value) and (value >= 0 if allow_zero else value > 0)
    if not ok:
        raise InputError(f"{owner}.{name} must be {'non-negative' if allow_zero else 'positive'}, not {value!r}")


@dataclasses.dataclass(frozen=True)
class Optics:
    """The microscope: magnification, imaging mode, point-spread function, contrasts.

    Parameters
    ----------
    magnification : float
        Objective magnification (60x oil in the reference study); with the camera's
        pixel pitch it sets ``um_per_px = camera.pixel_um / magnification``.
    numerical_aperture : float
        NA of the objective (1.25).
    wavelength_um : float
        Mean illumination or emission wavelength (um).
    mode : {"bright_field", "fluorescence"}
        Bright field: tracers darker than the background; fluorescence: brighter.
    focus_z_um : float
        Height of the focal plane (um, 0 = channel mid-plane).
    psf_sigma_um : float or None
        In-focus spot width (Gaussian sigma, um); None: ``0.21 lambda / NA`` combined in
        quadrature with the image of a 250 nm bead (sigma d/4).
    defocus_um : float
        Defocus at which the spot width has grown by sqrt(2) (um).
    depth_of_field_um : float
        Full depth of field: tracers within half of it from the focal plane are "in
        focus" in the ground truth (um).
    tracer_diameter_um : float
        Bead diameter (um): 0.25 in the reference study.
    tracer_contrast : float
        Peak contrast of an in-focus tracer relative to the background (0-1).
    cell_contrast : float
        Darkening of a thick cell body (0-1).
    rim_contrast : float
        Extra darkening along the cell outline (0-1).
    wall_contrast : float
        Depth of the dark channel-wall lines (0-1).
    outside_level : float
        Background beyond the walls relative to the channel interior: < 1 for PDMS
        darker than the plasma, > 1 for brighter PDMS (bright field).
    vignetting : float
        Relative fall-off of the illumination towards the image corners (0: none;
        real objectives and relay optics: up to 0.2).
    flicker : float
        Relative amplitude of a sinusoidal lamp flicker at ``flicker_hz``, one global
        factor per frame (0: none; halogen or LED lamps on mains: up to 0.05).
    fluorescence_background : float
        Background in fluorescence relative to ``camera.background_e``.
    wall_style : {"line", "halo", "step", "none"}
        How the channel walls look (the walls are always at y = +-width/2):

        * ``"line"`` (default): a dark refraction line of depth ``wall_contrast``
          (Gaussian, sigma 0.3 um) with a faint bright halo just inside, the PDMS
          beyond at ``outside_level`` (bright field with the wall's edge in focus;
          with ``outside_level`` far from 1 it is a line on a step);
        * ``"halo"``: a bright band of relative height ``wall_contrast / 2``
          (sigma 0.45 um) centred on the wall, the PDMS at ``outside_level``
          (slightly defocused walls, phase-like refraction);
        * ``"step"``: no line; the background steps from 1 to ``outside_level``
          at the wall, blurred over 0.3 um (bright field with the PDMS darker or
          brighter than the plasma, the common low-magnification look);
        * ``"none"``: a uniform background, no wall drawn (walls out of view: the
          frame lies inside a wider channel; frames may then have fewer rows than
          the channel is wide).
    gradient_x : float
        Linear illumination gradient along x: the lamp is ``1 + gradient_x / 2`` at
        the last column and ``1 - gradient_x / 2`` at the first (0: none; an
        off-centre or tilted condenser; |gradient_x| < 1).
    drift : float
        Slow drift of the lamp over the video: the illumination changes linearly by
        this fraction from the first frame (1) to the last (1 + drift) (0: none;
        a lamp warming up or an auto-exposure; |drift| <= 0.5).
    flicker_hz : float
        Frequency of the flicker (Hz): 100 for lamps on 50 Hz mains, 120 on 60 Hz.
    flicker_jitter : float
        Random frame-to-frame illumination jitter (relative rms, Gaussian, independent
        per frame; 0: none; exposure-time jitter of high-speed cameras, PWM LEDs).
    cell_style : {"filled", "rim", "halo", "low", "section"}
        How the cells look (their geometry, hence the ground truth, never changes):

        * ``"filled"`` (default): a grey body darkened by ``cell_contrast`` with the
          projected thickness and a dark rim of ``rim_contrast`` at the outline
          (bright field, absorbing haemoglobin, e.g. blue-filtered illumination);
        * ``"rim"``: the dark rim only, the body at the background level (bright field
          in white light: the cell is seen by its refracting edge);
        * ``"halo"``: a darker body without a rim, surrounded by a bright halo of
          relative height ``rim_contrast`` 0.5 um outside the outline (phase-like
          contrast, slightly defocused);
        * ``"low"``: as "filled" at a third of ``cell_contrast`` and ``rim_contrast``
          (weak absorption, green or red light);
        * ``"section"``: shallow depth of field: the part of the body within
          ``depth_of_field_um / 2`` of the focal plane is dark (``cell_contrast +
          rim_contrast``), the rest faint (0.3 ``cell_contrast``) and more blurred
          (a high-NA objective focused on the channel mid-plane).
    tracer_style : {"gaussian", "rings"}
        How a tracer's image changes with defocus dz = z - focus:

        * ``"gaussian"`` (default): a Gaussian that widens as ``sigma(dz)`` and keeps
          its integral;
        * ``"rings"``: defocus rings, a stand-in for the bright-field image of a small
          phase object: in focus the same dark Gaussian; with growing defocus a ring of
          radius ``ring_slope |dz|`` and peak ``tracer_contrast / 2 * sigma0 /
          sigma(dz) * min(1, |dz| / defocus_um)`` forms around the core; above the
          focal plane (dz > 0) the centre stays dark and the ring is bright, below it
          (dz < 0) the centre turns bright through focus (``cos(pi min(1, |dz| /
          defocus_um))``) and the ring is dark, as in the bright-field recordings of
          colloids (``shared/data/brightfield-rings``: bright centre, dark ring about
          14 px across).  In fluorescence the ring is bright on both sides.
    ring_slope : float
        Growth of the ring radius with defocus (um per um; 0.5: the half-angle of an
        illumination cone of condenser NA about 0.6 in water).
    """

    magnification: float = 60.0
    numerical_aperture: float = 1.25
    wavelength_um: float = 0.55
    mode: str = "bright_field"
    focus_z_um: float = 0.0
    psf_sigma_um: float | None = None
    defocus_um: float = 2.5
    depth_of_field_um: float = 1.0
    tracer_diameter_um: float = 0.25
    tracer_contrast: float = 0.6
    cell_contrast: float = 0.30
    rim_contrast: float = 0.45
    wall_contrast: float = 0.55
    outside_level: float = 0.85
    vignetting: float = 0.0
    flicker: float = 0.0
    fluorescence_background: float = 0.05
    wall_style: str = "line"
    gradient_x: float = 0.0
    drift: float = 0.0
    flicker_hz: float = 100.0
    flicker_jitter: float = 0.0
    cell_style: str = "filled"
    tracer_style: str = "gaussian"
    ring_slope: float = 0.5

    def __post_init__(self):
        if self.mode not in _MODES:
            raise InputError(f"Optics.mode must be one of {_MODES}, not {self.mode!r}")
        for name, allowed in (("wall_style", WALL_STYLES), ("cell_style", CELL_STYLES),
                              ("tracer_style", TRACER_STYLES)):
            if getattr(self, name) not in allowed:
                raise InputError(f"Optics.{name} must be one of {allowed}, not {getattr(self, name)!r}")
        if not (np.isfinite(self.gradient_x) and abs(self.gradient_x) < 1):
            raise InputError(f"Optics.gradient_x must lie in (-1, 1), not {self.gradient_x!r}")
        if not (np.isfinite(self.drift) and abs(self.drift) <= 0.5):
            raise InputError(f"Optics.drift must lie in [-0.5, 0.5], not {self.drift!r}")
        if not (np.isfinite(self.flicker_jitter) and 0 <= self.flicker_jitter <= 0.2):
            raise InputError(f"Optics.flicker_jitter must lie in [0, 0.2], not {self.flicker_jitter!r}")
        for name in ("magnification", "numerical_aperture", "wavelength_um", "defocus_um",
                     "depth_of_field_um", "tracer_diameter_um", "outside_level", "flicker_hz", "ring_slope"):
            _check_positive("Optics", name, getattr(self, name))
        _check_positive("Optics", "psf_sigma_um", self.psf_sigma_um, allow_none=True)
        for name in ("tracer_contrast", "cell_contrast", "rim_contrast", "wall_contrast",
                     "vignetting", "flicker", "fluorescence_background"):
            value = getattr(self, name)
            if not (np.isfinite(value) and 0 <= value <= 1):
                raise InputError(f"Optics.{name} must lie in [0, 1], not {value!r}")
        if not np.isfinite(self.focus_z_um):
            raise InputError(f"Optics.focus_z_um must be finite, not {self.focus_z_um!r}")

    @property
    def sigma0_um(self):
        """In-focus spot sigma (um)."""
        if self.psf_sigma_um is not None:
            return float(self.psf_sigma_um)
        return float(np.hypot(0.21 * self.wavelength_um / self.numerical_aperture, self.tracer_diameter_um / 4))

    @property
    def polarity(self):
        """"dark" in bright field, "bright" in fluorescence (the Acquisition field)."""
        return "dark" if self.mode == "bright_field" else "bright"

    def to_dict(self):
        """Plain dict, with the derived in-focus sigma (for the sidecar)."""
        d = dataclasses.asdict(self)
        d["psf_sigma_um"] = self.sigma0_um
        return d


@dataclasses.dataclass(frozen=True)
class Camera:
    """The high-speed camera: pixel pitch, frame rate, exposure, noise, bit depth.

    Parameters
    ----------
    pixel_um : float
        Sensor pixel pitch (um); 13.7 um behind a 60x objective gives 0.228 um/px.
    fps : float
        Acquisition frame rate (frames/s).
    exposure_s : float or None
        Exposure per frame (s); None: half the frame interval.  Tracers and cells are
        integrated over it (motion blur).
    bit_depth : {8, 16}
        Output sample size (the container: uint8 or uint16).
    background_e : float
        Mean photo-electrons per pixel of the unobstructed bright-field background.
    gain_adu_per_e : float or None
        Counts per electron; None: the background lands at ``full_scale_fraction``
        of the ADC's range above the offset.
    offset_adu : float
        Bias added to every pixel (counts); sCMOS cameras use about 100 so that the
        read noise of dark pixels is not clipped at 0.
    read_noise_e : float
        Gaussian read noise (electrons, rms).
    exact_poisson : bool
        Draw the shot noise from the Poisson distribution everywhere.  False (the
        default) draws it as ``Normal(mu, mu)`` where ``mu >= 1000`` electrons, which
        differs from Poisson by a skewness of ``mu^-1/2 < 0.03`` and is 5 times faster;
        darker pixels are always Poisson.
    adc_bits : int or None
        Resolution of the analogue-to-digital converter (8-16, at most ``bit_depth``):
        values clip at ``2**adc_bits - 1`` (saturation) and are stored in the
        ``bit_depth`` container, e.g. 12-bit data in 16-bit TIFFs as high-speed and
        many sCMOS cameras write them.  None: ``bit_depth``.
    full_scale_fraction : float
        With ``gain_adu_per_e`` None: where the unobstructed background lands,
        ``offset + full_scale_fraction * (2**adc_bits - 1)`` counts.  0.6 (the
        default) leaves head-room; near or above 1 the background is close to full
        scale and everything brighter (halos, bright PDMS, lamp flicker, the noise
        itself) clips: an over-exposed recording.  (0, 2].

    See :meth:`Camera.preset` for sCMOS-like and high-speed 12-bit cameras.
    """

    pixel_um: float = 13.7
    fps: float = 9000.0
    exposure_s: float | None = None
    bit_depth: int = 8
    background_e: float = 2000.0
    gain_adu_per_e: float | None = None
    offset_adu: float = 0.0
    read_noise_e: float = 8.0
    exact_poisson: bool = False
    adc_bits: int | None = None
    full_scale_fraction: float = 0.6

    def __post_init__(self):
        for name in ("pixel_um", "fps", "background_e"):
            _check_positive("Camera", name, getattr(self, name))
        _check_positive("Camera", "exposure_s", self.exposure_s, allow_none=True)
        _check_positive("Camera", "gain_adu_per_e", self.gain_adu_per_e, allow_none=True)
        _check_positive("Camera", "read_noise_e", self.read_noise_e, allow_zero=True)
        _check_positive("Camera", "offset_adu", self.offset_adu, allow_zero=True)
        if self.bit_depth not in (8, 16):
            raise InputError(f"Camera.bit_depth must be 8 or 16, not {self.bit_depth!r}")
        if self.adc_bits is not None and not (isinstance(self.adc_bits, (int, np.integer))
                                              and 8 <= self.adc_bits <= self.bit_depth):
            raise InputError(f"Camera.adc_bits must be an integer from 8 to bit_depth ({self.bit_depth}), "
                             f"not {self.adc_bits!r}")
        if not (np.isfinite(self.full_scale_fraction) and 0 < self.full_scale_fraction <= 2):
            raise InputError(f"Camera.full_scale_fraction must lie in (0, 2], not {self.full_scale_fraction!r}")
        if self.offset_adu >= self.top:
            raise InputError(f"Camera.offset_adu ({self.offset_adu}) must be below full scale ({self.top})")
        if self.exposure_s is not None and self.exposure_s > 1.0 / self.fps:
            raise InputError(f"Camera.exposure_s ({self.exposure_s} s) exceeds the frame interval 1/fps")

    @property
    def exposure(self):
        """Exposure time (s)."""
        return 0.5 / self.fps if self.exposure_s is None else float(self.exposure_s)

    @property
    def dtype(self):
        return np.dtype(np.uint8 if self.bit_depth == 8 else np.uint16)

    @property
    def top(self):
        """Largest recorded count (the ADC's full scale, ``2**adc_bits - 1``)."""
        return 2 ** (self.bit_depth if self.adc_bits is None else int(self.adc_bits)) - 1

    @property
    def gain(self):
        """Counts per electron."""
        if self.gain_adu_per_e is not None:
            return float(self.gain_adu_per_e)
        return self.full_scale_fraction * self.top / self.background_e

    @classmethod
    def preset(cls, name, **changes):
        """A camera of a common kind, with ``changes`` applied.

        Parameters
        ----------
        name : {"8bit", "scmos", "highspeed12"}
            * ``"8bit"``: the default (8-bit, no offset, 8 e- read noise: an 8-bit
              export of a high-speed camera);
            * ``"scmos"``: 16-bit sCMOS (Hamamatsu ORCA-Flash / Andor Zyla class):
              offset 100 ADU, read noise 1.6 e-, gain 2.17 ADU/e- (0.46 e-/ADU), the
              full 16-bit range;
            * ``"highspeed12"``: 12-bit data in a 16-bit container (Phantom / Photron
              class): offset 64 ADU, read noise 20 e-, the background at 60 % of the
              12-bit range.
        **changes
            Field values that replace the preset's.
        """
        if name not in CAMERA_PRESETS:
            raise InputError(f"camera preset must be one of {tuple(CAMERA_PRESETS)}, not {name!r}")
        return cls(**{**CAMERA_PRESETS[name], **changes})

    def to_dict(self):
        """Plain dict, with the derived exposure and gain (for the sidecar)."""
        d = dataclasses.asdict(self)
        d["exposure_s"] = self.exposure
        d["gain_adu_per_e"] = self.gain
        return d


CAMERA_PRESETS = {
    "8bit": {},
    "scmos": {"bit_depth": 16, "offset_adu": 100.0, "read_noise_e": 1.6, "gain_adu_per_e": 2.17},
    "highspeed12": {"bit_depth": 16, "adc_bits": 12, "offset_adu": 64.0, "read_noise_e": 20.0},
}


def background_rows(n_rows, *, y_axis_px, um_per_px, width_um, optics, oversample=8):
    """Relative bright-field background of each image row, integrated over the pixel.

    Parameters
    ----------
    n_rows : int
        Image height (px).
    y_axis_px : float
        Row of the channel axis.
    um_per_px : float
    width_um : float
        Channel width (um); the walls are at y = +-width/2.
    optics : Optics
        ``wall_style``, ``wall_contrast`` and ``outside_level`` set the look.

    Returns
    -------
    b : (n_rows,) ndarray
        ``"line"``: 1 inside the channel, ``outside_level`` beyond the walls, with a
        dark line of depth ``wall_contrast`` (Gaussian, sigma 0.3 um) at each wall and
        a faint bright halo just inside it; ``"halo"``: a bright band of height
        ``wall_contrast / 2`` (sigma 0.45 um) centred on each wall over the same step;
        ``"step"``: the step alone, blurred over 0.3 um; ``"none"``: ones.
    """
    style = optics.wall_style
    if style == "none":
        return np.ones(n_rows)
    sub = (np.arange(n_rows * oversample) + 0.5) / oversample - 0.5
    y = (sub - y_axis_px) * um_per_px
    d = np.abs(y) - width_um / 2.0  # > 0 outside the channel
    if style == "line":
        level = np.where(d > 0, optics.outside_level, 1.0)
        line = optics.wall_contrast * np.exp(-0.5 * (d / _WALL_WIDTH_UM) ** 2)
        halo = 0.08 * optics.wall_contrast * np.exp(-0.5 * ((d + 0.9) / 0.35) ** 2)
        b = level * (1.0 - line + halo)
    else:
        level = 1.0 + (optics.outside_level - 1.0) * ndtr(d / _WALL_WIDTH_UM)
        b = level
        if style == "halo":
            b = level * (1.0 + 0.5 * optics.wall_contrast * np.exp(-0.5 * (d / _HALO_WIDTH_UM) ** 2))
    return b.reshape(n_rows, oversample).mean(axis=1)


def vignetting_map(shape, amount):
    """Illumination fall-off ``1 - amount * r^2`` (r = 1 at the image corners)."""
    rows, cols = shape
    yy = (np.arange(rows) - (rows - 1) / 2) / max((rows - 1) / 2, 1)
    xx = (np.arange(cols) - (cols - 1) / 2) / max((cols - 1) / 2, 1)
    r2 = (yy[:, None] ** 2 + xx[None, :] ** 2) / 2.0
    return 1.0 - amount * r2


def illumination_map(shape, optics):
    """Static illumination of the field: vignetting times the gradient along x.

    Returns 1.0 (a scalar) when neither is set, else a ``shape`` array.  The
    gradient is ``1 + gradient_x * (x / (cols - 1) - 1/2)``.
    """
    m = 1.0
    if optics.vignetting:
        m = vignetting_map(shape, optics.vignetting)
    if optics.gradient_x:
        cols = shape[1]
        g = 1.0 + optics.gradient_x * (np.arange(cols) / max(cols - 1, 1) - 0.5)
        m = m * np.broadcast_to(g[None, :], shape)
    return m


def lamp_factor(k, n_frames, optics, *, phase, jitter=0.0):
    """Global illumination of frame ``k`` (of ``n_frames``): flicker, jitter and drift.

    ``(1 + flicker sin(2 pi flicker_hz t + phase)) (1 + jitter) (1 + drift k / (n - 1))``
    with ``t = k / fps`` supplied by the caller through ``phase`` (the caller passes
    the phase at this frame); ``jitter`` is this frame's draw of the random jitter.
    """
    f = 1.0 + optics.flicker * math.sin(phase)
    if jitter:
        f *= 1.0 + jitter
    if optics.drift:
        f *= 1.0 + optics.drift * k / max(n_frames - 1, 1)
    return f


def spot_sigma_px(dz_um, optics, um_per_px):
    """Spot sigma (px) at defocus ``dz_um`` (array)."""
    dz = np.asarray(dz_um, dtype=float)
    return optics.sigma0_um * np.sqrt(1.0 + (dz / optics.defocus_um) ** 2) / um_per_px


def add_spots(image, x_px, y_px, sigma_px, mass):
    """Add pixel-integrated Gaussian spots to ``image`` in place (vectorized).

    Parameters
    ----------
    image : (M, N) float ndarray
        Accumulator (modified in place; the caller owns it).
    x_px, y_px : (n,) ndarray
        Spot centres (px; x = column, y = row; pixel centres at integers).
    sigma_px : (n,) ndarray
        Gaussian sigma of each spot (px).
    mass : (n,) ndarray
        Integral of each spot over the plane (units of ``image`` times px^2).

    Notes
    -----
    Each spot is evaluated on a square patch of half-width ``ceil(4 sigma_max)`` with
    exact pixel integrals (differences of the normal CDF), and all patches are
    accumulated with one ``bincount``; the Gaussian beyond 4 sigma (6e-5 of the mass)
    is dropped.
    """
    x = np.asarray(x_px, float)
    if x.size == 0:
        return image
    y = np.asarray(y_px, float)
    s = np.asarray(sigma_px, float)
    m = np.asarray(mass, float)
    rows, cols = image.shape
    h = int(np.ceil(4.0 * s.max()))
    off = np.arange(-h, h + 1)
    cx = np.floor(x + 0.5).astype(int)
    cy = np.floor(y + 0.5).astype(int)
    jx = cx[:, None] + off[None, :]
    iy = cy[:, None] + off[None, :]
    ex = ndtr((jx + 0.5 - x[:, None]) / s[:, None]) - ndtr((jx - 0.5 - x[:, None]) / s[:, None])
    ey = ndtr((iy + 0.5 - y[:, None]) / s[:, None]) - ndtr((iy - 0.5 - y[:, None]) / s[:, None])
    w = m[:, None, None] * ey[:, :, None] * ex[:, None, :]
    ii = np.broadcast_to(iy[:, :, None], w.shape)
    jj = np.broadcast_to(jx[:, None, :], w.shape)
    ok = (ii >= 0) & (ii < rows) & (jj >= 0) & (jj < cols)
    flat = ii[ok] * cols + jj[ok]
    image += np.bincount(flat, weights=w[ok], minlength=rows * cols).reshape(rows, cols)
    return image


def ring_spots(dz_um, optics, um_per_px):
    """Core factor and ring of each tracer's image for ``tracer_style="rings"``.

    Parameters
    ----------
    dz_um : (n,) ndarray
        Defocus ``z - focus`` (um).
    optics : Optics
    um_per_px : float

    Returns
    -------
    core : (n,) ndarray
        Factor on the Gaussian core's mass: 1 above focus; below focus (bright field)
        ``cos(pi min(1, |dz| / defocus_um))``, from dark through 0 to a bright centre.
        1 everywhere in fluorescence.
    radius_px, width_px : (n,) ndarray
        Ring radius ``ring_slope |dz|`` and Gaussian half-width ``sigma(dz)`` (px).
    peak : (n,) ndarray
        Ring height in the units of the spot image (positive darkens in bright
        field): ``-/+ tracer_contrast / 2 * sigma0 / sigma(dz) * min(1, |dz| /
        defocus_um)``, bright (negative) above focus, dark below; in fluorescence
        positive (bright) on both sides.
    """
    dz = np.asarray(dz_um, float)
    sig = spot_sigma_px(dz, optics, um_per_px)
    grow = np.minimum(1.0, np.abs(dz) / optics.defocus_um)
    height = 0.5 * optics.tracer_contrast * (optics.sigma0_um / um_per_px) / sig * grow
    if optics.mode == "bright_field":
        core = np.where(dz < 0, np.cos(np.pi * grow), 1.0)
        peak = np.where(dz < 0, height, -height)
    else:
        core = np.ones_like(dz)
        peak = height
    return core, optics.ring_slope * np.abs(dz) / um_per_px, sig, peak


def add_rings(image, x_px, y_px, radius_px, width_px, peak, *, subsample=4):
    """Add rings ``peak * exp(-(r - radius)^2 / (2 width^2))`` to ``image`` in place.

    Each ring is averaged over ``subsample x subsample`` points per pixel (a ring is
    not separable, so the pixel integral of :func:`add_spots` does not apply) on a
    patch of half-width ``ceil(radius + 4 width)``; rings are grouped by patch size so
    that small rings cost little.  Written out because no imaging library draws
    pixel-integrated anti-aliased annuli of sub-pixel width.
    """
    x = np.asarray(x_px, float)
    y = np.asarray(y_px, float)
    R = np.asarray(radius_px, float)
    w = np.asarray(width_px, float)
    a = np.asarray(peak, float)
    keep = a != 0
    if not keep.any():
        return image
    x, y, R, w, a = x[keep], y[keep], R[keep], w[keep], a[keep]
    rows, cols = image.shape
    q = int(subsample)
    sub = (np.arange(q) + 0.5) / q - 0.5
    h_all = np.ceil(R + 4.0 * w).astype(int)
    acc = np.zeros(rows * cols)
    for h in np.unique(h_all):
        sel = h_all == h
        off = np.arange(-h, h + 1)
        cx = np.floor(x[sel] + 0.5).astype(int)
        cy = np.floor(y[sel] + 0.5).astype(int)
        jx = cx[:, None] + off[None, :]  # (m, P)
        iy = cy[:, None] + off[None, :]
        dx = (jx[:, :, None] + sub[None, None, :]) - x[sel][:, None, None]  # (m, P, q)
        dy = (iy[:, :, None] + sub[None, None, :]) - y[sel][:, None, None]
        r = np.sqrt(dy[:, :, None, :, None] ** 2 + dx[:, None, :, None, :] ** 2)  # (m, P, P, q, q)
        ring = np.exp(-0.5 * ((r - R[sel][:, None, None, None, None]) / w[sel][:, None, None, None, None]) ** 2)
        v = a[sel][:, None, None] * ring.mean(axis=(3, 4))
        ii = np.broadcast_to(iy[:, :, None], v.shape)
        jj = np.broadcast_to(jx[:, None, :], v.shape)
        ok = (ii >= 0) & (ii < rows) & (jj >= 0) & (jj < cols)
        acc += np.bincount(ii[ok] * cols + jj[ok], weights=v[ok], minlength=rows * cols)
    image += acc.reshape(rows, cols)
    return image


def digitize(mu_e, camera, rng):
    """Camera counts from expected electrons: Poisson shot noise, read noise, gain, clipping.

    Parameters
    ----------
    mu_e : (M, N) ndarray
        Expected photo-electrons per pixel (clipped at 0).
    camera : Camera
    rng : numpy.random.Generator

    Returns
    -------
    frame : (M, N) ndarray of ``camera.dtype``
    """
    mu = np.clip(mu_e, 0.0, None)
    if camera.exact_poisson:
        e = rng.poisson(mu).astype(float)
        if camera.read_noise_e > 0:
            e += rng.normal(0.0, camera.read_noise_e, size=e.shape)
    else:
        # Shot and read noise in one Gaussian draw where the Poisson is near-Gaussian.
        e = mu + np.sqrt(mu + camera.read_noise_e**2) * rng.standard_normal(size=mu.shape)
        dark = mu < 1000.0
        if dark.any():
            e[dark] = rng.poisson(mu[dark]) + rng.normal(0.0, camera.read_noise_e, size=int(dark.sum())) \
                if camera.read_noise_e > 0 else rng.poisson(mu[dark])
    adu = np.rint(e * camera.gain + camera.offset_adu)
    return np.clip(adu, 0, camera.top).astype(camera.dtype)


def cell_contrast_template(thickness, *, fine_um, optics, blur_um, motion_um, section=None, centred_motion=False):
    """Contrast map of a cell from its projected thickness, blurred like the image.

    Parameters
    ----------
    thickness : (M, K) ndarray
        Thickness of the body along z (um) on a fine grid (rows: sub-rows in y,
        columns: fine x), pitch ``fine_um`` in both directions.
    fine_um : float
        Grid pitch (um).
    optics : Optics
        ``cell_style``, ``cell_contrast`` and ``rim_contrast`` set the look.
    blur_um : float
        Optical blur (Gaussian sigma, um).
    motion_um : float
        Length of the motion-blur box along x (um): the distance the cell travels
        during one exposure.
    section : (M, K) ndarray, optional
        Thickness of the body within ``depth_of_field_um / 2`` of the focal plane
        (um); needed by ``cell_style="section"``.
    centred_motion : bool
        The motion blur a box of the path's exact length centred on the mid-exposure
        position (:func:`motion_box`; the cells drawn from a mesh, whose flow is compared
        with the video at a tenth of a pixel); False: a box of the nearest whole number of
        samples, ``uniform_filter1d``, which lies half a sample (0.023 um at 0.228 um/px)
        downstream when that number is even (3.64 mm/s at 9000 fps: 4 samples; 2.83 mm/s:
        3, centred).  The parametric cells keep it: the bundled sample videos
        (``sample_videos/make_samples.py``, compared bit for bit by
        ``tests/test_synth_render.py``) are drawn with it.

    Returns
    -------
    contrast : (M, K) ndarray
        Fraction of the light removed (at most 0.95; negative where a bright halo
        adds light, down to -0.9).
    """
    t = np.asarray(thickness, float)
    mask = t > 0
    style = optics.cell_style
    k = 1.0 / 3.0 if style == "low" else 1.0
    body = k * optics.cell_contrast * (1.0 - np.exp(-t / 4.0))
    if mask.any():
        d_in = ndimage.distance_transform_edt(mask)
        d_out = ndimage.distance_transform_edt(~mask)
        d_edge = np.where(mask, d_in - 0.5, d_out - 0.5) * fine_um
        rim = k * optics.rim_contrast * np.exp(-0.5 * (d_edge / 0.25) ** 2)
    else:  # pragma: no cover - an empty body is rejected earlier
        d_edge = np.full_like(t, np.inf)
        rim = np.zeros_like(t)
    if style in ("filled", "low"):
        c = np.clip(body + rim, 0.0, 0.95)
    elif style == "rim":
        c = np.clip(rim, 0.0, 0.95)
    elif style == "halo":
        # a bright band 0.5 um outside the outline (sigma 0.35 um), the body darker
        halo = optics.rim_contrast * np.exp(-0.5 * ((d_edge - 0.5) / 0.35) ** 2) * ~mask
        c = np.clip(body - halo, -0.9, 0.95)
    else:  # "section"
        if section is None:
            raise InputError("cell_style 'section' needs the in-focus section of the body")
        sec = np.asarray(section, float)
        dark = min(0.95, optics.cell_contrast + optics.rim_contrast) * np.clip(sec / optics.depth_of_field_um, 0, 1)
        faint = ndimage.gaussian_filter(0.3 * body, max(0.6, blur_um) / fine_um, mode="constant")
        c = np.clip(faint + dark, 0.0, 0.95)
    c = ndimage.gaussian_filter(c, blur_um / fine_um, mode="constant")
    if centred_motion:
        box = motion_box(motion_um / fine_um)
        if box.size > 1:
            c = ndimage.correlate1d(c, box, axis=1, mode="constant")
        return c
    n = int(round(motion_um / fine_um))
    if n > 1:
        c = ndimage.uniform_filter1d(c, n, axis=1, mode="constant")
    return c


def motion_box(length):
    """Weights of a box ``length`` samples long centred on a sample (odd size, symmetric).

    The exposure's motion blur: the cell is seen at every position of its path during
    the exposure, centred on the mid-exposure one (the frame's time).  The end samples
    take the box's fraction that covers them.  (A box of a whole number of samples,
    ``uniform_filter1d(c, n)``, is shifted by half a sample when n is even and n / length
    long: at 3.64 mm/s and 9000 fps the 0.20 um path was 4 samples of 0.046 um, the
    cells drawn 0.023 um downstream of where the frame's time has them.)
    """
    L = float(length)
    if not L > 1.0:
        return np.ones(1)
    half = 0.5 * L
    K = int(np.ceil(half - 0.5))
    k = np.arange(-K, K + 1, dtype=float)
    w = np.clip(np.minimum(k + 0.5, half) - np.maximum(k - 0.5, -half), 0.0, None)
    return w / w.sum()
