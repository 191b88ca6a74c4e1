"""HTML reports: ``DIR/report.html`` of one analysis and ``OUT/report.html`` of a campaign.

Each report is one self-contained file: the figures are embedded (base64 PNG), the
style is inline, nothing is fetched from the network, so it opens in any browser,
from a mail attachment or an archive as well as from the output folder.  What a
reader needs first comes first: the notes and warnings, then the key numbers as a
table, the figures with their captions, then the acquisition (each value with where
it came from), the run's settings and timings.

Python: :func:`write_report` (``Analysis.save`` calls it) and
:func:`write_campaign_report` (for ``ptv batch``'s output folder).
"""

import base64
import datetime
import html
import json
import math
from pathlib import Path

__all__ = ["write_report", "write_campaign_report", "render_report", "render_campaign_report"]

_CSS = """
body { font-family: system-ui, -apple-system, "Segoe UI", Roboto, sans-serif; margin: 1.5em auto;
       max-width: 1100px; padding: 0 1em; color: #222; line-height: 1.4; }
h1 { font-size: 1.5em; margin-bottom: 0.2em; } h2 { font-size: 1.2em; margin-top: 1.6em;
  border-bottom: 1px solid #ddd; padding-bottom: 0.2em; }
.sub { color: #666; margin-top: 0; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.95em; }
th, td { border: 1px solid #ddd; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f4f4f4; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
.notes { border-left: 4px solid #e0a000; background: #fff8e5; padding: 0.5em 1em; margin: 1em 0; }
.notes.warn { border-color: #d04040; background: #fdeeee; }
.notes.ok { border-color: #40a040; background: #eef8ee; }
figure { margin: 1.2em 0; } figure img { max-width: 100%; height: auto; border: 1px solid #eee; }
figcaption { color: #444; font-size: 0.92em; max-width: 900px; }
.status-ok { color: #207020; font-weight: 600; } .status-failed { color: #b02020; font-weight: 600; }
img.thumb { width: 260px; height: auto; border: 1px solid #eee; }
.small { font-size: 0.85em; color: #666; }
"""

# the figures of an analysis in reading order, with a caption when the run gave none
_FIGURE_ORDER = ["cell_view.png", "flow_map.png", "gap_flow.png", "orbits.png", "relative_velocity.png",
                 "period_law.png", "trajectories.png", "cells.png"]


def _esc(x):
    return html.escape(str(x), quote=True)


def _fmt(value, digits=4):
    """A number as a reader wants it (4 significant digits), None as a dash."""
    if value is None:
        return "&ndash;"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return f"{value:d}"
    if isinstance(value, float):
        if not math.isfinite(value):
            return "&ndash;"
        return f"{value:.{digits}g}"
    return _esc(value)


def _img(path_or_bytes, alt, *, css_class=None):
    data = path_or_bytes if isinstance(path_or_bytes, bytes) else Path(path_or_bytes).read_bytes()
    cls = f' class="{css_class}"' if css_class else ""
    return f'<img{cls} alt="{_esc(alt)}" src="data:image/png;base64,{base64.b64encode(data).decode("ascii")}">'


def _table(rows, header=None):
    out = ["<table>"]
    if header:
        out.append("<tr>" + "".join(f"<th>{_esc(h)}</th>" for h in header) + "</tr>")
    for row in rows:
        cells = []
        for k, v in enumerate(row):
            if header is None and k == 0:
                cells.append(f"<th>{v}</th>")
            else:
                num = isinstance(v, str) and (v[:1].isdigit() or (v[:1] == "-" and v[1:2].isdigit()))
                cells.append(f'<td class="num">{v}</td>' if num else f"<td>{v}</td>")
        out.append("<tr>" + "".join(cells) + "</tr>")
    out.append("</table>")
    return "\n".join(out)


def _page(title, body):
    generated = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    return (f'<!DOCTYPE html>\n<html lang="en">\n<head>\n<meta charset="utf-8">\n'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">\n'
            f"<title>{_esc(title)}</title>\n<style>{_CSS}</style>\n</head>\n<body>\n{body}\n"
            f'<p class="small">Written by ptv {_esc(_version())} on {generated}. Self-contained: '
            "the figures are embedded; nothing is loaded from the network.</p>\n</body>\n</html>\n")


def _version():
    from ptv import __version__

    return __version__


def _ms(seconds, stderr=None):
    if seconds is None:
        return "&ndash;"
    text = f"{1e3 * seconds:.3g} ms"
    if stderr is not None and math.isfinite(stderr):
        text += f" &plusmn; {1e3 * stderr:.2g} ms"
    return text


# --------------------------------------------------------------------------- one analysis


def render_report(summary, figures=None, *, title=None):
    """The HTML text of one analysis' report.

    Parameters
    ----------
    summary : dict
        What summary.json holds.
    figures : dict, optional
        ``{name: (png bytes or path, caption)}``, drawn in this order.
    """
    s = summary
    video = s.get("video") or "video"
    name = Path(video).name
    parts = [f"<h1>{_esc(title or 'ptv analysis: ' + name)}</h1>",
             f'<p class="sub">{_esc(video)} &middot; {_fmt(s.get("n_frames"))} frames &middot; '
             f'scene: <b>{_esc(s.get("scene", "?"))}</b></p>']
    warnings = list(s.get("warnings") or [])
    notes = [n for n in (s.get("notes") or []) if n not in warnings]  # a warning is also a note: shown once
    if warnings:
        parts.append('<div class="notes warn"><b>Warnings</b><ul>'
                     + "".join(f"<li>{_esc(w)}</li>" for w in warnings) + "</ul></div>")
    if notes:
        parts.append('<div class="notes"><b>Notes</b><ul>' + "".join(f"<li>{_esc(n)}</li>" for n in notes)
                     + "</ul></div>")
    if not notes and not warnings:
        parts.append('<div class="notes ok">No notes or warnings from this run.</div>')

    parts.append("<h2>Summary</h2>")
    rows = [("scene", _esc(s.get("scene", "?"))),
            ("frames", _fmt(s.get("n_frames"))),
            ("cells", _fmt(len(s.get("cells") or []))),
            ("v<sub>RBC</sub> (mean cell speed)", _fmt(s.get("v_rbc_mm_s")) + " mm/s"
             if s.get("v_rbc_mm_s") is not None else "&ndash;"),
            ("d<sub>RBC</sub> (gap of the pair)", _fmt(s.get("d_rbc_um")) + " um"
             if s.get("d_rbc_um") is not None else "&ndash; (fewer than two cells)"),
            ("orbit period T", _ms(s.get("period_s"), s.get("period_stderr_s"))
             if s.get("period_s") is not None else "&ndash; (no orbit)"),
            ("orbits resolved", _fmt(len(s.get("orbits") or []))),
            ("tracer tracks", _fmt(s.get("n_tracks"))),
            ("tracer positions", _fmt(s.get("n_features")))]
    sig = s.get("sigmoid")
    if sig:
        rows.append(("sigmoid fits (Fig. 2b)", f"{_fmt(sig.get('n_fitted'))} of {_fmt(sig.get('n_candidates'))} "
                     f"tracks fitted, {_fmt(sig.get('n_turning'))} turning; median amplitude "
                     f"{_fmt(sig.get('median_amplitude_mm_s'))} mm/s"))
    rev = s.get("reversal")
    if rev:
        rows.append(("reversal region (slipper)", _esc(", ".join(f"{k} {_fmt(v)}" for k, v in rev.items()
                                                                 if not isinstance(v, list))[:400])))
    parts.append(_table(rows))
    cells = s.get("cells") or []
    if cells:
        parts.append(_table([(_fmt(c.get("cell")), _fmt(c.get("v_mm_s")), _esc(c.get("shape")))
                             for c in cells], header=["cell", "v (mm/s)", "shape"]))
    orbits = s.get("orbits") or []
    if orbits:
        parts.append("<p>Orbits of the tracers trapped between the cells:</p>")
        parts.append(_table([(_fmt(o.get("particle")), _ms(o.get("period_s")), _fmt(o.get("fraction_observed"), 2))
                             for o in orbits], header=["tracer", "period T", "fraction of a turn seen"]))

    if figures:
        parts.append("<h2>Figures</h2>")
        for fname, (data, caption) in figures.items():
            parts.append(f"<figure>{_img(data, fname)}<figcaption><b>{_esc(fname)}</b>: {_esc(caption)}"
                         "</figcaption></figure>")

    parts.append("<h2>Acquisition</h2>")
    acq = dict(s.get("acquisition") or {})
    sources = acq.pop("sources", {}) or {}
    if not acq:
        acq = {"fps": s.get("fps"), "um_per_px": s.get("um_per_px")}
    units = {"fps": "frames/s", "um_per_px": "um/px", "channel_width_um": "um", "channel_depth_um": "um",
             "tracer_diameter_px": "px"}
    parts.append(_table([(_esc(k), _fmt(v) + (f" {units[k]}" if k in units and v is not None else ""),
                          _esc(sources.get(k, "default" if v is None else "?")))
                         for k, v in acq.items()], header=["quantity", "value", "source"]))
    parts.append('<p class="small">Source: <i>argument</i> (command line or call), <i>sidecar</i> (the TOML '
                 "file next to the video), <i>container</i> (the video file; a frame rate there may be a playback "
                 "rate), <i>default</i>.</p>")

    parts.append("<h2>Run</h2>")
    run = [(k, _fmt(s.get(k))) for k in ("polarity", "diameter_px", "search_range_px", "processes",
                                         "flow_direction") if k in s]
    run.append(("frame shape", _esc(" x ".join(str(v) for v in s.get("frame_shape") or []) + " px")))
    parts.append(_table(run))
    timings = s.get("timings_s") or {}
    if timings:
        parts.append(_table([(_esc(k.removesuffix("_s")), f"{v:.2f} s" if isinstance(v, (int, float)) else _esc(v))
                             for k, v in timings.items()], header=["stage", "time"]))
    return _page(title or f"ptv analysis: {name}", "\n".join(parts))


def write_report(directory, summary=None, captions=None):
    """Write ``directory/report.html`` from ``directory/summary.json`` and ``directory/figures/``.

    ``summary`` (default: read from summary.json) and ``captions`` ``{figure file:
    caption}`` (default: the file names) may be given.  Returns the path.
    """
    directory = Path(directory)
    if summary is None:
        summary = json.loads((directory / "summary.json").read_text())
    folder = directory / "figures"
    captions = dict(captions or {})
    found = sorted(folder.glob("*.png")) if folder.is_dir() else []
    order = {n: k for k, n in enumerate(_FIGURE_ORDER)}
    found.sort(key=lambda p: (order.get(p.name, len(order)), p.name))
    if captions:  # the run's reading order first
        names = list(captions)
        found.sort(key=lambda p: names.index(p.name) if p.name in names else len(names))
    figures = {p.name: (p, captions.get(p.name, p.stem.replace("_", " "))) for p in found}
    path = directory / "report.html"
    path.write_text(render_report(summary, figures), encoding="utf-8")
    return path


# --------------------------------------------------------------------------- a campaign

_CAMPAIGN_COLUMNS = ["video", "status", "reason", "cached", "output", "n_frames", "scene", "n_cells",
                     "v_rbc_mm_s", "d_rbc_um", "period_s", "period_stderr_s", "n_orbits"]
_THUMBS = ["cell_view.png", "flow_map.png", "trajectories.png"]


def _thumbnail(path, width=320):
    """A PNG of ``path`` scaled to ``width`` px (Pillow, which matplotlib brings), as bytes."""
    import io

    from PIL import Image

    with Image.open(path) as im:
        im = im.convert("RGB")
        if im.width > width:
            im = im.resize((width, max(1, round(im.height * width / im.width))), Image.LANCZOS)
        buf = io.BytesIO()
        im.save(buf, format="PNG", optimize=True)
        return buf.getvalue()


def render_campaign_report(table, campaign=None, *, out_dir=None, title="ptv campaign"):
    """The HTML text of a campaign's report.

    Parameters
    ----------
    table : DataFrame
        ``campaign.parquet``: a row per video (DESIGN's columns, then labels).
    campaign : dict, optional
        ``campaign.json``.
    out_dir : path, optional
        The campaign's folder: per-video thumbnails and links, ``figures/period_law.png``.
    """
    out_dir = Path(out_dir) if out_dir is not None else None
    c = campaign or {}
    n = int(c.get("n_videos", len(table)))
    n_ok = int(c.get("n_ok", int((table["status"] == "ok").sum()) if "status" in table else 0))
    n_failed = int(c.get("n_failed", n - n_ok))
    parts = [f"<h1>{_esc(title)}</h1>",
             f'<p class="sub">{n} videos: <span class="status-ok">{n_ok} ok</span>, '
             f'<span class="status-failed">{n_failed} failed</span></p>']
    failed = table[table["status"] != "ok"] if "status" in table else table.iloc[:0]
    if len(failed):
        parts.append('<div class="notes warn"><b>Failed videos</b><ul>' + "".join(
            f"<li>{_esc(r.video)}: {_esc(r.reason)}</li>" for r in failed.itertuples()) + "</ul></div>")
    law = c.get("period_law")
    parts.append("<h2>Period law T(d<sub>RBC</sub>)</h2>")
    if law:
        parts.append(f"<p>v<sub>t</sub> = {_fmt(law.get('v_t_mm_s'))} &plusmn; {_fmt(law.get('v_t_stderr_mm_s'), 2)}"
                     f" mm/s from {_fmt(law.get('n_videos'))} videos (Eq. 1 of Yaya et al. 2021).</p>")
    else:
        parts.append('<div class="notes">No period law: fewer than two videos with a pair and an orbit period.'
                     "</div>")
    law_png = out_dir / "figures" / "period_law.png" if out_dir is not None else None
    if law_png is not None and law_png.is_file():
        parts.append(f"<figure>{_img(law_png, 'period law')}<figcaption>Orbit period T against the gap d_RBC, "
                     "each video a point, with the fitted law.</figcaption></figure>")
    groups = c.get("groups")
    if groups:
        parts.append("<details><summary>Groups</summary><pre>" + _esc(json.dumps(groups, indent=1)[:20000])
                     + "</pre></details>")

    parts.append("<h2>Videos</h2>")
    labels = [col for col in table.columns if col not in _CAMPAIGN_COLUMNS]
    header = ["video", "status", "frames", "scene", "cells", "v_RBC (mm/s)", "d_RBC (um)", "T", "orbits",
              *labels, "view"]
    rows = []
    for r in table.to_dict("records"):
        status = str(r.get("status"))
        folder = _output_dir(r.get("output"), out_dir)
        link = _esc(r.get("video"))
        if folder is not None and (folder / "report.html").is_file() and out_dir is not None:
            rel = _relative(folder / "report.html", out_dir)
            link = f'<a href="{_esc(rel)}">{link}</a>'
        if status != "ok":
            link += f'<br><span class="small">{_esc(r.get("reason"))}</span>'
        elif r.get("cached"):
            link += '<br><span class="small">(cached)</span>'
        thumb = ""
        for name in _THUMBS:
            p = folder / "figures" / name if folder is not None else None
            if p is not None and p.is_file():
                thumb = _img(_thumbnail(p), f"{r.get('video')}: {name}", css_class="thumb")
                break
        rows.append([link, f'<span class="status-{"ok" if status == "ok" else "failed"}">{_esc(status)}</span>',
                     _fmt(_num(r.get("n_frames"))), _esc(_num(r.get("scene")) or ""), _fmt(_num(r.get("n_cells"))),
                     _fmt(_num(r.get("v_rbc_mm_s"))), _fmt(_num(r.get("d_rbc_um"))),
                     _ms(_num(r.get("period_s")), _num(r.get("period_stderr_s")))
                     if _num(r.get("period_s")) is not None else "&ndash;",
                     _fmt(_num(r.get("n_orbits"))), *[_fmt(_num(r.get(k))) for k in labels], thumb])
    parts.append(_table(rows, header=header))
    if c.get("ptv_version"):
        parts.append(f'<p class="small">Analysed with ptv {_esc(c["ptv_version"])}.</p>')
    return _page(title, "\n".join(parts))


def _num(v):
    """A table cell as a plain Python number (None for missing); other values unchanged."""
    try:
        import numpy as np

        if v is None or (isinstance(v, float) and math.isnan(v)):
            return None
        if isinstance(v, (np.integer,)):
            return int(v)
        if isinstance(v, (np.floating,)):
            return None if math.isnan(v) else float(v)
        if isinstance(v, (np.bool_,)):
            return bool(v)
    except TypeError:
        pass
    return v


def _output_dir(output, out_dir):
    if output is None or (isinstance(output, float) and math.isnan(output)) or output == "":
        return None
    p = Path(str(output))
    if not p.is_absolute() and out_dir is not None:
        p = out_dir / p
    return p


def _relative(path, start):
    import os

    return Path(os.path.relpath(path, start)).as_posix()


def write_campaign_report(out_dir):
    """Write ``OUT/report.html`` for a campaign folder written by ``ptv batch``.

    Reads ``OUT/campaign.parquet`` (required), ``OUT/campaign.json``,
    ``OUT/figures/period_law.png`` and each video's ``figures/`` for a thumbnail.
    Returns the path.
    """
    import pandas as pd

    out_dir = Path(out_dir)
    table = pd.read_parquet(out_dir / "campaign.parquet")
    meta = out_dir / "campaign.json"
    campaign = json.loads(meta.read_text()) if meta.is_file() else None
    path = out_dir / "report.html"
    from ptv.io import atomic_path

    html = render_campaign_report(table, campaign, out_dir=out_dir)
    with atomic_path(path) as tmp:  # a reader never sees half a report
        tmp.write_text(html, encoding="utf-8")
    return path
