"""ptv: particle tracking velocimetry around red blood cells in capillaries.

The top level holds the stable surface (see DESIGN.md): :func:`open_video`,
:class:`Acquisition`, :func:`locate_tracers`, :func:`analyze_video`, and the
subpackages ``io``, ``detect``, ``track``, ``analysis``, ``bim`` and ``synth``.
Heavy subpackages load on first use, so ``import ptv`` stays quick.
"""

import importlib
import os

# OpenCV and its FFmpeg print their own diagnostics on stderr (e.g. for a text file
# named .avi); ptv reports such problems itself, in one line.
os.environ.setdefault("OPENCV_LOG_LEVEL", "ERROR")
os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")

__version__ = "0.1.0"

_LAZY = {
    "open_video": "ptv.io",
    "Acquisition": "ptv.io",
    "Video": "ptv.io",
    "locate_tracers": "ptv.detect",
    "analyze_video": "ptv.pipeline",
    "Analysis": "ptv.pipeline",
    "InputError": "ptv.errors",
    "VideoError": "ptv.errors",
    "MetadataError": "ptv.errors",
}
_SUBPACKAGES = {"io", "detect", "track", "analysis", "bim", "synth", "plot", "pipeline", "errors", "cli", "compare",
                "batch", "report"}

__all__ = sorted(_LAZY) + sorted(_SUBPACKAGES)


def __getattr__(name):
    if name in _LAZY:
        # kept as a module attribute: later look-ups (``ptv.locate_tracers`` in a loop
        # over frames) no longer come here (2 % of a dense frame's localization)
        value = globals()[name] = getattr(importlib.import_module(_LAZY[name]), name)
        return value
    if name in _SUBPACKAGES:
        return importlib.import_module(f"ptv.{name}")
    raise AttributeError(f"module 'ptv' has no attribute {name!r}")


def __dir__():
    return __all__
