"""Writes the notebooks (run from the repository root: python notebooks/_make_notebooks.py).

The notebooks are kept as code here so that their cells are reviewed as code; the
test suite executes the .ipynb files."""
import nbformat as nbf

def nb(cells):
    n = nbf.v4.new_notebook()
    n.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    n.cells = [nbf.v4.new_markdown_cell(c[3:]) if c.startswith("md:") else nbf.v4.new_code_cell(c.strip("\n")) for c in cells]
    return n

single = [
"""md:# A single red blood cell: co-moving trajectories and the relative velocity of passing tracers

This notebook walks through ptv's Python API on the bundled **synthetic** sample videos
(`sample_videos/croissant.avi` and `slipper.avi`, rendered by `ptv.synth` with known
ground truth; see `sample_videos/README.md`). The same calls work on real recordings.""",
"""
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import ptv
from ptv import plot
from ptv.io import read_sidecar

video = ptv.open_video("../sample_videos/croissant.avi")   # fps and pixel size from the sidecar
video
""",
"""md:## Frames and metadata
`video[i]` is a 2-D array; slicing is lazy. The acquisition rate comes from the sidecar
TOML, never silently from the AVI header.""",
"""
print(len(video), video.frame_shape, video.dtype, video.fps, "frames/s", video.um_per_px, "um/px")
fig, ax = plt.subplots(figsize=(9, 1.6))
ax.imshow(video[60], cmap="gray")
ax.set_title("frame 60");
""",
"""md:## The whole analysis
`analyze_video` streams the frames once: background, channel walls, cell segmentation,
tracer localization, linking with the cell's motion as the predictor, the co-moving
frame and the analyses this scene calls for.""",
"""
result = ptv.analyze_video(video)
truth = read_sidecar("../sample_videos/croissant.avi")["synthetic"]
print("cells:", result.summary["cells"])
print(f"v_RBC measured {result.summary['v_rbc_mm_s']:.4f} mm/s, rendered {truth['v_rbc_mm_s']} mm/s")
result.tracks.head()
""",
"""md:## Trajectories in the co-moving frame (the paper's Fig. 1a)
Positions relative to the cell's centroid line: tracers ahead of and behind the cell turn
in hairpins.""",
"""
ax = plot.trajectories(result.tracks.dropna(subset=["x_rel_um"]), x="x_rel_um", y="y_rel_um")
ax.set_title("co-moving trajectories around a croissant");
""",
"""md:## The relative velocity v_r,x of a tracer passing the cell (the paper's Fig. 2b)
A sigmoid (offset, amplitude, centre, width) with standard errors; a failed fit is a
falsy result with a reason, never an exception. The short sample has no tracer that
passes the cell, so here a longer synthetic scene is rendered and analysed, and the fit is
shown on the ground-truth track of a passing tracer next to the measured one, where the
detector followed it.""",
"""
from ptv.analysis import fit_sigmoid, velocity
from ptv.synth import make_scene, write_synthetic
import tempfile, pathlib

tmp = pathlib.Path(tempfile.mkdtemp())
write_synthetic(tmp / "long.avi", make_scene("croissant", frame_shape=(64, 480), tracers_in_view=40), 600, seed=3)
gt = pd.read_parquet(tmp / "long.tracers.parquet")
gc = pd.read_parquet(tmp / "long.cells.parquet")[["frame", "x_um"]].rename(columns={"x_um": "cell_x_um"})
gt = gt.merge(gc, on="frame")
gt["x_rel_um"] = gt["x_um"] - gt["cell_x_um"]
crossing = gt.groupby("particle")["x_rel_um"].agg(lambda s: np.sign(s.iloc[0]) != np.sign(s.iloc[-1]))
span = gt.groupby("particle")["x_rel_um"].agg(lambda s: s.max() - s.min())
pid = span[crossing].idxmax()  # the passing tracer seen over the longest stretch
g = gt[gt.particle == pid]
v_rel = velocity(g.t_s.values, g.x_rel_um.values, window=9)
fit = fit_sigmoid(g.t_s.values, v_rel)
print(fit)  # falsy, with its reason, if this track shows no clear transition
ax = plot.relative_velocity(g.assign(vx_rel_mm_s=v_rel), {pid: fit})
ax.set_title(f"tracer {pid} passing the croissant (ground truth)");
""",
"""md:## A slipper and the vortex behind it
The slipper is off-axis and tilted; ptv classifies it from its mirror asymmetry and
looks for co-moving trajectories that reverse behind it.""",
"""
slipper = ptv.analyze_video("../sample_videos/slipper.avi")
print(slipper.summary["cells"], slipper.summary.get("reversal"))
flow = slipper.results.get("flow_map")
if flow is not None:
    plot.flow_map(flow)
""",
]

pair = [
"""md:# A pair of cells: the toroidal vortex between them and the law T(d_RBC)

On the bundled **synthetic** `sample_videos/cluster.avi` (two croissants at 3.64 mm/s,
interior gap 6 um): cell speeds and the gap, then the orbits of tracers trapped between
the cells, their period T, and the period law of Eq. 1 of Yaya et al. (2021), with the
supplement's theta = (a - b)/(a + b), b = d/2, fitted for the tracer speed v_t.""",
"""
import matplotlib
matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import ptv
from ptv import plot
from ptv.analysis import fit_period_law, orbit_periods, period_law
from ptv.io import read_sidecar

result = ptv.analyze_video("../sample_videos/cluster.avi")
truth = read_sidecar("../sample_videos/cluster.avi")["synthetic"]
print(result.summary["cells"])
print(f"d_RBC measured {result.summary['d_rbc_um']:.2f} um, rendered {truth['d_rbc_um']} um")
print("orbits found in the video:", result.summary["orbits"], " period:", result.summary["period_s"])
""",
"""
ax = plot.cell_positions(result.cells, fps=result.summary["fps"])
ax.set_title("the two cells move together");
""",
"""md:## Orbit periods from partial orbits
`orbit_periods` fits each trapped tracer's projected path relative to the gap centre; in
projection x_rel(t) oscillates with the period whatever the orbit's azimuth. In this
synthetic sample most trapped tracers are out of focus and seen through the cells, so the
detector follows few of them; the period is measured here on the ground-truth tracks of
the trapped tracers (what a perfect detector would give), relative to the gap centre.""",
"""
gt = pd.read_parquet("../sample_videos/cluster.tracers.parquet")
cells = pd.read_parquet("../sample_videos/cluster.cells.parquet")

def gap_frame(tracers, cells):
    lead = cells.loc[cells.groupby("frame")["x"].idxmax(), ["frame", "rear_x_um", "y"]]
    trail = cells.loc[cells.groupby("frame")["x"].idxmin(), ["frame", "nose_x_um"]]
    centre = lead.merge(trail, on="frame")
    centre["cx_um"] = 0.5 * (centre.rear_x_um + centre.nose_x_um)
    out = tracers.merge(centre[["frame", "cx_um"]], on="frame")
    out["x_gap_um"] = out.x_um - out.cx_um
    out["y_gap_um"] = out.y_um
    return out

trapped = gap_frame(gt[gt.trapped], cells)
periods = orbit_periods(trapped, x="x_gap_um", y="y_gap_um")
print(periods[["particle", "period_s", "period_stderr_s", "fraction_observed", "success"]])
print("rendered period:", truth["vortex_period_s"], "s")
plot.orbits(trapped, periods[periods.success]);
""",
"""md:## T(d_RBC) over several pairs
Cluster scenes at several gaps (short and small, so that this runs in seconds); each
gives its trapped tracers' periods, and `fit_period_law` gives v_t with its standard
error. The synthetic scenes use Eq. 1 with v_t = 0.537 mm/s, so the fit must find it.""",
"""
import tempfile, pathlib
from ptv.synth import make_scene, write_synthetic

tmp = pathlib.Path(tempfile.mkdtemp())
rows = []
for d in (5.0, 6.0, 7.0, 8.0):
    paths = write_synthetic(tmp / f"d{d}.avi", make_scene("cluster", d_rbc_um=d, frame_shape=(64, 320),
                                                          tracers_in_view=5), 300, seed=int(10 * d))
    tr = pd.read_parquet(paths["tracers"])
    ce = pd.read_parquet(paths["cells"])
    p = orbit_periods(gap_frame(tr[tr.trapped], ce), x="x_gap_um", y="y_gap_um")
    p = p[p.success]
    rows.append({"d_um": d, "T_s": p.period_s.median(), "n": len(p)})
table = pd.DataFrame(rows)
fit = fit_period_law(table.d_um, table.T_s)
print(table)
print(fit, " pi/v_t =", fit.pi_over_v_t_s_per_mm, "s/mm")
plot.period_law(table.d_um, table.T_s, fit);
""",
"""md:Series (Eq. 1) and the exact ellipse circumference agree closely at these gaps:""",
"""
d = np.array([2.0, 6.0, 20.0, 60.0])
print(np.c_[d, period_law(d, 0.537), period_law(d, 0.537, exact=True)])
""",
]

campaign = [
"""md:# A campaign: T(d_RBC) at three cell speeds, on Dask

`ptv.batch.run_campaign` (the `ptv batch` command) analyses every video of an experiment,
one Dask task per video, on a local cluster of worker processes (or an existing cluster
by its address), caches what is finished and fits Eq. 1 per speed group. Here the campaign
is the bundled **synthetic** pair (`sample_videos/cluster.avi`: v_RBC = 3.64 mm/s, gap
10 um) declared, in a manifest, at three frame rates: the same frames at k times the
rate are the same scene k times faster (v_RBC, v_t and 1/T scale by k), so the three
speed groups have known tracer speeds, k x 0.537 mm/s (the v_t the synth made the
orbits with). One gap per speed: a real campaign films several.""",
"""
import matplotlib
matplotlib.use("Agg")
import pathlib, tempfile
import pandas as pd
from ptv.analysis import period_law
from ptv.batch import run_campaign
from ptv.synth import period_law_estimate

tmp = pathlib.Path(tempfile.mkdtemp())
sample = pathlib.Path("../sample_videos/cluster.avi").resolve()
manifest = tmp / "campaign.csv"
manifest.write_text("video,fps,condition\\n" + "".join(f"{sample},{f},{f / 9000:g} x\\n" for f in (4500, 9000, 18000)))
print(manifest.read_text())
""",
"""
campaign = run_campaign(manifest, tmp / "out", workers=2, figures=False)   # a LocalCluster of 2 processes
campaign.table[["name", "status", "cached", "fps", "v_rbc_mm_s", "d_rbc_um", "period_s", "n_orbits", "group", "condition"]]
""",
"""md:Each speed group's v_t against the synth's (Eq. 1 solved at the measured gap and period):""",
"""
truth = period_law(10.0, 1.0) / period_law_estimate(10.0, 3.64)   # v_t (mm/s) at 3.64 mm/s
groups = pd.DataFrame(campaign.summary["groups"])
groups["truth_mm_s"] = truth * groups["v_rbc_mm_s"] / 3.64
groups["error_%"] = 100 * (groups["v_t_mm_s"] / groups["truth_mm_s"] - 1)
print(groups[["group", "v_rbc_mm_s", "n_videos", "v_t_mm_s", "v_t_stderr_mm_s", "truth_mm_s", "error_%"]])
assert (groups["error_%"].abs() < 5).all()
law = campaign.summary["period_law"]
print("v_t / v_RBC over all pairs:", round(law["v_t_over_v_rbc"], 4), "+-", round(law["v_t_over_v_rbc_stderr"], 4),
      " (synth:", round(truth / 3.64, 4), "; the paper's experiments: 0.14-0.17)")
""",
"""md:A second run finds every video finished (same input hash, acquisition, options and ptv
version) and analyses nothing; the figure is the campaign's T(d_RBC), the paper's Fig. 4.""",
"""
again = run_campaign(manifest, tmp / "out", workers=2, figures=False)
print("cached:", again.table["cached"].tolist())
from IPython.display import Image
Image(filename=str(tmp / "out" / "figures" / "period_law.png"))
""",
]

nbf.write(nb(single), "notebooks/01_single_cell.ipynb")
nbf.write(nb(pair), "notebooks/02_cell_pair.ipynb")
nbf.write(nb(campaign), "notebooks/03_campaign.ipynb")
