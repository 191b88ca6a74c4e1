"""One frame's localization as column arrays (the core of ``locate_tracers``), and the
output table's columns."""

import math

import numpy as np
import pandas as pd

from ..errors import InputError
from ._candidates import _check, _check_sigma, _drop_close, _prepare, _Prepared, _threshold_of
from ._fits import _estimate_sigma, _pairs, _refine_all, _split, _split_allowed
from ._frame_noise import _median_of, _noise_model
from ._refine import shape_moments
from ._rings import _ring_features, _ring_fragments
from ._static import _static_of

COLUMNS = ["x", "y", "mass", "size", "ecc", "signal", "ep", "ep_x", "ep_y",
           "background", "sigma", "significance"]

_COLUMN_INDEX = pd.Index(COLUMNS)


def _empty_arrays():
    return {c: np.zeros(0) for c in COLUMNS}


def _to_frame(cols, frame):
    # one float block and a prebuilt column index: much cheaper than a dict in pandas
    block = np.column_stack([np.asarray(cols[c], dtype=np.float64) for c in COLUMNS])
    df = pd.DataFrame(block.reshape(-1, len(COLUMNS)), columns=_COLUMN_INDEX)
    if frame is not None:
        df["frame"] = np.full(len(df), frame, dtype=np.int64)
    return df


def _locate_arrays(image, diameter, *, polarity, mask, threshold, refine, sigma, fit_sigma,
                   noise, gain, offset, read_noise, saturation, separation, max_iter, split,
                   noise_model=None, background=None, exclude=None):
    """Core of :func:`locate_tracers`: a dict of column arrays and the attrs dict.

    ``noise_model`` may be given, estimated once for a block of frames
    (:func:`locate_block`); ``exclude``: pixels left out of the detection filter's
    local mean (:func:`_filtered_excluding`).
    """
    img, mask = _check(image, diameter, polarity, mask, refine, noise)
    if fit_sigma and refine != "mle":
        raise InputError("fit_sigma needs refine='mle'.")
    _check_sigma(sigma)
    if saturation == "auto":
        saturation = float(np.iinfo(img.dtype).max) if np.issubdtype(img.dtype, np.integer) else None
    if noise_model is None:
        noise_model = _noise_model(img, mask, noise, gain, offset, read_noise, diameter)
    threshold = _threshold_of(threshold, noise_model, mask, img.shape, diameter, sigma)
    p = _prepare(img, diameter, polarity, mask, threshold, sigma, separation, noise_model,
                 static=_static_of(background), exclude=exclude)
    sigma_guess = float(sigma) if sigma is not None else float(diameter) / 5.0
    r = max(2, int(math.ceil(3.0 * sigma_guess)))
    attrs = {"polarity": "bright" if p.sign > 0 else "dark", "noise": noise_model[3],
             "n_candidates": int(len(p.cy))}
    rings, absorbed = _ring_features(img, p, diameter, noise_model, mask, float(threshold))
    attrs["n_rings"] = 0 if rings is None else len(rings["x"])
    absorbed |= _ring_fragments(p, diameter, img)  # points of a small defocus ring, not tracers
    if absorbed.any():
        keep = ~absorbed
        p.cy, p.cx, p.signif = p.cy[keep], p.cx[keep], p.signif[keep]
    if len(p.cy) == 0:
        attrs["sigma"] = sigma_guess
        attrs["n_rejected"] = 0
        return (_empty_arrays() if rings is None else rings), attrs
    pairs = _pairs(p.cy, p.cx, r) if refine == "mle" else False  # the fits' and the split's
    if sigma is None and not fit_sigma and refine == "mle":
        # one pass with sigma free per spot (the position bound does not change: x and
        # sigma are orthogonal in the Fisher information of a symmetric spot), then the
        # spots whose sigma fit failed or strayed are refitted with the frame's median
        win, wt, params, ep_x, ep_y, ok, chi = _refine_all(
            img, p, sigma_guess, refine="mle", noise_model=noise_model[:3], saturation=saturation,
            fit_sigma=True, max_iter=max_iter, r=r, pairs=pairs, with_chi=True)
        s_fit = params[:, 4]
        good = ok & (s_fit > 0.31) & (s_fit < 2.9 * r)
        sig = float(_median_of(s_fit[good])) if good.sum() >= 3 else sigma_guess
        redo = ~(good & (s_fit > sig / 1.5) & (s_fit < sig * 1.5))
        if good.sum() < 3:
            redo[:] = True
        if redo.any():
            start = np.where(ok[:, None], params[:, :4], np.nan)[redo]
            q = _Prepared()
            q.__dict__.update(p.__dict__)
            q.cy, q.cx, q.signif = p.cy[redo], p.cx[redo], p.signif[redo]
            _, _, params_r, ex_r, ey_r, ok_r = _refine_all(
                img, q, sig, refine="mle", noise_model=noise_model[:3], saturation=saturation,
                fit_sigma=False, max_iter=max_iter, r=r, start=start)
            params[redo], ep_x[redo], ep_y[redo], ok[redo] = params_r, ex_r, ey_r, ok_r
            chi[redo] = np.nan  # the split computes these windows' chi-square again, and
            if pairs is not None:  # their neighbours' (the light they carry has changed)
                chi[pairs[redo[pairs[:, 0]], 1]] = np.nan
    else:
        if sigma is None and not fit_sigma:  # refine="fast": sigma from an MLE subset
            est, _ = _estimate_sigma(img, p, sigma_guess, noise_model=noise_model[:3],
                                     saturation=saturation, r=r)
            sig = est if est is not None else sigma_guess
        else:
            sig = sigma_guess
        win, wt, params, ep_x, ep_y, ok, *chi = _refine_all(
            img, p, sig, refine=refine, noise_model=noise_model[:3], saturation=saturation,
            fit_sigma=fit_sigma, max_iter=max_iter, r=r, pairs=pairs, with_chi=refine == "mle")
        chi = chi[0] if chi else None
    attrs["sigma"] = sig
    attrs["n_split"] = 0
    # the chi-square of a window means something only if the noise model describes
    # the spots: photon counts, or dark spots under the constant-variance model (see
    # _split_allowed); a bright spot's own shot noise alone fails the test there
    if refine == "mle" and split and _split_allowed(noise_model, p.sign) and ok.any():
        p, win, wt, params, ep_x, ep_y, ok, n_new = _split(
            img, p, win, wt, params, ok, sig, r=r, threshold=float(threshold), mask=mask,
            noise_model=noise_model[:3], saturation=saturation, fit_sigma=fit_sigma,
            max_iter=max_iter, ep=(ep_x, ep_y), pairs=pairs, chi=chi)
        attrs["n_split"] = n_new
    x = p.cx + params[:, 0]
    y = p.cy + params[:, 1]
    h, w = img.shape
    ok &= (x > -0.5) & (x < w - 0.5) & (y > -0.5) & (y < h - 0.5)
    if mask is not None:
        ok[ok] &= mask[np.round(y[ok]).astype(int), np.round(x[ok]).astype(int)]
    idx = np.flatnonzero(ok)
    if len(idx) > 1:  # two candidates that converged onto one spot (a ragged blob)
        idx = idx[_drop_close(y[idx], x[idx], p.signif[idx], 0.5 * sig)]
    attrs["n_rejected"] = int(len(p.cy) - len(idx))
    size, ecc = shape_moments(win[idx], wt[idx], params[idx, 0], params[idx, 1], params[idx, 3],
                              p.sign, float(diameter) / 2.0)
    cols = _spot_columns(idx, x, y, params, ep_x, ep_y, p.signif, size, ecc)
    if rings is not None:
        cols = {c: np.concatenate([cols[c], rings[c]]) for c in COLUMNS}
    return cols, attrs


def _spot_columns(idx, x, y, params, ep_x, ep_y, signif, size, ecc):
    """The output columns of the refined spots ``idx`` (fits ``params``: x, y, amplitude,
    background, sigma), with their shape moments ``size`` and ``ecc``."""
    s_used = params[idx, 4]
    A = np.abs(params[idx, 2])
    return {
        "x": x[idx], "y": y[idx], "mass": A, "size": size, "ecc": ecc,
        "signal": A / (2 * np.pi * s_used**2),
        "ep": np.sqrt(0.5 * (ep_x[idx] ** 2 + ep_y[idx] ** 2)), "ep_x": ep_x[idx], "ep_y": ep_y[idx],
        "background": params[idx, 3], "sigma": s_used, "significance": signif[idx],
    }
