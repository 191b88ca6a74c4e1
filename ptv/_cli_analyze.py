"""``ptv analyze VIDEO -o DIR``: the main job."""

import sys
import warnings

__all__ = ["register", "run"]


def register(subparsers):
    from ptv.cli import add_acquisition_options

    p = subparsers.add_parser(
        "analyze", help="cells, tracer tracks in the co-moving frame, orbits and periods of a video",
        description="Analyze a high-speed video: cell positions, shapes and speeds; sub-pixel tracer "
                    "trajectories in the co-moving frame; sigmoid fits, orbits and periods. Writes "
                    "DIR/summary.json, DIR/tracks.parquet, DIR/cells.parquet, DIR/figures/ and DIR/report.html. "
                    "Lengths in um (px where the option says so), times in s, velocities in mm/s.")
    p.add_argument("video", help="video file, TIFF stack or folder of frames")
    add_acquisition_options(p)
    p.add_argument("--diameter", type=float, default=None, metavar="PX",
                   help="tracer feature size in px (default: the sidecar's tracer_diameter_px, else about 0.8 um, "
                        "odd, at least 5 px)")
    p.add_argument("--polarity", choices=("auto", "bright", "dark"), default=None,
                   help="tracers brighter or darker than the background (default: the sidecar's, else auto)")
    p.add_argument("--search-range", type=float, default=None, dest="search_range", metavar="PX",
                   help="linking radius in px around the predicted position (default: 3 px plus half the "
                        "fastest cell's step per frame)")
    p.add_argument("--memory", type=int, default=3, metavar="FRAMES",
                   help="frames a tracer may be missed and its track continued (default: 3)")
    p.add_argument("--walls", type=float, nargs=2, default=None, metavar=("TOP", "BOTTOM"),
                   help="the channel walls' rows in px at column 0 (overrides the sidecar's walls_px; "
                        "default: found in the video)")
    p.add_argument("--no-cells", action="store_true", help="tracers only: no cell detection (default: off)")
    p.add_argument("--processes", type=int, default=None, metavar="N",
                   help="worker processes for the per-frame detection (default: the cores, at most 4; "
                        "1: none). The results do not depend on it")
    p.add_argument("--no-figures", action="store_true",
                   help="skip DIR/figures/ and the figures of DIR/report.html (default: off)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output directory (required)")
    p.set_defaults(func=run)


def run(args):
    from ptv.io import open_video
    from ptv.pipeline import analyze_video

    caught = []
    try:
        with warnings.catch_warnings(record=True) as caught:  # on stderr, and at the top of report.html
            warnings.simplefilter("default")
            video = open_video(args.video, fps=args.fps, um_per_px=args.um_per_px, channel=args.channel)
            with video:
                result = analyze_video(video, diameter=args.diameter, polarity=args.polarity,
                                       search_range=args.search_range, memory=args.memory,
                                       cells=not args.no_cells, processes=args.processes, walls=args.walls)
    finally:
        for w in caught:
            warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    own = list(result.summary.get("warnings", []))  # the pipeline's (no walls, no cells, ...)
    if caught:
        result.summary["warnings"] = list(dict.fromkeys(own + [str(w.message) for w in caught]))
    out = result.save(args.output, figures=not args.no_figures)
    s = result.summary
    v = f", v_RBC {s['v_rbc_mm_s']:.3g} mm/s" if s["v_rbc_mm_s"] is not None else ""
    d = f", d_RBC {s['d_rbc_um']:.3g} um" if s["d_rbc_um"] is not None else ""
    p = f", T {1e3 * s['period_s']:.3g} ms" if s["period_s"] is not None else ""
    print(f"{s['n_frames']} frames, {len(s['cells'])} cells{v}{d}, {s['n_tracks']} tracks{p} -> {out} "
          f"(open {out / 'report.html'})")
    for warning in own:
        print(f"ptv: warning: {warning}", file=sys.stderr)
    return 0
