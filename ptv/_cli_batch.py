"""``ptv batch INPUT... -o OUT``: a whole campaign on Dask (exit 3 when some videos failed)."""

import sys

__all__ = ["register", "run"]


def register(subparsers):
    p = subparsers.add_parser(
        "batch", help="analyze a campaign's videos on Dask (cached, resumable) and fit T(d_RBC) per speed group",
        description="Analyze every video of a campaign: video files, folders (searched for videos) or manifest "
                    "CSVs (a 'video' column relative to the manifest, optional acquisition columns named as in "
                    "the sidecar, other columns kept as labels). One Dask task per video, on a local cluster "
                    "(--workers) or an existing one (--scheduler). Writes OUT/<name>/ per video (with "
                    "provenance.json), OUT/campaign.parquet, OUT/campaign.json, OUT/orbits.parquet and "
                    "OUT/figures/period_law.png. Videos whose input, acquisition, options and ptv version match "
                    "a finished output are not analysed again. Exit 0: all ok; 3: some videos failed (see "
                    "campaign.parquet); 2: bad usage or nothing to process.")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="video file, folder of videos, or manifest CSV")
    p.add_argument("-o", "--output", required=True, help="campaign output folder")
    p.add_argument("--fps", type=float, default=None,
                   help="frame rate (frames/s) of the videos whose manifest row and sidecar give none")
    p.add_argument("--um-per-px", type=float, default=None, dest="um_per_px",
                   help="pixel size (um/px) of the videos whose manifest row and sidecar give none")
    p.add_argument("--channel", type=int, choices=(0, 1, 2), default=None,
                   help="colour files: use the red (0), green (1) or blue (2) channel instead of luminance")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, default=None,
                       help="worker processes of the local Dask cluster (default: the cores)")
    where.add_argument("--scheduler", default=None, metavar="ADDRESS",
                       help="an existing Dask scheduler (tcp://host:port) whose workers see these files")
    # -q/--quiet and --debug after the subcommand come from ptv.cli, for every subcommand
    p.add_argument("--force", action="store_true", help="analyze every video again, ignoring finished outputs")
    p.add_argument("--group-by", default=None, dest="group_by", metavar="LABEL",
                   help="a manifest label column naming the speed groups (default: clusters of v_RBC)")
    # the analysis options of `ptv analyze`
    p.add_argument("--diameter", type=float, default=None, help="tracer feature size in px (default: automatic)")
    p.add_argument("--polarity", choices=("auto", "bright", "dark"), default=None,
                   help="tracers brighter or darker than the background (default: sidecar, else auto)")
    p.add_argument("--search-range", type=float, default=None, dest="search_range",
                   help="linking radius in px (default: automatic)")
    p.add_argument("--memory", type=int, default=3, help="frames a tracer may be missed (default 3)")
    p.add_argument("--no-cells", action="store_true", help="tracers only: no cell detection")
    p.add_argument("--no-figures", action="store_true", help="skip each video's figures/")
    p.set_defaults(func=run)


def run(args):
    from ptv.batch import run_campaign

    if args.workers is not None and args.workers < 1:
        from ptv.errors import InputError

        raise InputError(f"--workers must be >= 1, not {args.workers}")
    campaign = run_campaign(args.inputs, args.output, workers=args.workers, scheduler=args.scheduler,
                            force=args.force, fps=args.fps, um_per_px=args.um_per_px, channel=args.channel,
                            group_by=args.group_by,
                            figures=not args.no_figures, diameter=args.diameter, polarity=args.polarity,
                            search_range=args.search_range, memory=args.memory, cells=not args.no_cells)
    s = campaign.summary
    for video, reason in campaign.table.loc[campaign.table["status"].eq("failed"), ["video", "reason"]].itertuples(
            index=False):
        print(f"ptv: failed: {video}: {reason}", file=sys.stderr)
    cached = f" ({s['n_cached']} cached)" if s["n_cached"] else ""
    failed = f", {s['n_failed']} failed" if s["n_failed"] else ""
    law = s["period_law"]
    if law is None:
        fit = "; no pair with an orbit period"
    elif law["v_t_mm_s"] is None:
        fit = f"; no period law ({law.get('reason')})"
    else:
        groups = [g for g in s["groups"] if g["v_t_mm_s"] is not None]
        per = ", ".join(f"{g['group']}: {g['v_t_mm_s']:.3g}" for g in groups)
        ratio = law.get("v_t_over_v_rbc")
        r = f", v_t/v_RBC {ratio:.3g}" if ratio is not None else ""
        fit = f"; v_t (mm/s) {per} over {law['n_videos']} pairs{r}" if per else f"; {law['n_videos']} pairs"
    print(f"{s['n_videos']} videos: {s['n_ok']} ok{cached}{failed}{fit} -> {campaign.out}")
    return 3 if s["n_failed"] else 0
