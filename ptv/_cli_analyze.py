"""``ptv analyze VIDEO -o DIR``: the main job."""

import sys

__all__ = ["register", "run"]


def register(subparsers):
    from ptv.cli import add_acquisition_options

    p = subparsers.add_parser(
        "analyze", help="cells, tracer tracks in the co-moving frame, orbits and periods of a video",
        description="Analyze a high-speed video: cell positions, shapes and speeds; sub-pixel tracer "
                    "trajectories in the co-moving frame; sigmoid fits, orbits and periods. Writes "
                    "DIR/summary.json, DIR/tracks.parquet, DIR/cells.parquet and DIR/figures/.")
    p.add_argument("video", help="video file, TIFF stack or folder of frames")
    add_acquisition_options(p)
    p.add_argument("--diameter", type=float, default=None,
                   help="tracer feature size in px (default: from the sidecar, else about 1 um)")
    p.add_argument("--polarity", choices=("auto", "bright", "dark"), default=None,
                   help="tracers brighter or darker than the background (default: sidecar, else auto)")
    p.add_argument("--search-range", type=float, default=None, dest="search_range",
                   help="linking radius in px around the predicted position (default: automatic)")
    p.add_argument("--memory", type=int, default=3, help="frames a tracer may be missed (default 3)")
    p.add_argument("--walls", type=float, nargs=2, default=None, metavar=("TOP", "BOTTOM"),
                   help="the channel walls' rows in px at column 0 (overrides the sidecar's walls_px; "
                        "default: found in the video)")
    p.add_argument("--no-cells", action="store_true", help="tracers only: no cell detection")
    p.add_argument("--processes", type=int, default=None,
                   help="worker processes for the per-frame detection (default: the cores, at most 4; "
                        "1: none). The results do not depend on it")
    p.add_argument("--no-figures", action="store_true", help="skip DIR/figures/")
    p.add_argument("-o", "--output", required=True, help="output directory")
    p.set_defaults(func=run)


def run(args):
    from ptv.io import open_video
    from ptv.pipeline import analyze_video

    video = open_video(args.video, fps=args.fps, um_per_px=args.um_per_px, channel=args.channel)
    with video:
        result = analyze_video(video, diameter=args.diameter, polarity=args.polarity,
                               search_range=args.search_range, memory=args.memory, cells=not args.no_cells,
                               processes=args.processes, walls=args.walls)
        out = result.save(args.output, figures=not args.no_figures)
    s = result.summary
    v = f", v_RBC {s['v_rbc_mm_s']:.3g} mm/s" if s["v_rbc_mm_s"] is not None else ""
    d = f", d_RBC {s['d_rbc_um']:.3g} um" if s["d_rbc_um"] is not None else ""
    p = f", T {1e3 * s['period_s']:.3g} ms" if s["period_s"] is not None else ""
    print(f"{s['n_frames']} frames, {len(s['cells'])} cells{v}{d}, {s['n_tracks']} tracks{p} -> {out}")
    for warning in s.get("warnings", []):
        print(f"ptv: warning: {warning}", file=sys.stderr)
    return 0
