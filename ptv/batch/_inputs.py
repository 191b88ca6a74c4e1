"""What a campaign reads: video files, folders searched for videos, manifest CSVs.

Client side only (no analysis here): the inputs become :class:`Entry` rows, each with
the absolute path of one video, the acquisition values its manifest row gives, its
labels and a unique output name.
"""

import math
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd

from ptv.errors import InputError
from ptv.io._acquisition import FIELDS as ACQUISITION_FIELDS

__all__ = ["Entry", "collect", "TABLE_COLUMNS"]

# files that are videos by their suffix (in folders; a file named on the command line
# is taken as a video whatever its suffix, except .csv: a manifest)
MOVIE_SUFFIXES = frozenset({".avi", ".mov", ".mp4", ".mkv", ".m4v", ".wmv", ".mpg", ".mpeg"})
STACK_SUFFIXES = frozenset({".tif", ".tiff"})
# single frames: a folder of them (and of nothing that is a video) is one video
FRAME_SUFFIXES = frozenset({".png", ".jpg", ".jpeg", ".bmp"})

# campaign.parquet's own columns (DESIGN's fixed ones first); labels may not take them
TABLE_COLUMNS = ("video", "status", "reason", "cached", "output", "n_frames", "scene", "n_cells",
                 "v_rbc_mm_s", "d_rbc_um", "period_s", "period_stderr_s", "n_orbits",
                 "group", "name", "sha256", "fps", "um_per_px", "notes")


@dataclass
class Entry:
    """One video of a campaign, before it is analysed.

    ``overrides`` are the acquisition values of its manifest row (they win over the
    sidecar); ``labels`` the manifest's other columns; ``problem`` a reason it cannot
    be analysed that is known before trying (a manifest row naming a missing file).
    """

    path: Path
    overrides: dict = field(default_factory=dict)
    labels: dict = field(default_factory=dict)
    name: str = ""
    problem: str | None = None


def collect(inputs, *, exclude=()):
    """The campaign's videos from ``inputs`` (paths), in a stable order, named uniquely.

    Parameters
    ----------
    inputs : path or sequence of paths
        Video files, folders (searched recursively for videos, hidden entries
        skipped) and manifest CSVs (``video`` column with paths relative to the CSV).
    exclude : sequence of paths
        Folders never searched (the campaign's own output folder).

    Returns
    -------
    entries : list of Entry
    label_columns : list of str
        The manifests' label columns, in order of first appearance.

    Raises
    ------
    InputError
        A path that does not exist, a manifest without a ``video`` column or with a
        column that clashes with the campaign table's, or no video at all.
    """
    if isinstance(inputs, (str, Path)):
        inputs = [inputs]
    inputs = [Path(p) for p in inputs]
    if not inputs:
        raise InputError("no input given: name video files, folders or a manifest CSV")
    exclude = [Path(p).resolve() for p in exclude]
    entries, labels = [], []
    for given in inputs:
        if not given.exists():
            raise InputError(f"{given}: no such file or folder")
        if given.is_dir() and not _is_frame_folder(given):
            found = _search(given, exclude)
            entries.extend(Entry(p) for p in found)
        elif given.suffix.lower() == ".csv":
            rows, cols = _manifest(given)
            entries.extend(rows)
            labels.extend(c for c in cols if c not in labels)
        else:
            entries.append(Entry(given.resolve()))
    entries = _dedupe(entries)
    if not entries:
        shown = ", ".join(str(p) for p in inputs)
        raise InputError(f"no videos found in {shown} (looked for {', '.join(sorted(MOVIE_SUFFIXES | STACK_SUFFIXES))} "
                         f"files and folders of frames)")
    for entry, name in zip(entries, unique_names([e.path for e in entries])):
        entry.name = name
    return entries, labels


def _is_frame_folder(folder):
    """A folder holding image frames and no video file or subfolder of its own."""
    has_frame = False
    for p in folder.iterdir():
        if p.name.startswith("."):
            continue
        if p.is_dir():
            return False
        suffix = p.suffix.lower()
        if suffix in MOVIE_SUFFIXES or suffix in STACK_SUFFIXES:
            return False
        has_frame |= suffix in FRAME_SUFFIXES
    return has_frame


def _search(folder, exclude):
    found = []
    for p in sorted(folder.iterdir()):
        if p.name.startswith(".") or p.resolve() in exclude:
            continue
        if p.is_dir():
            if _is_frame_folder(p):
                found.append(p.resolve())
            else:
                found.extend(_search(p, exclude))
        elif p.suffix.lower() in MOVIE_SUFFIXES or p.suffix.lower() in STACK_SUFFIXES:
            found.append(p.resolve())
    return found


def _manifest(path):
    """The rows of a manifest CSV as Entries, and its label columns."""
    try:
        table = pd.read_csv(path, skipinitialspace=True)
    except (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not a readable CSV manifest ({str(exc).splitlines()[0]})") from None
    table.columns = [str(c).strip() for c in table.columns]
    if "video" not in table.columns:
        raise InputError(f"{path}: a manifest needs a 'video' column (paths relative to the manifest); "
                         f"it has {', '.join(table.columns) or 'no columns'}")
    acq_cols = [c for c in table.columns if c in ACQUISITION_FIELDS]
    label_cols = [c for c in table.columns if c != "video" and c not in acq_cols]
    clash = [c for c in label_cols if c in TABLE_COLUMNS]
    if clash:
        raise InputError(f"{path}: column {clash[0]!r} is a column of the campaign table; rename it")
    base = path.resolve().parent
    rows = []
    for i, rec in enumerate(table.to_dict("records")):
        video = rec["video"]
        if not isinstance(video, str) or not video.strip():
            raise InputError(f"{path}: row {i + 2} has no video path")
        p = Path(video.strip())
        p = (p if p.is_absolute() else base / p).resolve()
        overrides = {c: _value(rec[c]) for c in acq_cols if not _missing(rec[c])}
        labels = {c: (None if _missing(rec[c]) else _value(rec[c])) for c in label_cols}
        problem = None if p.exists() else f"{p}: no such file or folder (row {i + 2} of {path.name})"
        rows.append(Entry(p, overrides=overrides, labels=labels, problem=problem))
    return rows, label_cols


def _missing(value):
    return value is None or (isinstance(value, float) and math.isnan(value)) or (
        isinstance(value, str) and not value.strip())


def _value(value):
    """A manifest cell as a plain Python value (numpy scalars unwrapped, strings stripped)."""
    if hasattr(value, "item"):
        value = value.item()
    return value.strip() if isinstance(value, str) else value


def _dedupe(entries):
    """Drop a video named again with the same overrides and labels (a folder and a file in it)."""
    seen, out = set(), []
    for e in entries:
        key = (e.path, tuple(sorted(e.overrides.items())), tuple(sorted((k, str(v)) for k, v in e.labels.items())))
        if key not in seen:
            seen.add(key)
            out.append(e)
    return out


def unique_names(paths):
    """Output folder names for ``paths``: the stem, with parent folders prefixed where stems collide.

    ``day1/a.avi`` and ``day2/a.avi`` become ``day1_a`` and ``day2_a`` (as few parent
    folders as make them unique); what parents cannot tell apart (``a.avi`` and
    ``a.tif``) gets its suffix; what still collides (one video listed twice) a counter.
    The result depends only on the paths and their order.
    """
    paths = [Path(p) for p in paths]
    stems = [p.stem if p.suffix else p.name for p in paths]
    parents = [p.parent.parts for p in paths]
    names = list(stems)
    clashes = {}
    for i, stem in enumerate(stems):
        clashes.setdefault(stem, []).append(i)
    for stem, idx in clashes.items():
        if len(idx) < 2:
            continue
        deepest = max(len(parents[i]) for i in idx)
        cand = {i: stem for i in idx}  # nothing tells them apart: the counter below will
        for suffixed in (False, True):
            tails = {i: ("_" + paths[i].suffix.lstrip(".").lower()) if suffixed and paths[i].suffix else ""
                     for i in idx}
            for k in range(0 if suffixed else 1, deepest + 1):
                tried = {i: "_".join((*parents[i][len(parents[i]) - k:], stem)).lstrip("/_") + tails[i]
                        for i in idx}
                if len(set(tried.values())) == len(idx):
                    cand = tried
                    break
            else:
                continue
            break
        for i in idx:
            names[i] = cand[i]
    names = [_safe(n) for n in names]
    seen = {}
    for i, n in enumerate(names):
        k = seen.get(n, 0)
        seen[n] = k + 1
        if k:
            names[i] = f"{n}-{k + 1}"
    return names


def _safe(name):
    """A folder name without path separators or a leading dot (hidden names are ptv's temporaries)."""
    cleaned = "".join(c if c.isalnum() or c in "-_+=,@." else "_" for c in name).lstrip("._")
    return cleaned or "video"
