"""Frames rendered with numpy alone (not ptv.synth): Gaussian spots and Airy-like rings on
a structured background, through a camera with a known gain, offset, read noise,
bit depth and saturation. Ground truth for the noise-model and locator tests."""

import numpy as np
from scipy.special import erf


def background_image(shape, level, *, vignetting=0.4, gradient=0.3):
    """A smooth background (photo-electrons per px): vignetting and a gradient along x, so
    that the pixels span a range of levels (the photon-transfer curve needs one)."""
    h, w = shape
    y, x = np.mgrid[0:h, 0:w]
    # vignetting about the centre, on the scale of the larger side (a field of view wider
    # than high: the gradient across a spot stays a few % of its noise, as on a camera)
    r2 = (((x - w / 2) ** 2 + (y - h / 2) ** 2) / (max(h, w) / 2) ** 2)
    return level * (1.0 - vignetting * r2 / 2.0) * (1.0 - gradient * x / w)


def spots_image(shape, xy, photons, sigma, *, sign=1.0):
    """Pixel-integrated Gaussian spots (photo-electrons), ``sign`` -1: light removed."""
    h, w = shape
    out = np.zeros(shape)
    r = int(np.ceil(4 * sigma)) + 1
    for (x, y), n in zip(xy, np.broadcast_to(photons, len(xy))):
        x0, y0 = int(round(x)), int(round(y))
        ys = np.arange(max(0, y0 - r), min(h, y0 + r + 1))
        xs = np.arange(max(0, x0 - r), min(w, x0 + r + 1))
        s = np.sqrt(2) * sigma
        ex = 0.5 * (erf((xs + 0.5 - x) / s) - erf((xs - 0.5 - x) / s))
        ey = 0.5 * (erf((ys + 0.5 - y) / s) - erf((ys - 0.5 - y) / s))
        out[np.ix_(ys, xs)] += sign * n * np.outer(ey, ex)
    return out


def ring_image(shape, xy, *, radius, width, depth, centre=0.0, oversample=4):
    """Airy/defocus-like bright-field rings (relative change of the light, to multiply the
    background by): a dark ring ``depth`` deep at ``radius`` (Gaussian profile of sd
    ``width``) around a centre ``centre`` brighter (>0) or darker (<0)."""
    h, w = shape
    out = np.zeros(shape)
    o = oversample
    ext = int(np.ceil(radius + 4 * width + 2))
    for x, y in xy:
        y0, y1 = max(0, int(y) - ext), min(h, int(y) + ext + 1)
        x0, x1 = max(0, int(x) - ext), min(w, int(x) + ext + 1)
        fy, fx = np.mgrid[0:(y1 - y0) * o, 0:(x1 - x0) * o]
        fy = y0 + (fy + 0.5) / o - 0.5
        fx = x0 + (fx + 0.5) / o - 0.5
        rr = np.hypot(fx - x, fy - y)
        prof = (-depth * np.exp(-0.5 * ((rr - radius) / width) ** 2)
                + centre * np.exp(-0.5 * (rr / (0.45 * radius)) ** 2))
        out[y0:y1, x0:x1] += prof.reshape(y1 - y0, o, x1 - x0, o).mean(axis=(1, 3))
    return out


def camera(electrons, rng, *, gain=1.0, offset=0.0, read_e=0.0, bits=16, saturation=None):
    """Poisson photo-electrons, read noise (electrons), gain (ADU/e), offset (ADU),
    rounded and clipped to the bit depth (or to ``saturation`` ADU)."""
    e = rng.poisson(np.clip(electrons, 0, None)).astype(np.float64)
    if read_e:
        e = e + rng.normal(0.0, read_e, e.shape)
    adu = np.round(offset + gain * e)
    top = (2 ** bits - 1) if saturation is None else saturation
    adu = np.clip(adu, 0, top)
    return adu.astype(np.uint8 if bits <= 8 else np.uint16)
