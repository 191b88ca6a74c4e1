"""ptv.analyze_video over the appearance matrix of ptv.synth: footage ptv was not made for (issue 15).

Run:  python benchmarks/bench_robustness.py [--quick] [--frames N] [--cases a,b,...] [--keep DIR]

A pair of croissants at d_RBC = 10 um (80 x 1024 px for 540 frames, 80 x 640 for the
270 of ``--quick``; 0.228 um/px, 9000 frames/s, v_RBC 3.0 mm/s: the pair crosses 180 um
in 540 frames and stays in view, and no pixel is covered by a cell for more than a
quarter of the video, as the background median needs; orbit period imposed at 30 ms,
so 540 frames show two turns and 270 one; 6 trapped tracers, 20 tracers in view) is
rendered once with every look of the matrix (``ptv.synth.iter_render_looks``: the
motion, hence the ground truth, is the same for all of them; each look is what
``render`` gives for it alone with the same seed), one axis at a time from the
baseline (ptv.synth's own look: dark wall lines, filled cells, Gaussian tracers, 8 bit
raw), then a few combinations.  Besides the pair, a single croissant (baseline) and a
duct without cells (baseline and step walls), and a pair filmed through a frame
narrower than the channel (walls out of view: 44 rows = 10 um of the 12 um channel).
All at v = 3.0 mm/s.

Each video is written as a user would have it (raw AVI, 16-bit TIFF, MJPEG AVI or
H.264 MP4) **without** a sidecar, and opened with only what a user knows of the
acquisition: fps, um/px, channel width and depth (tracer polarity "auto"; with
``--polarity given`` the true one, as a sidecar would give it, which isolates the
other axes from the choice of polarity).  Then ``ptv.analyze_video(video,
processes=1)`` and, per case:

* walls: rows of the walls found at the middle column against the truth
  (``Scene.walls_px``), max error (px); from ``summary["walls_px"]`` when the
  pipeline reports it, otherwise ``ptv.detect.find_walls`` on the pipeline's
  background with the pipeline's plausibility test (tilt <= 5 deg, width within 15 %
  of channel_width_um / um_per_px), which is what the pipeline used.  "oov": walls out
  of view and none found (right);
* polarity chosen (summary) against the truth (dark in bright field);
* cells: ids in the summary against the true count, their shapes, d_RBC error (um);
* recall: in-focus truth tracers at least 1 um from every cell outline (the truth
  silhouettes, ``bench_near_cells.silhouettes``), 1 um from the walls' truth rows
  and 3 px from the frame's ends, found by a track position within 1 px in the same
  frame; ``rec_w`` the same with the tracers within 1 um of a wall counted too (on a
  wall's line or step: the single croissant's slow tracers spend most of their frames
  there, 0.1-0.9 um from the wall, and none of them is found: 0.37 against 0.99 in
  the interior, code of 23 December 2026);
* link recall and precision: ``ptv.track.link_accuracy`` on the tracks, each position
  given the id of the truth tracer within 1 px (a unique false id if none): the
  detection errors count against precision;
* dprec: fraction of track positions within 1 px of a truth tracer;
* period error: ``summary["period_s"]`` against the imposed 30 ms.

The goals of issue 15 are printed beside the numbers (``*`` marks a miss): walls within
1 px, polarity right, cells and d_RBC right (+-0.3 um), recall >= 0.95, link recall >=
0.93, link precision >= 0.98 (>= 0.95 compressed), period within 5 %.  Many cases are
expected to fail on the code of December 2026: this benchmark is there to show which.
``--quick``: 270 frames (one orbit), and a shorter list of cases.

Measured on the code of 18 December 2026 (before the detector fixes of issue 15;
``--quick``, 22 cases, 308 s on the shared 2-core machine at load ~3: the render of
the 18 pair looks 49 s, each analysis 1-22 s; under load 15 the same took ~25 min):
one case meets every goal (the duct).  Polarity "auto" picks bright for the dark
tracers in 14 of 22 cases (baseline included; the bundled sample_videos/cluster.avi
with ``polarity="auto"`` too: bright, period 2.9 ms), and then no track lies on a
tracer; walls as a step (darker or brighter PDMS), in fluorescence and out of view are
not found, so no cell detection runs (0/2 cells, link precision 0.50-0.69 from static
edges); H.264 gives 14 cell ids for 2; rings give 18-19 cell ids; rim, halo and
section cells give d_RBC off by -2.4, -1.8 and +1.3 um.  With ``--polarity given``
(10 cases): link recall >= 0.995 and precision >= 0.994 wherever walls are found,
period within 3 % on the baseline, flicker, 16 bit, MJPEG and section cells; in-focus
recall 0.91-0.94 (goal 0.95) on every pair look; rings 0.80.

On the code of 23 December 2026 (``--quick``, polarity auto, side by side with the
code before the tracer fixes of that day, each row before -> after): cases meeting
every goal 3/22 -> 13/22.  In-focus recall: baseline 0.918 -> 0.961, the plain looks
(walls, illumination, 16 bit, MJPEG, rim and section cells) 0.91-0.96 -> 0.96-0.98,
saturated 0.653 -> 0.963 (link precision 0.980 -> 0.996), cells-halo 0.769 -> 0.857,
tracers-rings 0.788 -> 0.906, rings+mjpeg 0.744 -> 0.890, single croissant 0.369 ->
0.981 (0.371 with its tracers within 1 um of a wall, ``rec_w``: the bench's count
before that day); link recall >= 0.996 and precision >= 0.995 wherever walls and
cells are right.  What did it: the detection filter's local mean without the cells'
blobs and the pixels beyond the walls (``locate_block(exclude=)``), the candidate
neighbourhood a disc (two tracers 2.24 px apart were one), the cell margin 0 px and
the censoring cut of the fit for bright spots only (see their comments).  Misses left:
tracers within 1 um of a wall (on the wall's line), pairs of tracers under 2 px
apart; the misses of cells-halo and of the rings not analysed yet.  The full run
(540 frames, 80 x 1024), five cases, before -> after, recall (rec_w) and link
precision: baseline 0.935 (0.916) -> 0.965 (0.946), 0.998 -> 0.998; walls-step-bright
0.939 -> 0.964, 0.857 -> 0.999; saturated 0.717 (0.702) -> 0.972 (0.952), 0.984 ->
0.999; cells-halo 0.762 -> 0.834, 0.989 -> 0.998; tracers-rings 0.883 -> 0.940, 0.999
-> 0.999 (``--cases baseline,walls-step-bright,saturated,cells-halo,tracers-rings``,
247-259 s each).

The full run on the merged code of 23 December 2026 (tracers, cells and orbit work of
that day; 30 cases, 759 s at load ~4): goals met in walls 30/30, polarity 30/30,
cells 29/30, d_RBC 26/30, recall 26/30, link recall 30/30, precision 28/30, period
28/30; every goal in 24/30 (2/30 on 18 December).  The six that miss: h264-crf23
(2/2 cells but d_RBC -2.53 um, with a warning giving the range it lies in; recall
0.75, link precision 0.30: block artefacts detected as tracers; period -50.8 % from
partial orbits, noted as such: the worst row), cells-rim (d_RBC -2.41 um, the range
warning), cells-halo (d_RBC -0.82 um: the dimple found 3.6 px too deep; recall 0.83),
tracers-rings (recall 0.93, link precision 0.944), rings+mjpeg (recall 0.937),
fluorescence (0/2 cells: the cells darken a background of ~7 counts by ~7 %, and no
warning says that no cells were found).

Compressed video (issue 15, 23 December, after the merged run above): ``mjpeg-q50``,
``h264-crf18`` and ``h264-crf28`` added.  H.264 at crf 23 copies 89 % of the pixels of a
frame bit for bit from the previous one (skipped blocks); two thirds of the false track
positions stood still at exactly an earlier detection's position, within 0.5 px of where
a true tracer had been ~13 frames before (old tracer images kept in place).  Now a
detection whose central 5 x 5 pixels are 80 % or more bit-identical to the previous
frame's is dropped (``ptv.detect._stale``; the pipeline gives each chunk its previous
frame) and the summary notes how many were.  Full run (540 frames), the same machine
state, before (the merged code) -> after: h264-crf23 link precision 0.298 -> 0.842,
dprec 0.319 -> 0.869, recall 0.753 -> 0.755, link recall 0.947 -> 0.967 (d_RBC -2.53 um
and period -50.8 % unchanged: they come from the cells); baseline, mjpeg-q75,
cells-halo, tracers-rings, rings+mjpeg identical rows (the filter never fires on
them).  After only: mjpeg-q50 recall 0.944, precision 0.998, period -0.0 %; h264-crf18
recall 0.839, precision 0.994, 5 cell ids for 2, period +14.8 %; h264-crf28 recall 0.011
(the codec erases the tracers), no period.  ``--quick``, before -> after: h264-crf23
precision 0.603 -> 0.906; h264-crf28 0.319 -> 0.444 (a period of -84.4 % from 2 orbits
now appears, with the note that the tracks of such a video may be wrong); crf 18 and
MJPEG 50/75 unchanged.  Left: under H.264 the tracers within 1.5-3 um of a cell join
the cell's blob in the segmentation (crf 18, quick: recall 0.05 at 1-1.5 um, 0.75 at
1.5-2, 0.84 at 2-3, 0.97-0.99 beyond 3 um), so the pipeline drops them as on the cell;
``ep`` comes from the background's temporal noise, which the codec removed (0.31 ADU at
crf 23): 0.01 px against errors of 0.2-0.27 px.  cells-halo (full: recall 0.834): the
missed tracers are detected (significance ~10) but the cell's label covers its bright
halo, 6-8 px beyond the outline, and the pipeline drops them as on the cell (quick:
recall 0.01 at 1-1.5 um from the outline, 0.56 at 1.5-2, 0.95-1.0 beyond).
tracers-rings (full: precision 0.944): all 352 false positions lie 3-5 px from one
tracer 2-3 um below focus, on its dark ring around a bright centre (significance
6.0-6.9, mass 76-110 against 119-217 for true ones); its recall misses are in-focus
tracers of low contrast (a phase object in focus; significance 6-8 at threshold 6:
threshold 5 gives recall 0.928 but precision 0.910 on ``--quick``).

Run:  python benchmarks/bench_robustness.py --cases baseline,mjpeg-q75,h264-crf23,cells-halo,tracers-rings,\\
rings+mjpeg,h264-crf18,h264-crf28,mjpeg-q50

The full run on the merged code of the evening of 23 December 2026 (the copies
filter; the cells' dimple restart behind a halo, the dim-video background and the
faint tracks' profiles; the period's vote by turns;
the flow direction from the frames; 33 cases, 476 s at load ~2): goals met in walls
33/33, polarity 33/33, cells 31/33, d_RBC 31/33, recall 26/33, link recall 32/33,
precision 30/33, period 31/33; every goal in 25/33 (of the 30 cases of the run above:
25/30, from 24/30).  Changed rows: h264-crf23 period -50.8 % -> +0.1 % (four arcs of
compression artefacts had outvoted an orbit seen over two turns; each orbit now
votes with its turns), fluorescence 0/2 -> 2/2 cells, d_RBC +0.05 um, every goal;
cells-halo d_RBC -0.82 -> -0.04 um.  The eight that miss: mjpeg-q50 (recall 0.944),
h264-crf18 (5 cell ids for 2, recall 0.839, period +14.8 % with the copies note),
h264-crf23 (d_RBC -2.53 um with its range warning, recall 0.755, link precision
0.842), h264-crf28 (recall 0.011, a shape wrong, no period), cells-rim (d_RBC -2.41 um,
range warning), cells-halo (recall 0.834), tracers-rings (recall 0.932, precision
0.944), rings+mjpeg (recall 0.937).  Every other row as in the run before.

The full run on the merged code of the night of 23 December 2026 (the split under the
Gaussian model for dark spots, the cells' area gate on their links, the halo's label,
the flat-body rear; 33 cases, 745 s at load 2-4): goals met in walls 33/33, polarity
33/33, cells 32/33, d_RBC 31/33, recall 28/33, link recall 32/33, precision 30/33,
period 32/33; every goal in 27/33 (from 25/33).  Changed: h264-crf18 5/2 -> 2/2 cells
and period +14.8 % -> +0.0 % (a cell id had moved from the leading to the trailing cell
mid-orbit), cells-halo recall 0.834 -> 0.959 and mjpeg-q50 0.944 -> 0.957 (both every
goal).  The six that miss: h264-crf18 (recall 0.842), h264-crf23 (d_RBC -2.53 um with
its range warning, recall 0.762, link precision 0.842), h264-crf28 (the codec erases the
tracers), cells-rim (d_RBC -2.41 um, range warning), tracers-rings (recall 0.937,
precision 0.941), rings+mjpeg (recall 0.942):

    case                     walls   polar  cells   d_err recall  rec_w    lrec  lprec dprec    period orb   t_s
    baseline                 0.24    dark    2/2   -0.08  0.965  0.946  0.999  0.998  1.000    +0.0%    8  11.4
    walls-halo               0.14    dark    2/2   -0.08  0.963  0.963  0.999  0.998  1.000    +0.0%    7   8.1
    walls-step-dark          0.15    dark    2/2   -0.08  0.963  0.963  0.999  0.998  1.000    +0.0%    8   6.9
    walls-step-bright        0.11    dark    2/2   -0.08  0.964  0.964  0.999  0.999  1.000    +0.0%    8   6.7
    walls-line-on-step       0.35    dark    2/2   -0.09  0.963  0.944  0.998  0.998  1.000    -0.0%    9   6.2
    vignetting-20            0.24    dark    2/2   -0.06  0.965  0.946  0.998  0.998  1.000    +0.0%    6   5.4
    flicker-5                0.24    dark    2/2   -0.09  0.979  0.959  0.998  0.997  1.000    -0.0%   10   4.7
    jitter-2                 0.24    dark    2/2   -0.08  0.979  0.959  0.999  0.999  1.000    +0.0%    8   5.6
    gradient-30              0.24    dark    2/2   -0.08  0.964  0.944  0.999  0.999  1.000    -0.0%    7   6.1
    drift-20                 0.24    dark    2/2   -0.07  0.980  0.960  0.999  0.999  1.000    +0.0%    7   5.8
    scmos-16bit              0.24    dark    2/2   -0.08  0.966  0.946  0.999  0.999  1.000    +0.0%    8   7.1
    12-in-16bit              0.24    dark    2/2   -0.08  0.970  0.950  0.998  0.997  1.000    +0.0%    8   6.0
    saturated                0.24    dark    2/2   -0.08  0.972  0.952  0.999  0.998  1.000    +0.0%    8   9.8
    mjpeg-q75                0.24    dark    2/2   -0.08  0.976  0.956  0.999  0.998  1.000    +0.0%    7   9.7
    mjpeg-q50                0.24    dark    2/2   -0.09  0.957  0.938  0.999  0.998  1.000    -0.0%    9  11.4
    h264-crf18               0.26    dark    2/2   -0.05  0.842* 0.826  0.997  0.994  0.997    +0.0%   11   7.0
    h264-crf23               0.24    dark    2/2   -2.53* 0.762* 0.747  0.967  0.842* 0.870    +0.1%    6  20.2
    h264-crf28               0.28    dark   2/2!*  -0.16  0.011* 0.011  0.909* 0.455* 0.551        -*   0  60.7
    cells-rim                0.24    dark    2/2   -2.41* 0.971  0.952  0.999  0.998  1.000    -0.0%    8  19.2
    cells-halo               0.24    dark    2/2   -0.04  0.959  0.940  0.999  0.998  1.000    -0.0%   11  11.0
    cells-low                0.24    dark    2/2   -0.10  0.977  0.958  0.999  0.998  1.000    -0.0%   10   8.3
    cells-section            0.24    dark    2/2   -0.08  0.980  0.960  0.999  0.998  1.000    -0.0%    6  14.6
    tracers-rings            0.24    dark    2/2   -0.08  0.937* 0.918  0.999  0.941* 0.939    +0.0%    8  19.4
    fluorescence             0.30  bright    2/2   +0.05  0.980  0.980  0.998  0.998  1.000    +0.0%    7  12.4
    step+flicker+16bit       0.14    dark    2/2   -0.08  0.982  0.983  0.999  0.998  1.000    +0.0%    7  10.2
    rings+mjpeg              0.24    dark    2/2   -0.08  0.942* 0.923  0.999  0.995  0.996    +0.0%    8  14.7
    section+vignetting       0.25    dark    2/2   -0.06  0.991  0.971  0.999  0.999  1.000    +0.0%    6  11.1
    line+flicker3+vign15     0.24    dark    2/2   -0.08  0.977  0.958  0.999  0.998  1.000    +0.0%    7  10.2
    halo-walls+mjpeg         0.26    dark    2/2   -0.08  0.966  0.966  0.999  0.998  1.000    +0.0%    8  14.8
    croissant                0.24    dark    1/1          0.991  0.379  0.998  0.998  1.000                16.8
    duct                     0.24    dark    0/0          1.000  0.942  0.999  0.998  0.999                 6.5
    duct-step                0.14    dark    0/0          1.000  1.000  0.998  0.998  1.000                 4.9
    walls-out-of-view         oov    dark    2/2   -0.07  0.975  0.975  0.998  0.998  1.000    -0.0%    8  17.0
    total 745 s

The cells under H.264 (night of 23-24 December 2026; 12 cases, 842 s at load ~10):
h264-crf23 d_RBC -2.53 -> -0.19 um (the dimple's window had ended 5.9 px behind the
nose, short of the bottom at 6.6 px: the codec turns the contrast's summit at the bottom
into a shoulder that rises into the nose's rim; ``ptv.detect.cells.dimple._front_end``);
h264-crf28 cells 2/2! -> 2/2, d_RBC -0.16 -> -0.15 um (two short tracks of a cell joined
by blocks, 2,900 px against 1,200, had been the reference of the cells' area rule, which
then dropped both croissants, and one cell's id alternated between two tracks: the
linker now predicts from the velocity over a track's last 10 frames).  Unchanged rows:
baseline, mjpeg-q50, h264-crf18, cells-rim, cells-halo, cells-low, cells-section,
fluorescence, croissant, walls-out-of-view.  cells-rim stays -2.41 um with its range
warning (7.59-11.52 um, the truth 10.0 inside it): that look draws only the projected
outline (``ptv.synth._optics``: the rim is a function of the outline's distance alone)
and the trapped tracers are seeded 0.5 um clear of the projected outlines, so nothing in
the video shows where the bottom of the dimple lies.  Run:  python
benchmarks/bench_robustness.py --cases baseline,h264-crf18,h264-crf23,h264-crf28,cells-rim,\\
cells-halo,cells-low,cells-section,mjpeg-q50,fluorescence,croissant,walls-out-of-view

The night's merged code (24 December 2026, f26587d, 778 s at load ~3 with CI running):
25/33 cases meet every goal; walls 33/33, polarity 33/33, cells 33/33, d 32/33, recall
30/33, link recall 32/33, precision 27/33, period 32/33.  Against the table above: the
wall band flattened before the tracer detector (the loop helper's ``_CellStage.flatten``)
finds the tracers within 1 um of a wall (rec_w: croissant 0.379 -> 0.993, duct 0.942 ->
1.000, baseline 0.946 -> 0.967); tracers-rings recall 0.937 -> 0.954 and rings+mjpeg 0.942
-> 0.963 (now met) but their link precision 0.941 -> 0.795 and 0.995 -> 0.815 (dprec 0.789
/ 0.810), and cells-halo's 0.998 -> 0.973: flattened, the frames' noise is lower and more
fragments of rings and halos pass the threshold (2,000 more detections in the core of
the rings video, not only in the band).  gradient-30's precision fell to 0.751 with one
level for the band; the band's level taken column by column (6d7c6f4) restores it (0.999,
re-measured with tracers-rings, cells-halo, baseline and rings+mjpeg: those as here).
h264-crf23 d_RBC -2.53 -> -0.19 um, h264-crf28 cells right (the cells helper).

Link precision of the rings and the halo (24 December 2026, the "precision" helper; code of
h/precision at 476be73 on main 4a177d9).  Diagnosed with the truth
(``benchmarks/bench_precision.py``: the wrong links by kind, the false positions by distance
to the nearest tracer): on tracers-rings and rings+mjpeg the wrong links are 99.8 % links
with a false position, and those lie 2-7 px (94 %) or beyond 7 px (6 %) from a tracer 1-4
um below focus: points of its dark ring about a bright centre, in all-false tracks; on
cells-halo 13 all-false tracks 0.8-1.2 px inside a wall moving at the cells' speed (the
halo meeting the wall).  The wall band's cause confirmed (the first 64 frames of the
270-frame videos, 32 of them, band off -> on): the neighbour-difference variance is the
same (13.97 -> 13.94 ADU^2), but the filtered frame's robust sd, the significance's unit,
falls from 7.56 to 4.52 (rings; cells-halo 6.21 -> 3.97): the walls' lines had inflated it,
so the threshold falls by 40 % everywhere and the candidates in the channel's core rise by
29 % (1812 -> 2344).  The threshold is now right and the ring points are real signal:
fixed by cause, not by a threshold.  ``ptv.detect._rings._ring_fragments`` drops a candidate
lying on a ring about a centre of the other sign 2-6.5 px away (the rules in its
docstring); ``ptv.track._wall_movers`` drops tracks within 1.5 px of a wall moving at
their cell's speed (no-slip: no tracer can), counted in summary.json's
``n_wall_mover_tracks``.  Side by side (``python benchmarks/bench_precision.py --bench
robustness --cases tracers-rings,rings+mjpeg,cells-halo,baseline,walls-halo``, 540 frames,
fixes off -> on; recall and link recall unchanged in every row):

    case            recall   lprec off -> on   wrong links   false positions   t_s off / on
    tracers-rings    0.954   0.795 -> 0.966*   1958 -> 270   2041 -> 281       29 / 34
    rings+mjpeg      0.963   0.815 -> 0.966    1720 -> 264   1798 -> 279       26 / 23
    cells-halo       0.975   0.973 -> 0.997     345 -> 43     352 -> 29        13 / 19
    baseline         0.967   0.999 -> 0.999      18 -> 18       2 -> 2         12 / 11
    walls-halo       0.962   0.999 -> 0.999      17 -> 17       1 -> 1         10 / 17

("off" reproduces main's rows exactly.)  Left on tracers-rings (goal 0.98): 106 false
positions beyond 7 px, rings of tracers more than 3 um below focus (radius over 6.5 px,
past the fragments' search), and 175 at 2-7 px whose ring fails a rule.  Cost: the
fragments' tests are vectorised; on 64 frames of the rings video with a plain channel mask
``locate_block`` takes 1.5x (rings) to 2.1x (cells-halo, many candidates on the halos) its
time without them; the whole analyses' t_s above are within the machine's noise (load 6-9).

The whole matrix on main after that day's merges (24 December 2026, 04:04-04:24 UTC, the
lead; main 3bba141's detection and tracking: the ring points and wall movers above, and
the split's scan from 1 px / 1 sigma with a score of 5, ``ptv.detect._fits._SPLIT_T``; load
3-4 with CI beside it for its first half, so t_s is inflated there): **28/33 cases meet
every goal** (26 the day before): walls, polarity and cells 33/33, d 32/33 (cells-rim, only
bounded), recall 30/33, link recall 32/33, link precision 30/33, period 32/33.  Changed rows
against the day before (recall / link precision): baseline 0.967 -> 0.972 / 0.999 -> 0.998,
tracers-rings 0.954 / 0.795 -> 0.959 / 0.961 (missed), rings+mjpeg 0.963 / 0.815 -> 0.964 /
0.971 (met, compressed), cells-halo 0.975 / 0.973 -> 0.983 / 0.996 (met), flicker-5 0.980 ->
0.988, mjpeg-q75 0.980 -> 0.988, fluorescence 0.980 -> 0.987, mjpeg-q50 0.961 -> 0.968;
h264-crf18 0.842 -> 0.835.  The five that miss: h264-crf18 (recall 0.835), h264-crf23 (0.761,
link precision 0.842), h264-crf28 (the video is mush: recall 0.011), cells-rim (d_RBC -2.41
um, only bounded: ``d_rbc_range_um`` holds the truth), tracers-rings (link precision 0.961).

The cells' mask and the close pairs' split on the whole matrix (24 December 2026, h/robust on
73f53c3 = main + h/mask + h/split; 09:57-10:25 UTC, load 4-5, 1677 s; ``python benchmarks/
bench_cell_mask.py --matrix robustness main,both,maskr2,top``: each case's video analysed once
per setting, one after the other in one process).  Settings: main = the quarter mask
(``_IMAGE_FRACTION`` 0.25, ``_FAINT_OPEN_PX`` 0), one split round, the median sigma; both =
the merged branch's defaults (the thick-faint mask ``_FAINT_OPEN_PX`` 2, ``_SPLIT_ROUNDS`` 2,
the lower quartile ``_SIGMA_QUANTILE`` 0.25); maskr2 = both with the median sigma; top = both
with the sigma of ``ptv.detect._fits._SIGMA_TOP`` (the defaults of aa67046).  Every goal met:
**main 28/33, both 27/33, maskr2 26/33, top 26/33**.  The rows that differ (the rest meet every
goal under all four; ``[top]`` printed last, as the bench prints it):

    case                     walls   polar  cells   d_err recall  rec_w    lrec  lprec dprec    period orb   t_s
      [main]                 0.26    dark    2/2   -0.05  0.943* 0.924  0.995  0.992  0.997    +0.0%   10   8.3
      [both]                 0.26    dark    2/2   -0.05  0.958  0.939  0.996  0.991  0.995    +0.1%    8   7.7
      [maskr2]               0.26    dark    2/2   -0.05  0.961  0.942  0.995  0.992  0.997    +0.0%    9   7.8
    h264-crf18               0.26    dark    2/2   -0.05  0.961  0.942  0.996  0.993  0.996    +0.0%    9   8.1
      [main]                 0.24    dark    2/2   -0.19  0.916* 0.898  0.966  0.833* 0.859    +0.1%    8  14.3
      [both]                 0.24    dark    2/2   -0.19  0.940* 0.921  0.963  0.814* 0.839   -93.6%*  10  15.1
      [maskr2]               0.24    dark    2/2   -0.19  0.929* 0.910  0.966  0.833* 0.860    +0.1%    8  13.8
    h264-crf23               0.24    dark    2/2   -0.19  0.934* 0.916  0.963  0.819* 0.843    +0.1%    7  14.5
      [main]                 0.24    dark    2/2   -0.08  0.986  0.987  0.999  0.998  0.999    +0.0%    6   6.0
      [both]                 0.24    dark    2/2   -0.08  0.990  0.990  0.997  0.876* 0.876    +0.0%    6   9.3
      [maskr2]               0.24    dark    2/2   -0.08  0.986  0.987  0.999  0.915* 0.914    +0.0%    6   9.1
    cells-section            0.24    dark    2/2   -0.08  0.990  0.990  0.997  0.877* 0.878    +0.0%    6  10.1
      [main]                 0.24    dark    2/2   -0.08  0.951  0.946  0.999  0.956* 0.953    +0.0%    7  13.5
      [both]                 0.24    dark    2/2   -0.08  0.963  0.959  0.999  0.971* 0.970    +0.0%    8  12.4
      [maskr2]               0.24    dark    2/2   -0.08  0.958  0.954  0.999  0.955* 0.953    +0.0%    7  15.5
    tracers-rings            0.24    dark    2/2   -0.08  0.939* 0.935  0.999  0.942* 0.939    +0.0%    8  11.3
      [main]                 0.24    dark    2/2   -0.08  0.955  0.952  1.000  0.954  0.952    +0.0%    7  11.4
      [both]                 0.24    dark    2/2   -0.08  0.963  0.960  0.999  0.954  0.952    -0.0%    8  13.7
      [maskr2]               0.24    dark    2/2   -0.08  0.963  0.960  1.000  0.947* 0.944    +0.0%    7  13.1
    rings+mjpeg              0.24    dark    2/2   -0.08  0.961  0.958  1.000  0.942* 0.939    +0.0%    7  11.5
      [main]                 0.25    dark    2/2   -0.06  1.000  1.000  0.999  0.999  1.000    +0.0%    6   6.9
      [both]                 0.25    dark    2/2   -0.06  0.992  0.992  0.998  0.955* 0.954    +0.0%    6  11.1
      [maskr2]               0.25    dark    2/2   -0.06  1.000  1.000  0.999  0.961* 0.960    +0.0%    6  11.3
    section+vignetting       0.25    dark    2/2   -0.06  0.990  0.990  0.998  0.962* 0.962    +0.0%    6  10.8

(h264-crf28 and cells-rim miss under all four: recall 0.025-0.217 and d_RBC -2.41 um.)  In-focus
recall rises with every non-main setting on the plain looks (baseline 0.973 -> 0.987-0.991, the
walls' looks 0.969-0.972 -> 0.986-0.990).  What each change does, from the same run and
``--matrix robustness split-top --cases cells-section,section+vignetting,h264-crf18,
tracers-rings,rings+mjpeg`` (top's split and sigma on main's quarter mask, 10:25-10:27 UTC):
the thick-faint mask wins h264-crf18 (split-top: recall 0.938, a miss) and loses cells-section
and section+vignetting (split-top: link precision 0.998 both, as main: the section look's
false positions come from the mask's opening); the sigma of the most significant fits loses
rings+mjpeg's link precision (0.954 -> 0.942-0.946, its goal 0.95) and tracers-rings' recall.

The cells' rear surface and length on every cell look (24 December 2026, 12:26-12:42 UTC,
the "rear" helper, h/rear on main 7a388ae; ``--cases baseline,cells-rim,cells-halo,
cells-low,cells-section,section+vignetting``, 540 frames, before (main) then after, the same
machine state, 167 / 168 s): every other column identical in every row (walls, polarity,
cells, recall, rec_w, link recall and precision, dprec, period, orbits):

    case                     d_err before -> after
    baseline                 -0.08 -> -0.08
    cells-rim                -2.41 -> -2.42*   (only bounded: see below)
    cells-halo               -0.04 -> -0.04
    cells-low                -0.10 -> -0.10
    cells-section            -0.08 -> -0.07
    section+vignetting       -0.06 -> -0.07

What changed is not in these rows' d_err but in how they are reached and in the cells'
length, measured on a shorter video of the same scene (80 x 640, 200 frames, the cell stage
alone against the ground truth of every frame): cells-section's tail was the end of the
dark in-focus band (the bottom of the dimple), the cell 2.0 um long for 3.94 (median error
-1.90 um) and d_RBC right only because the outline there happens to be the rear surface
(-0.54 um on that video, "outline"); now the faint cup's walls are taken into the outline
(``ptv.detect.cells.measure._faint_shoulder``: length error -0.81 um, not yet the goal) and
the rear surface is the step from them to the band (``dimple (section)``, -0.07 um).
cells-rim: a 200-frame mean had given a false dimple (-1.13 um, a kink of a body at 0.002-
0.005 of contrast between the rims); now no dimple, the outline and its range.  cells-rim
cannot be measured from the video: that look draws the projected outline only (the rim is a
function of the distance to the outline, the body at the background's level) and the
trapped tracers stay 0.5 um clear of the projected outlines, so no pixel of the video
depends on where the bottom of the dimple lies; the range warning (7.62-11.55 um on the
200-frame video, the truth 10.0 inside it) is what can be said.

The whole matrix on main c082e43 (24 December 2026, 13:47-13:54 UTC, load ~4, 442 s;
after the merge of split-top, the sigma's min(top half, median), the orbits' speed bound,
the codec's ghosts, the large bright blobs kept, the recurring sites, h/rear): **28/33**,
the rows that miss (the others as in the tables above, every goal met):

    case                     walls   polar  cells   d_err recall  rec_w    lrec  lprec dprec    period orb   t_s
    h264-crf18               0.26    dark    2/2   -0.05  0.938* 0.919  0.996  0.993  0.996    +0.0%    9   6.8
    h264-crf23               0.24    dark    2/2   -0.19  0.919* 0.901  0.967  0.861* 0.885    +0.1%    7  11.1
    h264-crf28               0.28    dark    2/2   -0.15  0.025* 0.025  0.903* 0.305* 0.391        -*   0  16.3
    cells-rim                0.24    dark    2/2   -2.42* 0.972  0.973  0.998  0.998  1.000    -0.0%    8   5.2
    tracers-rings            0.24    dark    2/2   -0.08  0.951  0.946  0.999  0.956* 0.953    +0.0%    7   9.4

h264-crf23's period: -93.3 % (2.0 ms from eight 11-17 frame fragments of the codec's
jitter, which outvoted two orbits seen over two whole turns) before the orbits' speed
bound (``ptv.analysis._scene.fastest_period_s``), +0.1 % after; its link precision 0.818
-> 0.861 from the codec's ghosts (``ptv.track._ghosts``).

Hysteresis (24 December, afternoon: the tracks' gaps filled from spare and weak spots,
``ptv.track._fill``, ``ptv.detect._weak``; main 4b41796, 16:49-17:02 UTC, load ~5, 770 s):
**28/33**, the rows that miss:

    case                     walls   polar  cells   d_err recall  rec_w    lrec  lprec dprec    period orb   t_s
    h264-crf23               0.24    dark    2/2   -0.19  0.933* 0.915  0.966  0.857* 0.882    +0.1%    7  12.1
    h264-crf28               0.28    dark    2/2   -0.15  0.026* 0.025  0.893* 0.307* 0.391        -*   0  27.3
    cells-rim                0.24    dark    2/2   -2.42* 0.975  0.975  0.998  0.998  1.000    -0.0%    8  10.9
    tracers-rings            0.24    dark    2/2   -0.08  0.965  0.960  0.999  0.951* 0.948    +0.0%    7  14.4
    rings+mjpeg              0.24    dark    2/2   -0.08  0.967  0.963  1.000  0.949* 0.947    +0.0%    7  28.2

h264-crf18 0.938 -> 0.962 (every goal now), h264-crf23 recall 0.919 -> 0.933, tracers-rings
recall 0.951 -> 0.965 but link precision 0.956 -> 0.951, rings+mjpeg 0.954 -> 0.949 (a miss
now, by 0.001 of the compressed goal).  The final code differs by two things: a track
spanning under 2 px gets no fills (static structure; 0a8facf) and the ring-fragment screen
of the weak spots, tried and taken out (f30f61a): with it (0a8facf, 17:15-17:36, 27/33)
h264-crf18 0.944, h264-crf23 0.926, tracers-rings 0.964 / 0.953, rings+mjpeg 0.967 / 0.950;
without it, on the final code, h264-crf18 0.962 again (``--cases h264-crf18``, 17:38).
"""

import argparse
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent))

import ptv  # noqa: E402
from ptv.io import write_avi, write_tiff  # noqa: E402
from ptv.synth import iter_render_looks, make_scene  # noqa: E402
from ptv.synth._encode import h264_encoder, write_compressed  # noqa: E402
from ptv.track import link_accuracy  # noqa: E402

SEED = 15
D_RBC = 10.0
PERIOD_S = 0.030
V_RBC = 3.0
ROWS = 80
# in-focus recall counts the tracers at least this far from the walls' truth rows (and
# 1 um from every cell outline): closer, the tracer's image lies on the wall's line or
# step (which is 0.5-1 um wide); ``rec_w`` counts them too
WALL_CLEARANCE_UM = 1.0
GOALS = {"walls_px": 1.0, "d_rbc_um": 0.3, "recall": 0.95, "link_recall": 0.93, "precision": 0.98,
         "precision_compressed": 0.95, "period": 0.05}

# name: (scene, appearance options of make_scene, container, codec option)
PAIR_CASES = {
    "baseline": ({}, "avi", None),
    "walls-halo": ({"wall_style": "halo"}, "avi", None),
    "walls-step-dark": ({"wall_style": "step", "outside_level": 0.7}, "avi", None),
    "walls-step-bright": ({"wall_style": "step", "outside_level": 1.3}, "avi", None),
    "walls-line-on-step": ({"outside_level": 0.6}, "avi", None),
    "vignetting-20": ({"vignetting": 0.2}, "avi", None),
    "flicker-5": ({"flicker": 0.05}, "avi", None),
    "jitter-2": ({"flicker_jitter": 0.02}, "avi", None),
    "gradient-30": ({"gradient_x": 0.3}, "avi", None),
    "drift-20": ({"drift": 0.2}, "avi", None),
    "scmos-16bit": ({"camera": "scmos"}, "tiff", None),
    "12-in-16bit": ({"camera": "highspeed12"}, "tiff", None),
    "saturated": ({"full_scale_fraction": 0.97}, "avi", None),
    "mjpeg-q75": ({}, "mjpeg", 75),
    "mjpeg-q50": ({}, "mjpeg", 50),
    "h264-crf18": ({}, "h264", 18),
    "h264-crf23": ({}, "h264", 23),
    "h264-crf28": ({}, "h264", 28),
    "cells-rim": ({"cell_style": "rim"}, "avi", None),
    "cells-halo": ({"cell_style": "halo"}, "avi", None),
    "cells-low": ({"cell_style": "low"}, "avi", None),
    "cells-section": ({"cell_style": "section"}, "avi", None),
    "tracers-rings": ({"tracer_style": "rings"}, "avi", None),
    "fluorescence": ({"mode": "fluorescence"}, "avi", None),
    # combinations
    "step+flicker+16bit": ({"wall_style": "step", "outside_level": 0.7, "flicker": 0.05, "camera": "scmos"},
                           "tiff", None),
    "rings+mjpeg": ({"tracer_style": "rings"}, "mjpeg", 75),
    "section+vignetting": ({"cell_style": "section", "vignetting": 0.2}, "avi", None),
    "line+flicker3+vign15": ({"flicker": 0.03, "vignetting": 0.15}, "avi", None),
    "halo-walls+mjpeg": ({"wall_style": "halo"}, "mjpeg", 75),
}
QUICK_PAIR = ("baseline", "walls-halo", "walls-step-dark", "walls-step-bright", "vignetting-20", "flicker-5",
              "scmos-16bit", "saturated", "mjpeg-q75", "h264-crf23", "cells-rim", "cells-halo", "cells-section",
              "tracers-rings", "fluorescence", "step+flicker+16bit", "rings+mjpeg", "section+vignetting")
# other scenes: name: (kind, scene options, appearance options, container)
OTHER_CASES = {
    "croissant": ("croissant", {"cell_x_um": 30.0}, {}, "avi"),
    "duct": ("poiseuille", {}, {}, "avi"),
    "duct-step": ("poiseuille", {}, {"wall_style": "step", "outside_level": 0.7}, "avi"),
    "walls-out-of-view": ("cluster", {"rows": 44}, {"wall_style": "none"}, "avi"),
}
QUICK_OTHER = ("croissant", "duct", "duct-step", "walls-out-of-view")


def pair_scene(cols, rows=ROWS, **look):
    return make_scene("cluster", d_rbc_um=D_RBC, v_rbc_mm_s=V_RBC, vortex_period_s=PERIOD_S, cell_x_um=30.0,
                      trapped_tracers=6, tracers_in_view=20, frame_shape=(rows, cols), **look)


def write_video(path, frames, container, option, fps):
    """Write ``frames`` (array or memmap) as a user would have them; return the path."""
    if container == "avi":
        write_avi(path.with_suffix(".avi"), iter(frames), fps=fps)
        return path.with_suffix(".avi")
    if container == "tiff":
        write_tiff(path.with_suffix(".tif"), iter(frames))
        return path.with_suffix(".tif")
    if container == "mjpeg":
        write_compressed(path.with_suffix(".avi"), iter(frames), codec="mjpeg", fps=fps, quality=option)
        return path.with_suffix(".avi")
    write_compressed(path.with_suffix(".mp4"), iter(frames), codec="h264", fps=fps, crf=option)
    return path.with_suffix(".mp4")


def render_group(base, looks, n_frames, workdir, prefix):
    """Render the looks of one scene in one pass into .npy memmaps; return paths and truth."""
    files = [workdir / f"{prefix}-{i}.npy" for i in range(len(looks))]
    maps = [np.lib.format.open_memmap(f, mode="w+", dtype=lk.camera.dtype, shape=(n_frames, *lk.frame_shape))
            for f, lk in zip(files, looks)]
    tl, cl = [], []
    k = 0
    for chunks, tdf, cdf in iter_render_looks(base, looks, n_frames, seed=SEED):
        for m, c in zip(maps, chunks):
            m[k:k + len(c)] = c
        k += len(chunks[0])
        tl.append(tdf)
        cl.append(cdf)
    for m in maps:
        m.flush()
    del maps
    return files, pd.concat(tl, ignore_index=True), pd.concat(cl, ignore_index=True)


def pair_looks(names, n_frames, workdir):
    """The pair cases ``names`` (PAIR_CASES) rendered in one pass (640 columns up to 300
    frames, else 1024): ``(looks, truth tracers, cells' distance maps, videos)``, videos
    as :func:`written_videos` yields them."""
    cols = 640 if n_frames <= 300 else 1024
    looks = [(n, pair_scene(cols, **PAIR_CASES[n][0]), *PAIR_CASES[n][1:]) for n in names]
    files, tt, tc = render_group(pair_scene(cols), [lk[1] for lk in looks], n_frames, workdir, "pair")
    return looks, tt, cell_distance_maps(pair_scene(cols), tc), written_videos(looks, files, workdir)


def written_videos(cases, files, workdir):
    """Each case ``(name, look, container, option)`` of a :func:`render_group` written in its
    container when reached: yields ``(case, video path)``, one raw memmap deleted per video."""
    for case, f in zip(cases, files):
        name, look, container, option = case
        frames = np.load(f, mmap_mode="r")
        path = write_video(workdir / name, frames, container, option, look.fps)
        del frames
        f.unlink()
        yield case, path


def walls_found(result, video, scene):
    """(top, bottom) rows at the middle column as the pipeline used them, or None."""
    from ptv.detect import estimate_background, find_walls

    rows, cols = scene.frame_shape
    xm = (cols - 1) / 2
    w = result.summary.get("walls_px")
    if w is not None:  # reported by the pipeline ([top, bottom] at x = 0, optional tilt)
        if isinstance(w, dict):
            top, bottom, tilt = w.get("top"), w.get("bottom"), w.get("tilt", 0.0) or 0.0
        else:
            top, bottom = w[0], w[1]
            tilt = w[2] if len(w) > 2 else 0.0
        if top is None or bottom is None:
            return None
        return top + tilt * xm, bottom + tilt * xm
    bg = result.background if result.background is not None else estimate_background(video, warn=False).image
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        walls = find_walls(bg, um_per_px=scene.um_per_px, channel_width_um=scene.channel_width_um, warn=False)
    plausible = bool(walls) and abs(walls.tilt_deg) <= 5.0 and (
        walls.um_per_px_from_width is None or abs(walls.um_per_px_from_width / scene.um_per_px - 1) <= 0.15)
    if not plausible:
        return None
    return float(walls.top[0] + walls.top[1] * xm), float(walls.bottom[0] + walls.bottom[1] * xm)


def cell_distance_maps(scene, truth_c):
    """Per frame, the distance (um) of every pixel from the truth cells' outlines (once per scene)."""
    from bench_near_cells import silhouettes

    if not scene.cells:
        return {}
    return silhouettes(truth_c, list(scene.cells), scene.frame_shape, scene.um_per_px,
                       -scene.y_axis_px * scene.um_per_px)


def score(result, video, scene, truth_t, sil, compressed):
    s = result.summary
    rows, cols = scene.frame_shape
    out = {}
    # walls
    true_top, true_bot = scene.walls_px
    in_view = true_top >= -0.5 and true_bot <= rows - 0.5
    found = walls_found(result, video, scene)
    if found is None:
        out["walls"] = "oov" if not in_view else "none"
        out["walls_ok"] = not in_view
    elif not in_view:
        out["walls"] = "false"
        out["walls_ok"] = False
    else:
        err = max(abs(found[0] - true_top), abs(found[1] - true_bot))
        out["walls"] = f"{err:.2f}"
        out["walls_ok"] = err <= GOALS["walls_px"]
    # polarity
    out["polarity"] = s.get("polarity")
    out["polarity_ok"] = s.get("polarity") == scene.optics.polarity
    # cells
    n_true = len(scene.cells)
    cells = s.get("cells") or []
    out["cells"] = f"{len(cells)}/{n_true}"
    shapes_ok = all(c.get("shape") == "croissant" for c in cells)
    out["cells_ok"] = len(cells) == n_true and shapes_ok
    if not shapes_ok:
        out["cells"] += "!"
    if n_true >= 2:
        d = s.get("d_rbc_um")
        true_d = scene.gaps_um()[0]
        out["d_err"] = f"{d - true_d:+.2f}" if d is not None else "-"
        out["d_ok"] = d is not None and abs(d - true_d) <= GOALS["d_rbc_um"]
    else:
        out["d_err"], out["d_ok"] = "", True
    # tracers
    tracks = result.tracks.reset_index(drop=True)
    n_want = n_hit = 0
    tid = np.full(len(tracks), -1, dtype=np.int64)
    near = np.zeros(len(tracks), bool)
    tr_by_frame = {int(f): g for f, g in truth_t.groupby("frame")}
    for f, g in tracks.groupby("frame"):
        t = tr_by_frame.get(int(f))
        if t is None or len(t) == 0:
            continue
        d, j = cKDTree(t[["x", "y"]].to_numpy()).query(g[["x", "y"]].to_numpy(), distance_upper_bound=1.0)
        ok = np.isfinite(d)
        idx = g.index.to_numpy()
        pos = tracks.index.get_indexer(idx)
        tid[pos[ok]] = t["particle"].to_numpy()[j[ok]]
        near[pos[ok]] = True
    false_ids = -1 - np.arange(len(tracks))
    tid = np.where(near, tid, false_ids)
    tracks_by_frame = {int(f): g[["x", "y"]].to_numpy() for f, g in tracks.groupby("frame")}
    n_want_w = n_hit_w = 0  # the same with the tracers within 1 um of a wall counted too
    for f, t in tr_by_frame.items():
        want = t["in_focus"].to_numpy() & (t["x"].to_numpy() >= 3) & (t["x"].to_numpy() <= cols - 4)
        if f in sil:
            dist = sil[f]
            iy = np.clip(np.rint(t["y"].to_numpy()).astype(int), 0, rows - 1)
            ix = np.clip(np.rint(t["x"].to_numpy()).astype(int), 0, cols - 1)
            want &= dist[iy, ix] >= 1.0
        y = t["y"].to_numpy()
        interior = np.minimum(y - true_top, true_bot - y) * scene.um_per_px >= WALL_CLEARANCE_UM
        if not want.any():
            continue
        pts = tracks_by_frame.get(f)
        hit = np.zeros(len(t), bool)
        if pts is not None and len(pts):
            d, _ = cKDTree(pts).query(t[["x", "y"]].to_numpy()[want], distance_upper_bound=1.0)
            hit[np.flatnonzero(want)] = np.isfinite(d)
        n_want_w += int(want.sum())
        n_hit_w += int(hit.sum())
        n_want += int((want & interior).sum())
        n_hit += int((hit & interior).sum())
    out["recall"] = n_hit / n_want if n_want else float("nan")
    out["recall_w"] = n_hit_w / n_want_w if n_want_w else float("nan")
    out["recall_ok"] = out["recall"] >= GOALS["recall"]
    if len(tracks):
        acc = link_accuracy(tracks.assign(true_id=tid), memory=3)
        out["link_recall"], out["precision"] = acc["recall"], acc["precision"]
        out["dprec"] = float(near.mean())
    else:
        out["link_recall"] = out["precision"] = out["dprec"] = float("nan")
    out["link_recall_ok"] = out["link_recall"] >= GOALS["link_recall"]
    goal_p = GOALS["precision_compressed"] if compressed else GOALS["precision"]
    out["precision_ok"] = out["precision"] >= goal_p
    # period
    if n_true >= 2:
        per = s.get("period_s")
        out["period"] = f"{per / PERIOD_S - 1:+.1%}" if per else "-"
        out["period_ok"] = bool(per) and abs(per / PERIOD_S - 1) <= GOALS["period"]
        out["n_orbits"] = len(s.get("orbits") or [])
    else:
        out["period"], out["period_ok"], out["n_orbits"] = "", True, ""
    out["notes"] = s.get("notes") or []
    return out


def analyse(path, scene, truth_t, sil, compressed, polarity):
    video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px,
                           channel_width_um=scene.channel_width_um, channel_depth_um=scene.channel_depth_um)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = ptv.analyze_video(video, processes=1,
                                   polarity=scene.optics.polarity if polarity == "given" else "auto")
    dt = time.perf_counter() - t0
    out = score(result, video, scene, truth_t, sil, compressed)
    out["time_s"] = dt
    return out


def mark(ok):
    """A goal's mark beside its number: "*" when missed."""
    return " " if ok else "*"


def num(v):
    """A fraction in a table column (3 decimals, "nan" when undefined)."""
    return "  nan" if not np.isfinite(v) else f"{v:.3f}"


def fmt_row(name, r):
    return (f"{name:22s} {r['walls']:>6s}{mark(r['walls_ok'])} {str(r['polarity']):>6s}{mark(r['polarity_ok'])} "
            f"{r['cells']:>5s}{mark(r['cells_ok'])} {r['d_err']:>6s}{mark(r['d_ok'])} "
            f"{num(r['recall'])}{mark(r['recall_ok'])} {num(r['recall_w'])}  "
            f"{num(r['link_recall'])}{mark(r['link_recall_ok'])} "
            f"{num(r['precision'])}{mark(r['precision_ok'])} {num(r['dprec'])}  "
            f"{r['period']:>7s}{mark(r['period_ok'])} {str(r['n_orbits']):>3s} {r['time_s']:5.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="270 frames and fewer cases")
    ap.add_argument("--frames", type=int, default=None, help="frames per video (default 540, quick 270)")
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all, or the quick list)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the videos in this folder")
    ap.add_argument("--notes", action="store_true", help="print the pipeline's notes of every case")
    ap.add_argument("--polarity", choices=("auto", "given"), default="auto",
                    help="auto (default: as a user without a sidecar) or given (the true polarity passed, "
                         "as a sidecar would: isolates the other axes)")
    args = ap.parse_args(argv)
    n_frames = args.frames or (270 if args.quick else 540)
    cols = 640 if n_frames <= 300 else 1024  # the pair in view throughout (30 um + 3 mm/s x duration + 22 um)
    if args.cases:
        wanted = args.cases.split(",")
        unknown = sorted(set(wanted) - set(PAIR_CASES) - set(OTHER_CASES))
        if unknown:
            ap.error(f"unknown case {unknown[0]!r}; cases: {', '.join(list(PAIR_CASES) + list(OTHER_CASES))}")
    else:
        wanted = list(QUICK_PAIR + QUICK_OTHER) if args.quick else list(PAIR_CASES) + list(OTHER_CASES)
    h264 = h264_encoder()
    for name in [n for n in wanted if n.startswith("h264-")]:
        if h264 is None:
            print(f"{name}: skipped (no H.264 encoder: install PyAV)")
            wanted.remove(name)
    workdir = args.keep or Path(tempfile.mkdtemp(prefix="bench_robustness."))
    workdir.mkdir(parents=True, exist_ok=True)
    try:
        run(args, wanted, n_frames, cols, h264, workdir)
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)


def run(args, wanted, n_frames, cols, h264, workdir):
    t_start = time.perf_counter()
    groups = []  # (base scene, [(name, look scene, container, option)])
    pair = [(n, pair_scene(cols, **PAIR_CASES[n][0]), *PAIR_CASES[n][1:]) for n in PAIR_CASES if n in wanted]
    if pair:
        groups.append((pair_scene(cols), pair))
    for n in OTHER_CASES:
        if n not in wanted:
            continue
        kind, scene_opts, look, container = OTHER_CASES[n]
        if kind == "cluster":
            sc = pair_scene(cols, **scene_opts, **look)
        else:
            sc = make_scene(kind, frame_shape=(ROWS, cols), tracers_in_view=20, v_rbc_mm_s=V_RBC, **scene_opts,
                            **look)
        groups.append((sc, [(n, sc, container, None)]))
    print(f"bench_robustness: {n_frames} frames per video, {ROWS} x {cols} px (pair d_RBC {D_RBC} um, "
          f"v_RBC {V_RBC} mm/s, period {PERIOD_S * 1e3:.0f} ms), seed {SEED}; polarity {args.polarity}; "
          f"H.264 encoder: {h264}" + (f"; videos in {workdir}" if args.keep else ""))
    print("goals: walls <= 1 px, polarity right, cells right (ids/true, ! a wrong shape), d_RBC +-0.3 um, "
          "recall >= 0.95, link recall >= 0.93, link precision >= 0.98 (0.95 compressed), period +-5 %; * = missed")
    head = (f"{'case':22s} {'walls':>7s} {'polar':>7s} {'cells':>6s} {'d_err':>7s} {'recall':>6s}  {'rec_w':>5s}  "
            f"{'lrec':>6s} {'lprec':>6s} {'dprec':>5s}  {'period':>8s} {'orb':>3s} {'t_s':>5s}")
    rows_out = []
    for base, cases in groups:
        t0 = time.perf_counter()
        files, truth_t, truth_c = render_group(base, [c[1] for c in cases], n_frames, workdir,
                                               cases[0][0] if len(cases) == 1 else "pair")
        t_render = time.perf_counter() - t0
        print(f"\nrendered {len(cases)} look(s) of the {base.kind} scene ({base.frame_shape[0]} x "
              f"{base.frame_shape[1]}) in {t_render:.0f} s", flush=True)
        sil = cell_distance_maps(base, truth_c)
        print(head)
        for (name, look, container, _), path in written_videos(cases, files, workdir):
            r = analyse(path, look, truth_t, sil, container in ("mjpeg", "h264"), args.polarity)
            rows_out.append((name, r))
            print(fmt_row(name, r), flush=True)
    n_ok = {k: sum(r[f"{k}_ok"] for _, r in rows_out) for k in
            ("walls", "polarity", "cells", "d", "recall", "link_recall", "precision", "period")}
    print(f"\n{len(rows_out)} cases; goal met in: " + ", ".join(f"{k} {v}/{len(rows_out)}" for k, v in n_ok.items()))
    all_ok = [n for n, r in rows_out if all(r[f"{k}_ok"] for k in n_ok)]
    print(f"cases meeting every goal: {len(all_ok)}/{len(rows_out)}" + (f" ({', '.join(all_ok)})" if all_ok else ""))
    if args.notes:
        for name, r in rows_out:
            for note in r["notes"]:
                print(f"  {name}: {note}")
    print(f"total {time.perf_counter() - t_start:.0f} s")


if __name__ == "__main__":
    main()
