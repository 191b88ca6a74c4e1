"""Acquisition metadata: what the camera and the microscope were doing.

Values are resolved, field by field, from explicit arguments (or CLI flags), then
the sidecar TOML next to the video, then defaults.  The container's frame rate is
used only when nothing else gives one, and then with a :class:`ContainerRateWarning`:
high-speed cameras often store a playback rate in the file.
"""

import dataclasses
import math
import warnings

from ptv.errors import MetadataError, positive_number

__all__ = ["Acquisition", "ContainerRateWarning", "resolve_acquisition"]

_POLARITIES = ("auto", "bright", "dark")
_DIRECTIONS = ("+x", "-x", "+y", "-y")


class ContainerRateWarning(UserWarning):
    """The frame rate was taken from the video container, which may hold a playback rate."""


@dataclasses.dataclass(frozen=True)
class Acquisition:
    """How a video was recorded.

    Parameters
    ----------
    fps : float or None
        Acquisition frame rate (frames/s). None when unknown.
    um_per_px : float or None
        Pixel size in the object plane (um/px). None when unknown.
    channel_width_um, channel_depth_um : float
        Channel cross-section (um): the width lies in the image (across, y), the depth
        along the optical axis (z). Defaults 12 and 10, the reference study's channel.
    flow_direction : {"+x", "-x", "+y", "-y"}
        Direction the cells move in the image: "+x" towards higher columns, "-x"
        towards lower; "+y"/"-y" for a channel running down the image (filmed
        upright), the cells moving towards higher/lower rows (analysed transposed, so
        that x is along the channel).
    tracer_polarity : {"auto", "bright", "dark"}
        Tracers brighter (fluorescence) or darker (bright field) than the background.
    tracer_diameter_px : float or None
        Apparent tracer diameter for detection (px); None lets the detector choose.
    walls_px : tuple or None
        The channel walls given by hand: ``(top, bottom)``, their rows (px) at column 0
        of the video as stored (before any mirroring for ``flow_direction``; for "+y"
        and "-y", ``(left, right)``, their columns at row 0), or
        ``(top, bottom, tilt)`` with the walls' common slope dy/dx (px per px).  None:
        found in the video.  The frame and the width prior are checked when a video is
        analysed (:func:`ptv.detect.user_walls`).

    Notes
    -----
    ``sources`` records where each field came from ("argument", "sidecar",
    "container" or "default"); it is not part of equality.
    """

    fps: float | None = None
    um_per_px: float | None = None
    channel_width_um: float = 12.0
    channel_depth_um: float = 10.0
    flow_direction: str = "+x"
    tracer_polarity: str = "auto"
    tracer_diameter_px: float | None = None
    walls_px: tuple | None = None
    sources: dict = dataclasses.field(default_factory=dict, compare=False, repr=False)

    def __post_init__(self):
        for name in ("fps", "um_per_px", "channel_width_um", "channel_depth_um", "tracer_diameter_px"):
            value = getattr(self, name)
            if value is None:
                if name in ("channel_width_um", "channel_depth_um"):
                    raise MetadataError(f"{name} must be a positive number, not None")
                continue
            object.__setattr__(self, name, positive_number(value, name, error=MetadataError))
        if self.flow_direction not in _DIRECTIONS:
            raise MetadataError(f"flow_direction must be one of {_DIRECTIONS}, not {self.flow_direction!r}")
        if self.tracer_polarity not in _POLARITIES:
            raise MetadataError(f"tracer_polarity must be one of {_POLARITIES}, not {self.tracer_polarity!r}")
        if self.walls_px is not None:
            object.__setattr__(self, "walls_px", _walls_px(self.walls_px))

    @property
    def dt_s(self):
        """Time between frames (s), or None when fps is unknown."""
        return None if self.fps is None else 1.0 / self.fps

    def require(self, *names):
        """Raise :class:`MetadataError` naming the first of ``names`` that is unknown."""
        flags = {"fps": "--fps", "um_per_px": "--um-per-px"}
        for name in names:
            if getattr(self, name) is None:
                flag = flags.get(name, name)
                raise MetadataError(
                    f"{name} is unknown: pass {flag} or put it in the sidecar TOML next to the video"
                )
        return self

    def to_dict(self):
        """Plain dict of the fields (None for unknown values), for JSON and TOML."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "sources"}

    def replace(self, **changes):
        """A copy with some fields changed (validated again)."""
        sources = dict(self.sources)
        sources.update({k: "argument" for k in changes})
        return dataclasses.replace(self, sources=sources, **changes)


FIELDS = tuple(f.name for f in dataclasses.fields(Acquisition) if f.name != "sources")


def resolve_acquisition(explicit=None, sidecar=None, *, container_fps=None, origin=""):
    """Combine explicit values, a sidecar table and the container's rate into an Acquisition.

    Parameters
    ----------
    explicit : dict, optional
        Values given by the caller; None entries are ignored.
    sidecar : dict, optional
        The sidecar's ``[acquisition]`` table. Unknown keys raise MetadataError.
    container_fps : float, optional
        The rate stored in the video container, used with a ContainerRateWarning
        when neither ``explicit`` nor ``sidecar`` gives fps.
    origin : str
        Name of the video, for messages.
    """
    explicit = {k: v for k, v in (explicit or {}).items() if v is not None}
    sidecar = dict(sidecar or {})
    unknown = sorted(set(sidecar) - set(FIELDS))
    if unknown:
        raise MetadataError(
            f"unknown key {unknown[0]!r} in the sidecar of {origin or 'the video'} (known: {', '.join(FIELDS)})"
        )
    unknown = sorted(set(explicit) - set(FIELDS))
    if unknown:
        raise MetadataError(f"unknown acquisition field {unknown[0]!r}")
    values, sources = {}, {}
    for name in FIELDS:
        if name in explicit:
            values[name], sources[name] = explicit[name], "argument"
        elif name in sidecar:
            values[name], sources[name] = sidecar[name], "sidecar"
        else:
            sources[name] = "default"
    acq = Acquisition(**values, sources=sources)  # validates before anything is reported
    if acq.fps is None and container_fps is not None and _usable_rate(container_fps):
        warnings.warn(
            f"no acquisition frame rate given for {origin or 'the video'}: using the container's "
            f"{container_fps:g} frames/s, which may be a playback rate (pass fps or write a sidecar)",
            ContainerRateWarning,
            stacklevel=3,
        )
        acq = dataclasses.replace(acq, fps=float(container_fps), sources={**sources, "fps": "container"})
    return acq


def _walls_px(value):
    """``walls_px`` as a tuple of 2 or 3 floats (top < bottom), or MetadataError."""
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) not in (2, 3):
        raise MetadataError(f"walls_px must be [top, bottom] or [top, bottom, tilt] (px), not {value!r}")
    out = []
    for v in value:
        if isinstance(v, bool):
            raise MetadataError(f"walls_px must hold numbers, not {value!r}")
        try:
            out.append(float(v))
        except (TypeError, ValueError):
            raise MetadataError(f"walls_px must hold numbers, not {value!r}") from None
    if not all(math.isfinite(v) for v in out):
        raise MetadataError(f"walls_px must hold finite numbers, not {value!r}")
    if not out[0] < out[1]:
        raise MetadataError(f"walls_px: the top wall (row {out[0]:g}) must lie above the bottom wall "
                            f"(row {out[1]:g})")
    return tuple(out)


def _usable_rate(rate):
    try:
        return math.isfinite(rate) and rate > 0
    except TypeError:
        return False
