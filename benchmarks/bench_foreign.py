"""ptv.analyze_video on footage ptv.synth did not render: the independent renderer of the tests.

Run:  python benchmarks/bench_foreign.py [--cases a,b,...] [--frames N] [--keep DIR] [--notes]

``tests/_foreign.py`` draws the physics of issue 15 (a 12 x 10 um duct at 0.23 um/px and
9000 frames/s, a pair of croissant-like cells at constant speed, dark 250 nm tracers
with defocus and motion blur, shot and read noise) by other means than ptv.synth: its
own cell outline, wall styles, camera and illumination faults.  ``tests/
test_foreign_footage.py`` checks four looks; this benchmark sweeps more of them, one
axis at a time from the test's first case (PDMS darker than the plasma, 8-bit, filled
cells, v_RBC 1 mm/s, d = 10 um, T = 40 ms), and a few combinations: walls (step either
sign, line, halo), cells (filled, rim only, faint), the camera (16 bit, few photons,
near saturation), the lamp (flicker, vignetting, a gradient), faint tracers, the flow
from right to left, compression (MJPEG, H.264), other gaps and speeds, one cell.

Each video is opened with what a user knows (fps, um/px; channel width and depth are
the defaults 12 x 10 um) and analysed with ``ptv.analyze_video(video, processes=1)``;
per case: walls (max error of the two rows against the truth, px), polarity, cells
found (ids / true, ``!`` when a shape is wrong), d_RBC error (um), v_RBC error,
in-focus recall (truth tracers with |z| < 1 um, visible, >= 1 um from the walls and
from the cells' boxes, found by a track position within 1 px in the same frame), link
recall and precision (``ptv.track.link_accuracy``, each position given the id of the
truth tracer within 1 px), and the period's error against the imposed one, with the
number of orbits it rests on and whether a note qualifies it.  The goals of issue 15
are marked (``*`` a miss).

Measured on 23 December 2026 (the merged code of that evening, this 2-core machine at
load ~2, 328 s): walls, polarity, cells and shapes right in 23/23 cases, d_RBC within
0.3 um in 22/23 (H.264 at crf 20: +2.25 um, the rear's dimple taken 2 um too deep) and
the period within 0.3 % in all 22 pairs; but recall met 0.95 only with one cell
(0.979) and link precision its goal in 13/23: the crowded vortex (12 trapped tracers on
crossing loops in the gap; in-focus tracers 2-3 px from a neighbour found in 0.13 of
the frames, one detection between the two), with no split step under the Gaussian
noise model, which the photon-transfer fit falls back to on these two-level (PDMS and
plasma) backgrounds.  Every case met every goal in 1/23 (one-cell).

Then the split for dark spots under the Gaussian model, its joint refit with more
steps (the stall rule had rejected both spots of most close pairs), the frame's
dispersion as the lower quartile of its windows' chi-square, and a split kept only
where it explains its window (``ptv.detect._fits._split``; same evening, load ~13,
1653 s): every goal in 14/23 cases; recall >= 0.95 in 19/23, link precision in 15/23;
walls, cells, d_RBC and period as before.  Recall / link precision before -> after:
base 0.925 / 0.983 -> 0.974 / 0.984, step-bright 0.911 / 0.979 -> 0.959 / 0.978, line
0.910 / 0.977 -> 0.962 / 0.976, halo 0.925 / 0.980 -> 0.969 / 0.980, 16bit 0.921 /
0.977 -> 0.970 / 0.981, d6-T25 0.880 / 0.973 -> 0.912 / 0.977, v3-T20 0.914 -> 0.947,
bright16+faint+vign 0.911 / 0.956 -> 0.966 / 0.959, one-cell 0.979 -> 0.989;
few-photons 0.877 / 0.972 -> 0.880 / 0.972 (its frames' lower-quartile dispersion
stays above the gate of 2: not split) and h264-crf20 unchanged (not split).  The
precision misses left (0.976-0.978 in line, step-bright, faint-tracers,
halo+rim+flicker, d6-T25; 0.959 in bright16+faint+vign) were misses before, within
0.001 of their earlier value or better.
With the 7 cases added the same night (the fluorescence look, a slipper, other
optics) and the merged code of all helpers (the cells' flat-body rear: h264-crf20
d_RBC +2.25 -> +0.06 um; the own-sigma refit before the split off by default), 30 cases,
845 s at load 2-4: every goal in 18/30; walls, polarity, cells and shapes 30/30, d_RBC
27/27, period 27/27, recall 23/30, link precision 19/30.
The photon-transfer fit on these two-level backgrounds (24 December 2026, the night's
tracers work): the in-channel temporal variance was inflated by the objects crossing it
(the base look at 540 frames: 14-19 ADU^2 against the camera's 13.3; the PDMS's 8.7
right), and Theil-Sen over 24 bins clustered at two levels gave a negative slope, so
the pipeline fell back to the Gaussian model.  ``ptv.detect._noise.OBJECT_FREE_PTC``
(off by default) leaves out each pixel's samples with an object near it and fits over
distinct levels: base gain 0.0844 ADU/e (truth 0.085), step-bright 0.0831, line 0.0902,
halo 0.0888, few-photons 1.011 (1.02), 16bit 1.354 (1.365), fluorescence 0.2523 (0.255),
all "poisson"; ep on the base look's in-focus lone tracers (200 frames, /tmp script in
the report): spread 0.90 under that model, 0.76 under the Gaussian one.  But the
pipeline under the Poisson model it then chooses detects more than the tracers (its
filtered frame's spread taken as the known 0.5; the Gaussian model measures it, 1.5x
that on the base look): rows below, each case old (Gaussian) -> OBJECT_FREE_PTC on ->
both it and ``ptv.detect._candidates._POISSON_EMPIRICAL_FLOOR`` (the measured spread
as a floor; off by default: it costs recall on dense frames of spots), recall / link
precision, 540 frames, the same code otherwise, run one after the other at load ~10:

    base            0.974 / 0.984  ->  0.972 / 0.979*  ->  0.973 / 0.985
    step-bright     0.958 / 0.978* ->  0.965 / 0.968*  ->  0.963 / 0.981
    halo            0.969 / 0.981  ->  0.965 / 0.901*  ->  0.965 / 0.981
    fluorescence    0.931*/ 0.932* ->  0.877*/ 0.929*  ->  0.952 / 0.944*
    16bit           0.970 / 0.981  ->  0.974 / 0.978*  ->  0.971 / 0.986
    few-photons     0.879*/ 0.972* ->  0.860*/ 0.972*  ->  0.764*/ 0.967*
    fluorescence-dim 0.931*/ 0.945* -> 0.933*/ 0.928*  ->  0.937*/ 0.934*
    40x-0.35um      0.932*/ 0.977* ->  0.914*/ 0.977*  ->  0.919*/ 0.979*

(walls, polarity, cells, d_RBC and period unchanged in every row.)  Net: with both on,
3 goals gained (step-bright and 16bit precision, fluorescence recall), few-photons'
recall lost (0.879 -> 0.764: the floor, the measured spread of a frame at 150 e/px);
not a default yet.  The halo look's
false positions with the Poisson model alone: defocused tracers (|z| 1-5 um) 3-8 px
inside the walls, fitted 1-1.5 px towards the axis (1200 of 1259).

The merged code of 24 December 2026 (6d7c6f4; 979 s at load
2-3 with CI running; 35 cases, 5 new: a tilted channel, dust, a CMOS sensor's defects, a
train of three cells): every goal in 23/35; walls, polarity, cells, shapes, d_RBC and
period in every case.  Against the night before: the split's block-wise refits, the wall
band flattened before the tracer detector, the stuck objects' tracks dropped (dust-10
link precision 0.744 -> 0.976, cmos-fpn-hot 0.690 -> 0.988), a train's gaps measured
apart.  "n": the period comes with a note (orbits rejected as outliers, partial orbits):

    base                  0.08    dark    2/2   +0.07   -0.0%  0.972  0.988  0.985    +0.2%n   11  13.2
    step-bright           0.03    dark    2/2   +0.07   +0.0%  0.962  0.986  0.981     +0.1%   12  12.7
    line                  0.20    dark    2/2   +0.07   +0.0%  0.967  0.987  0.983     -0.0%   10  12.8
    halo                  0.00    dark    2/2   +0.07   +0.0%  0.972  0.987  0.984     +0.2%   11  10.5
    rim-cells             0.07    dark    2/2   -0.01   -0.0%  0.966  0.988  0.985    +0.2%n    8  19.1
    faint-cells           0.08    dark    2/2   +0.05   -0.0%  0.970  0.988  0.985     -0.1%   11   8.1
    16bit                 0.06    dark    2/2   +0.07   -0.0%  0.972  0.988  0.983    -0.1%n   10  12.9
    few-photons           0.07    dark    2/2   +0.03   +0.0%  0.880* 0.978  0.972*    -0.1%   12   6.4
    near-saturation       0.05    dark    2/2   +0.07   -0.0%  0.971  0.988  0.986     +0.2%   13  12.3
    flicker-5             0.07    dark    2/2   +0.07   -0.0%  0.973  0.987  0.985     -0.1%   10  10.4
    vignetting-20         0.06    dark    2/2   +0.07   -0.0%  0.966  0.987  0.983    +0.3%n    9  12.9
    gradient-30           0.06    dark    2/2   +0.07   -0.0%  0.971  0.988  0.986    +0.0%n   10  18.2
    faint-tracers         0.07    dark    2/2   +0.07   -0.0%  0.961  0.981  0.979*   -0.1%n   10  11.5
    right-to-left         0.08    dark    2/2   +0.07   -0.0%  0.972  0.988  0.985    +0.2%n   11  10.3
    mjpeg-q80             0.07    dark    2/2   +0.07   -0.0%  0.968  0.987  0.985    +0.2%n   10  20.6
    h264-crf20            0.11    dark    2/2   +0.06   +0.0%  0.798* 0.983  0.907*   -0.1%n    8  17.9
    d6-T25                0.07    dark    2/2   +0.07   -0.0%  0.916* 0.986  0.977*    -0.0%   18  20.8
    d14-T55               0.08    dark    2/2   +0.07   +0.0%  0.976  0.993  0.991    -0.1%n    8  20.1
    v3-T20                0.07    dark    2/2   +0.07   -0.0%  0.946* 0.987  0.983     -0.0%   14  25.2
    one-cell              0.07    dark    1/1           -0.0%  0.990  0.996  0.992                 13.2
    fluorescence          0.28  bright    2/2   +0.07   -0.0%  0.934* 0.984  0.948*    +0.0%   10  15.5
    fluorescence-dim      0.27  bright    2/2   +0.07   -0.0%  0.931* 0.988  0.982    -0.1%n   10  11.2
    40x-0.35um            0.03    dark    2/2   +0.08   -0.0%  0.940* 0.986  0.981    +0.3%n   11  12.1
    100x-0.15um           0.09    dark    2/2   +0.09   -0.0%  0.973  0.993  0.981     +0.0%   13  34.0
    fps-4500              0.07    dark    2/2   +0.07   -0.0%  0.965  0.987  0.985     +0.1%   12  11.6
    slipper               0.08    dark    1/1           +0.0%  1.000  0.996  0.993                 15.9
    slipper-v3            0.08    dark    1/1           -0.0%  0.999  0.997  0.992                 19.8
    halo+rim+flicker      0.01    dark    2/2   -0.01   +0.0%  0.968  0.987  0.983    +0.1%n   11  22.6
    bright16+faint+vign   0.04    dark    2/2   +0.05   -0.0%  0.965  0.978  0.962*   +0.1%n   10  17.7
    line+mjpeg+mirror     0.20    dark    2/2   +0.07   +0.0%  0.970  0.987  0.985    +0.2%n   12  20.6
    tilt-2                0.07    dark    2/2   +0.07   -0.0%  0.965  0.987  0.985     -0.1%   10  20.9
    tilt-3+bright16       0.07    dark    2/2   +0.06   -0.1%  0.968  0.985  0.979*   +0.2%n   10  26.8
    dust-10               0.07    dark    2/2   +0.07   +0.0%  0.955  0.982  0.976*   +0.2%n   10  19.1
    cmos-fpn-hot          0.06    dark    2/2   +0.07   -0.0%  0.955  0.990  0.988     +0.0%   12  18.7
    train-3               0.08    dark    3/3   +0.07   -0.0%  0.961  0.985  0.970*   +0.0%n    5  39.3

Where the missed in-focus tracers go (24 December, "recall": ``benchmarks/
bench_recall_loss.py``, the pipeline's own stages recorded, 270 frames): none is
outside the mask and, but for few-photons (4.7 % of the wanted tracers under the
threshold, significance ~5.5 at 150 e/px), none is too faint; nearly all are
crowded, another tracer within 3 px: no candidate of their own (a neighbour's peak,
1.4-5.7 %) or one detection between the two (1-4.6 %).  Besides, detections dropped
by the cells' row mask although >= 1 um from the cells' boxes (fluorescence 8.3 %,
h264-crf20 6.7 %, v3-T20 2.4 %, d6-T25 1.8 %: not looked into, the cell stage's) and
H.264's stale copies (2.5 %).  So the split: a second spot is now looked for from 1 px
(1 sigma) of the fitted centre with a score of 5, not from 2 px (1.5 sigma) with 6
(``ptv.detect._fits._SPLIT_T``, ``_SPLIT_MIN_DISTANCE``; a fit to two spots 2-3 px
apart sits between them, each 1-1.5 px off its centre).  Run one after the other on
the same code but those constants (old first, 477 s, then 364 s; load 7-9), recall /
link precision old -> new: base 0.972 / 0.985 -> 0.982 / 0.991, few-photons 0.880 /
0.972 -> 0.897 / 0.974, fluorescence 0.934 / 0.948 -> 0.964 / 0.953, fluorescence-dim
0.931 / 0.982 both (Gaussian model for its bright spots: no split, below), 40x-0.35um
0.940 / 0.981 -> 0.947 / 0.982, d6-T25 0.916 / 0.977 -> 0.934 / 0.984, v3-T20 0.946 /
0.983 -> 0.953 / 0.986, h264-crf20 0.798 / 0.907 both (its windows' dispersion above
the split's gate of 2); walls, polarity, cells, d_RBC and period as before.  Misses
left: few-photons (faint tracers, and pairs under 2.5 px), fluorescence-dim (bright
spots under the Gaussian model are never split: a window's own shot noise fails the
chi-square there), d6-T25 and 40x-0.35um (pairs under 2 px), H.264.  The same
change on bench_robustness (``--cases baseline,fluorescence,h264-crf18,saturated,
mjpeg-q50``, old -> new): recall baseline 0.967 -> 0.972, mjpeg-q50 0.961 -> 0.968,
fluorescence 0.980 -> 0.987, saturated 0.973 and h264-crf18 0.842 both, link precision
0.994-0.999 both; ``bench_detect.py --dense --frames 20``: RMSE/bound 1.010 both, recall
1.000, false detections 0 -> 0.05 per frame, ptv's defaults 2.26 -> 2.09 x trackpy.

What the precision misses are (24 December 2026, the "precision" helper, h/precision at
476be73; ``python benchmarks/bench_precision.py --bench foreign --cases d6-T25,base,
few-photons,fluorescence,dust-10,train-3``: the wrong links by kind, with that day's two
precision fixes off and on, 540 frames).  Not detections of something else: the wrong
links are id switches between true tracers (base 194 of 249, few-photons 239 of 277,
d6-T25 218 of 361, dust-10 271 of 403, train-3 248 of 620; nearly all between trapped
tracers, one frame apart: the crowded vortex's crossing loops) and links to a false
position that lies 1-2 px from a tracer (a tracer fitted 1-2 px off, or one detection
between two close ones: base 15, d6-T25 91, train-3 236 of 238 false positions);
fluorescence alone has false positions far from any tracer (304 beyond 7 px, 269 of its 751
by defocused tracers).  The fixes (ring points, wall movers) change no row by more than
0.001 (d6-T25 link precision 0.977 -> 0.976, recall 0.916 both, after the ring centre's
raw-frame rule; without it the crowd cost d6-T25 0.02 of recall).  Left for the linker
(``ptv.track._link``: the vortex's crossings) and the close pairs' split.

All 37 cases on main after that day's merges (24 December 2026, 04:20-04:31 UTC, the lead,
main 39d0fe7's detection and tracking, load 2-4, 655 s): **27/37 meet every goal** (23/35 the
day before); walls, polarity, cells, shapes, d_RBC and period right in every case.  Misses:
recall few-photons 0.896, h264-crf20 0.797, d6-T25 0.933, fluorescence-dim 0.931, 40x-0.35um
0.947; link
precision few-photons 0.974, h264-crf20 0.907 (compressed: 0.95), fluorescence 0.953,
100x-0.15um 0.980 (just under), bright16+faint+vign 0.969, train-3 0.974, enter 0.972 (the new
case: the pair entering the view; leave meets every goal).  Met now that missed the day before:
faint-tracers, v3-T20, tilt-3+bright16, dust-10 (d6-T25's link precision, 0.984); 100x-0.15um's
link precision fell under 0.98.

The "recall" helper (24 December 2026, h/recall; the six miss cases, the code of main
95758b5 with the noise-model fix off (a wrapper setting ``ptv.detect._frame_noise.
_CODEC_ZEROS = 1.1``) then on, run one after the other, load 8-9 then 2-4, 540 frames).
Where the misses go (``bench_recall_loss.py``, 270 frames): few-photons 4.9 % of its
wanted tracers under the threshold of 6 (significance ~5.5) and 6 % crowded pairs;
H.264 4.8 % "neigh", 2.6 % "fit", 3.6 % "off", all crowded, then the cells' row mask
(6.7 %) and stale copies (2.5 %).  The H.264 frames' pixel noise was estimated as 0
(82 % of the neighbour differences are 0 after the codec: the model's floor of 1e-12
ADU^2, every window's chi-square 30-1e7 times its dof, so never split, and ep 1e3-1e6
times too small); such frames now get the variance their matched filter sees
(``_frame_noise._CODEC_ZEROS``, 5-10 ADU^2 here), and the split runs on them.  Recall
/ link recall / link precision, off -> on: h264-crf20 0.797 / 0.983 / 0.907 -> 0.846 /
0.977 / 0.894 (its locate_block 3.2 -> 6.4 ms/frame CPU on its frames: the split);
base, few-photons, fluorescence-dim, 40x-0.35um and d6-T25 identical (0.982 / 0.991,
0.896 / 0.974, 0.931 / 0.982, 0.947 / 0.982, 0.933 / 0.984; raw frames do not take the
new branch); walls, polarity, cells, d_RBC and period unchanged in all six.
bench_robustness, same two runs: h264-crf18 recall 0.835 -> 0.873 (link precision
0.993 -> 0.992), h264-crf23 0.761 -> 0.798 (0.842 -> 0.831), baseline 0.972 / 0.998
both.  The faint spots: ``threshold="auto"`` (the false-alarm threshold of the
significance map, ``_candidates.false_alarm_threshold``, 4.6 on these channels, under
the Poisson model) gives few-photons 0.888 -> 0.934 at 270 frames (link precision 0.973
both) but costs 16bit's link precision 0.988 -> 0.973 (defocused tracers admitted and
fitted off): opt-in, not the default (``_locate_block.DEFAULT_THRESHOLD``).  Misses
left: crowded pairs under 2-2.5 px (every case: the split's), fluorescence-dim's
bright spots under the Gaussian model (no split), H.264's cell mask and stale copies.

The link precision misses by cause (24 December 2026, the "linker" helper, h/linker on
95758b5; ``benchmarks/bench_switches.py``: each case's linker input recorded once, linked
again off and on, the wrong links classified against the truth).  Id switches are
frame-to-frame links (73-94 %; across missed frames 6-27 %) between two trapped tracers
running 1.6-1.7 px apart (median; 73-91 % under 2 px) at 0.04-0.17 px/frame relative to
each other, where the detector gives one spot between the two: which tracer that spot is
within 1 px of decides the score.  But in fluorescence, bright16+faint+vign, enter,
train-3 (half) and 100x-0.15um most wrong links are false positions, not switches
(fluorescence 853 of 1040, 100x 333 of 372).  Fluorescence's: tracks 1.7-2.5 px inside the
walls moving with the cells (the glow's edge darkened by a passing cell), now dropped as
wall movers (``ptv.track._wall_movers``: the band 0.6 um wide, not 1.5 px).  The others':
positions 1-1.5 px off a tracer inside otherwise accurate tracks (crowded spots, a
detection's matter).  Side by side, the wall band of 1.5 px (before) and of 0.6 um (after),
the same code otherwise, one run after the other (load 8-12):

    fluorescence     0.28 bright 2/2 +0.07 -0.0%  0.964  0.986  0.953* -0.1%n 12  ->  0.964  0.987  0.966*  -0.1%n 12
    fluorescence-dim 0.27 bright 2/2 +0.07 -0.0%  0.931* 0.988  0.982  -0.1%n 10  ->  unchanged
    base             0.08   dark 2/2 +0.07 -0.0%  0.982  0.993  0.991  +0.0%n 11  ->  unchanged
    40x-0.35um       0.03   dark 2/2 +0.08 -0.0%  0.947* 0.986  0.982  +0.3%n 10  ->  unchanged
    100x-0.15um      0.09   dark 2/2 +0.09 -0.0%  0.974  0.992  0.980* -0.2%  12  ->  unchanged

An ambiguity rule in the linker (``ptv.track._link.AMBIGUITY``, off by default: a link
refused when the best assignment without it costs under M px^2 more; the spots two tracks
meet at left out, the tracks going on by memory) gives link precision +0.004-0.008 and
costs in-focus recall 0.005-0.018 at M = 1 (train-3 0.974 -> 0.982 and 100x 0.980 -> 0.984
would meet the goal, enter 0.953 -> 0.948 and fluorescence 0.964 -> 0.948 would miss
recall's): the spots left out are found positions of both tracers.  Not a default; the
close pairs' split in the detector is where these links are won.

The cells' mask and the close pairs' split on the whole matrix (24 December 2026, h/robust on
73f53c3 = main + h/mask + h/split; load 4-5; ``python benchmarks/bench_cell_mask.py --matrix
foreign main,both --cases <all 37, the misses first>``, 09:11-09:38 UTC, 1654 s, each video
analysed once per setting in one process; settings as in bench_robustness's docstring: main =
main's quarter mask, one split round, the median sigma; both = the branch's thick-faint mask,
two rounds, the lower-quartile sigma).  Every goal met: **main 27/37, both 28/37** (main's
misses as listed above; both wins d6-T25, 100x-0.15um, train-3, enter and loses 16bit, dust-10,
cmos-fpn-hot).  Recall / link recall / link precision, main -> both, where they differ in a goal:

    d6-T25        0.932* 0.988 0.984  -> 0.964 0.989 0.989     few-photons  0.897* 0.977 0.973* -> 0.850* 0.980 0.976*
    100x-0.15um   0.974  0.992 0.979* -> 0.984 0.990 0.981     h264-crf20   0.902* 0.976 0.896* -> 0.936* 0.944 0.843*
    train-3       0.973  0.985 0.974* -> 0.986 0.992 0.988     16bit        0.981  0.989 0.986  -> 0.987  0.981 0.978*
    enter         0.953  0.986 0.971* -> 0.990 0.990 0.987     dust-10      0.979  0.987 0.983  -> 0.987  0.986 0.876*
    40x-0.35um    0.947* 0.986 0.982  -> 0.961 0.981 0.979*    cmos-fpn-hot 0.967  0.990 0.990  -> 0.937* 0.983 0.951*

Elsewhere both raises recall by 0.002-0.011 and lowers link precision by 0.002-0.009 (base
0.983 / 0.991 -> 0.987 / 0.983).  Each change apart, on the 11 cases where they differ
(``--matrix foreign rounds2,q25,mask`` 09:39-09:47 and ``maskr2,top`` 09:49-09:57 UTC; mask =
the thick-faint mask alone, rounds2 / q25 = one of h/split's two changes alone, maskr2 = both with
the median sigma, top = both with ``ptv.detect._fits._SIGMA_TOP``, the defaults of aa67046),
every goal met on those 11: main 4, both 5, rounds2 5, q25 4, mask 6, maskr2 7, top 7.  The
lower-quartile sigma alone (q25) loses dust-10 (link precision 0.957), cmos-fpn-hot (recall 0.931,
precision 0.951: its sigma came out at the fit's floor, 0.300 px) and few-photons' recall (0.850);
it alone wins train-3 and enter.  The mask alone wins d6-T25 (0.956 / 0.983) and 40x-0.35um
(0.957 / 0.980), loses nothing there.  Two rounds alone win 100x-0.15um (precision 0.981).
top against maskr2, recall / link precision:

    case           maskr2          top                case           maskr2          top
    dust-10        0.983 / 0.983   0.986 / 0.967*     train-3        0.980 / 0.975*  0.987 / 0.989
    cmos-fpn-hot   0.978 / 0.986   0.977 / 0.987      enter          0.968 / 0.972*  0.990 / 0.987
    few-photons    0.897*/ 0.973*  0.863*/ 0.975*     40x-0.35um     0.958 / 0.980   0.952 / 0.979*
    100x-0.15um    0.984 / 0.981   0.984 / 0.981      d6-T25         0.963 / 0.984   0.970 / 0.991
    16bit          0.986 / 0.985   0.985 / 0.981      h264-crf20     0.938*/ 0.898*  0.936*/ 0.843*
    base           0.987 / 0.992   0.988 / 0.987

top and maskr2 were not run on the other 26 cases (main and both meet the same goals there).

The whole matrix on main c082e43 (24 December 2026, 13:55-14:08 UTC, load 2.5-4, 742 s;
the code of bench_robustness's last table): **30/37** (this morning's main 27/37; the
merged split-top 29/37: dust-10's link precision 0.967 -> 0.988 by the recurring static
sites, ``ptv.track._stuck.recurring_sites``).  The rows that miss:

    case                  walls   polar  cells   d_err  v_err  recall   lrec  lprec    period orb  time
    few-photons           0.07    dark    2/2   +0.03   +0.0%  0.863* 0.981  0.975*   +0.1%n   12   9.4
    h264-crf20            0.11    dark    2/2   +0.06   +0.0%  0.902* 0.945  0.838*   -0.1%n   11   9.2
    d6-T25                0.07    dark    2/2   +0.07   -0.0%  0.946* 0.992  0.991    -0.1%n   10   6.8
    fluorescence          0.28  bright    2/2   +0.07   -0.0%  0.968  0.985  0.978*   -0.0%n   12   6.1
    fluorescence-dim      0.27  bright    2/2   +0.07   -0.0%  0.933* 0.987  0.983    +0.1%n   10   5.5
    40x-0.35um            0.03    dark    2/2   +0.08   -0.0%  0.942* 0.983  0.981    +0.1%n    7   6.2
    bright16+faint+vign   0.04    dark    2/2   +0.05   -0.0%  0.984  0.981  0.967*   -0.1%n   10  17.5

few-photons: the detections find 0.866 of the in-focus tracers at 150 e/px (their
significance 5-8 against the threshold of 6); over 180 frames it was 0.806 before the
cell-sized bright blobs stopped masking the gap (``ptv._cell_stage``: 0.892 after).

Hysteresis (24 December, afternoon, main 69acfe5 against c082e43's table above): the
gaps of up to 3 frames that the linker's memory bridged are filled from the spots in no
track and the weak spots (3 x 3 extrema above 4 sd that are no detection, fitted with
their neighbours' light; ``ptv.detect._weak``, ``ptv.track._fill``).  The whole matrix
(16:11-16:46 UTC, load 4-6, 2123 s): **30/37**, the rows that miss:

    case                  walls   polar  cells   d_err  v_err  recall   lrec  lprec    period orb  time
    few-photons           0.07    dark    2/2   +0.03   +0.0%  0.939* 0.981  0.976*   +0.1%n   11   8.1
    h264-crf20            0.11    dark    2/2   +0.06   +0.0%  0.909* 0.946  0.836*   -0.1%n   11 101.1
    d6-T25                0.07    dark    2/2   +0.07   -0.0%  0.947* 0.992  0.990    -0.1%n   10  36.4
    fluorescence          0.28  bright    2/2   +0.07   -0.0%  0.971  0.984  0.977*   -0.0%n   12  27.5
    fluorescence-dim      0.27  bright    2/2   +0.07   -0.0%  0.947* 0.987  0.983    +0.1%n   10  10.2
    100x-0.15um           0.09    dark    2/2   +0.09   -0.0%  0.985  0.989  0.979*   -0.0%n   13  19.0
    bright16+faint+vign   0.04    dark    2/2   +0.05   -0.0%  0.987  0.980  0.964*   -0.1%n    9  20.6

Against c082e43, recall / link precision: few-photons 0.863 / 0.975 -> 0.939 / 0.976,
fluorescence-dim 0.933 / 0.983 -> 0.947 / 0.983, 40x-0.35um 0.942 / 0.981 -> 0.957 / 0.981
(every goal now), 100x-0.15um link precision 0.981 -> 0.979 (a miss now: its weak spots,
fitted as in-focus ones, lie 0.5-1.5 px off the truth at 0.15 um/px, 12 % of the filled
positions over 1 px), bright16+faint+vign 0.967 -> 0.964, fluorescence 0.978 -> 0.977
(c082e43's other rows were not printed, so not compared here).  What is left of few-photons' and fluorescence-dim's
misses: pairs of trapped tracers 1.7-2.5 px apart that merge into one extremum (96 % of
the remaining short gaps); d6-T25's are gaps of over 8 frames (227 of its 318 misses),
74 % of them with a detection within 1 px that sits in a track shorter than
``min_track_length``.  A first version (a 1 px + 0.25 step gate, the disc's extrema
only) gave 28/37: 16bit 0.980 and 100x 0.978 link precision.
"""

import argparse
import dataclasses
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "benchmarks"))

import ptv  # noqa: E402
from _foreign import FPS, UM_PER_PX, ForeignScene, render  # noqa: E402
from bench_robustness import mark, num, write_video  # noqa: E402
from ptv.track import link_accuracy  # noqa: E402

GOALS = {"walls_px": 1.0, "d_rbc_um": 0.3, "recall": 0.95, "link_recall": 0.93, "precision": 0.98,
         "precision_compressed": 0.95, "period": 0.05}
BASE = ForeignScene()
# name: (scene options, container, codec option, mirrored)
CASES = {
    "base": ({}, "avi", None, False),
    "step-bright": ({"wall": "step_bright"}, "avi", None, False),
    "line": ({"wall": "line"}, "avi", None, False),
    "halo": ({"wall": "halo"}, "avi", None, False),
    "rim-cells": ({"cell_look": "rim"}, "avi", None, False),
    "faint-cells": ({"cell_look": "faint"}, "avi", None, False),
    "16bit": ({"bits": 16}, "tiff", None, False),
    "few-photons": ({"photons": 150.0, "read_noise_e": 3.0}, "avi", None, False),
    "near-saturation": ({"level": 0.93}, "avi", None, False),
    "flicker-5": ({"flicker": 0.05}, "avi", None, False),
    "vignetting-20": ({"vignetting": 0.2}, "avi", None, False),
    "gradient-30": ({"gradient_x": 0.3}, "avi", None, False),
    "faint-tracers": ({"tracer_contrast": 0.3}, "avi", None, False),
    "right-to-left": ({}, "avi", None, True),
    "mjpeg-q80": ({}, "mjpeg", 80, False),
    "h264-crf20": ({}, "h264", 20, False),
    "d6-T25": ({"d_um": 6.0, "period_s": 0.025}, "avi", None, False),
    "d14-T55": ({"d_um": 14.0, "period_s": 0.055}, "avi", None, False),
    "v3-T20": ({"v_rbc_mm_s": 3.0, "period_s": 0.020, "cols": 1024}, "avi", None, False),
    "one-cell": ({"cells": 1}, "avi", None, False),
    # fluorescence: dyed plasma glowing (300 e/px), PDMS and cells without dye, tracers bright; in-focus
    # tracers at 3x the glow (saturating the 8-bit camera) or at 2x
    "fluorescence": ({"mode": "fluorescence", "wall": "none", "photons": 300.0, "level": 0.3}, "avi", None, False),
    "fluorescence-dim": ({"mode": "fluorescence", "wall": "none", "photons": 300.0, "level": 0.3, "fluor_gain": 2.0},
                         "avi", None, False),
    # other optics: a 40x objective (0.35 um/px), a 100x (0.15 um/px), half the frame rate
    "40x-0.35um": ({"um_per_px": 0.35, "rows": 48, "cols": 420}, "avi", None, False),
    "100x-0.15um": ({"um_per_px": 0.15, "rows": 110, "cols": 980}, "avi", None, False),
    "fps-4500": ({"fps": 4500.0, "n_frames": 300}, "avi", None, False),
    "slipper": ({"cells": 1, "cell_shape": "slipper", "cell_length_um": 7.0, "cell_width_um": 7.5}, "avi", None, False),
    "slipper-v3": ({"cells": 1, "cell_shape": "slipper", "cell_length_um": 7.0, "cell_width_um": 7.5,
                    "v_rbc_mm_s": 3.0, "cols": 1024}, "avi", None, False),
    # combinations
    "halo+rim+flicker": ({"wall": "halo", "cell_look": "rim", "flicker": 0.04}, "avi", None, False),
    "bright16+faint+vign": ({"wall": "step_bright", "bits": 16, "cell_look": "faint", "vignetting": 0.15},
                            "tiff", None, False),
    "line+mjpeg+mirror": ({"wall": "line"}, "mjpeg", 80, True),
    # a camera not aligned with the channel: the axis at 2 degrees to the rows (rows enough for
    # the walls to stay in the frame over its 640 columns)
    "tilt-2": ({"tilt_deg": 2.0, "rows": 96}, "avi", None, False),
    "tilt-3+bright16": ({"tilt_deg": -3.0, "rows": 110, "wall": "step_bright", "bits": 16}, "tiff", None, False),
    # fixed defects: dark specks in the channel (dirt on the optics, stuck beads), a CMOS
    # sensor's column gains (1 %) with hot and dead pixels (0.1 %)
    "dust-10": ({"dust": 10}, "avi", None, False),
    "cmos-fpn-hot": ({"column_fpn": 0.01, "hot_pixels": 0.001}, "avi", None, False),
    # a train of three cells: gaps of 10 and 14 um (T 40 and 55 ms); d_RBC and T scored on
    # the pair seen longest's gap, as summary.json gives them
    "train-3": ({"cells": 3, "n_trapped": 16, "seed": 11}, "avi", None, False),
    # a fixed camera with the cells passing through: the pair enters the view from the left
    # edge during the first ~10 ms (both cells cut by the edge at first), or leaves it at the
    # right edge (the leading cell gone after ~32 ms, the trailing one after ~47 ms)
    "enter": ({"x0_um": -10.0}, "avi", None, False),
    "leave": ({"x0_um": 100.0}, "avi", None, False),
}


def score(result, scene, truth, compressed, mirrored):
    s = result.summary
    out = {}
    walls = truth["walls_px"]  # rows at column 0, and the slope when the channel is tilted
    true_tilt = walls[2] if len(walls) > 2 else 0.0
    w = s.get("walls_px")
    if isinstance(w, dict) and w.get("top") is not None:
        xm = (scene.cols - 1) / 2
        tilt = w.get("tilt", 0.0) or 0.0
        err = max(abs(w["top"] + tilt * xm - walls[0] - true_tilt * xm),
                  abs(w["bottom"] + tilt * xm - walls[1] - true_tilt * xm))
        out["walls"], out["walls_ok"] = f"{err:.2f}", err <= GOALS["walls_px"]
    else:
        out["walls"], out["walls_ok"] = "none", False
    out["polarity"] = s.get("polarity")
    out["polarity_ok"] = s.get("polarity") == ("bright" if scene.mode == "fluorescence" else "dark")
    cells = s.get("cells") or []
    shapes_ok = all(c.get("shape") == scene.cell_shape for c in cells)
    out["cells"] = f"{len(cells)}/{scene.cells}" + ("" if shapes_ok else "!")
    out["cells_ok"] = len(cells) == scene.cells and shapes_ok
    v = s.get("v_rbc_mm_s")
    out["v_err"] = f"{v / scene.v_rbc_mm_s - 1:+.1%}" if v else "-"
    if scene.cells >= 2:
        # the true gap nearest the reported d_RBC (a train has several: d_RBC and the
        # period must both be that gap's); a train's every gap in summary.json's "gaps" too
        d = s.get("d_rbc_um")
        true = truth["gaps"]
        g = min(true, key=lambda g: abs(g["d_um"] - d)) if d is not None else true[0]
        out["d_err"] = f"{d - g['d_um']:+.2f}" if d is not None else "-"
        out["d_ok"] = d is not None and abs(d - g["d_um"]) <= GOALS["d_rbc_um"]
        per = s.get("period_s")
        out["period"] = f"{per / g['period_s'] - 1:+.1%}" if per else "-"
        out["period_ok"] = bool(per) and abs(per / g["period_s"] - 1) <= GOALS["period"]
        if len(true) > 1:
            seen = [(x["d_rbc_um"], x["period_s"]) for x in s.get("gaps") or [] if x["d_rbc_um"] is not None]
            every = len(seen) == len(true) and all(
                any(abs(dd - t["d_um"]) <= GOALS["d_rbc_um"] and bool(pp) and abs(pp / t["period_s"] - 1) <= GOALS[
                    "period"] for dd, pp in seen) for t in true)
            out["period_ok"] = out["period_ok"] and every
            out["period"] += "" if every else " (gaps!)"
        out["n_orbits"] = str(s.get("n_orbits_used", "")) if per else ""
        out["qualified"] = bool(per) and any("period" in n or "orbit" in n for n in (s.get("notes") or []))
    else:
        out["d_err"], out["d_ok"], out["period"], out["period_ok"], out["n_orbits"] = "", True, "", True, ""
        out["qualified"] = False
    # tracers: truth positions (x mirrored when the video was and ptv did not analyse it
    # mirrored: with flow_direction "-x" its columns count from the right edge)
    mirrored = mirrored and s.get("flow_direction") != "-x"
    t = truth["tracers"]
    tx = (scene.cols - 1 - t["x"].to_numpy()) if mirrored else t["x"].to_numpy()
    t = t.assign(x=tx)
    tracks = result.tracks.reset_index(drop=True)
    tid = -1 - np.arange(len(tracks), dtype=np.int64)
    by_frame = {int(f): g for f, g in t.groupby("frame")}
    trk_frame = {}
    for f, g in tracks.groupby("frame"):
        tt = by_frame.get(int(f))
        pts = g[["x", "y"]].to_numpy()
        trk_frame[int(f)] = pts
        if tt is None or not len(tt):
            continue
        d, j = cKDTree(tt[["x", "y"]].to_numpy()).query(pts, distance_upper_bound=1.0)
        ok = np.isfinite(d)
        pos = tracks.index.get_indexer(g.index)
        tid[pos[ok]] = tt["particle"].to_numpy()[j[ok]]
    clearance = 1.0 / scene.um_per_px
    n_want = n_hit = 0
    top, bot = dataclasses.replace(scene, tilt_deg=0.0).walls_px  # in the untilted scene's pixels
    for f, tt in by_frame.items():
        x, y = tt["x"].to_numpy(), tt["y"].to_numpy()
        # where a tracer is in the channel: the scene's own (untilted) pixels
        xs, ys = tt["x_scene"].to_numpy(), tt["y_scene"].to_numpy()
        if mirrored:
            xs = scene.cols - 1 - xs
        want = tt["visible"].to_numpy() & (np.abs(tt["z_um"].to_numpy()) < 1.0)
        want &= (x >= 3) & (x <= scene.cols - 4) & (y >= 3) & (y <= scene.rows - 4)
        want &= np.minimum(ys - top, bot - ys) >= clearance
        want &= _away_from_cells(scene, f, xs, mirrored, clearance)
        if not want.any():
            continue
        pts = trk_frame.get(f)
        n_want += int(want.sum())
        if pts is not None and len(pts):
            d, _ = cKDTree(pts).query(np.column_stack([x, y])[want], distance_upper_bound=1.0)
            n_hit += int(np.isfinite(d).sum())
    out["recall"] = n_hit / n_want if n_want else float("nan")
    out["recall_ok"] = out["recall"] >= GOALS["recall"]
    if len(tracks):
        acc = link_accuracy(tracks.assign(true_id=tid), memory=3)
        out["link_recall"], out["precision"] = acc["recall"], acc["precision"]
    else:
        out["link_recall"] = out["precision"] = float("nan")
    out["link_recall_ok"] = out["link_recall"] >= GOALS["link_recall"]
    out["precision_ok"] = out["precision"] >= (GOALS["precision_compressed"] if compressed else GOALS["precision"])
    out["notes"] = s.get("notes") or []
    return out


def written_case(name, n_frames, workdir):
    """Case ``name`` rendered (``n_frames`` frames if given) and written in its container:
    ``(scene, truth, video path, compressed)``.  Mirrored cases are refused (their
    truth's x is the unmirrored one)."""
    opts, container, option, mirrored = CASES[name]
    if mirrored:
        raise SystemExit(f"{name}: mirrored cases are not handled here (the truth's x)")
    if n_frames:
        opts = {**opts, "n_frames": n_frames}
    scene = dataclasses.replace(BASE, **opts)
    frames, truth = render(scene)
    path = write_video(workdir / name, frames, container, option, scene.fps)
    del frames
    return scene, truth, path, container in ("mjpeg", "h264")


def _away_from_cells(scene, f, x_px, mirrored, clearance):
    """Tracers at least ``clearance`` px from the cells' axial extent (their boxes)."""
    from _foreign import _noses

    if not scene.cells:
        return np.ones(len(x_px), bool)
    noses = _noses(scene, f / scene.fps)
    ok = np.ones(len(x_px), bool)
    # a slipper's sheared outline reaches tan(tilt) (W/2 + offset) beyond its axial box
    sheared = (np.tan(np.radians(scene.slipper_tilt_deg)) * (scene.cell_width_um / 2 + abs(scene.slipper_offset_um))
               if scene.cell_shape == "slipper" else 0.0)
    for nose in noses:
        lo = (nose - scene.cell_length_um - scene.dimple_um - sheared) / scene.um_per_px
        hi = (nose + sheared) / scene.um_per_px
        if mirrored:
            lo, hi = scene.cols - 1 - hi, scene.cols - 1 - lo
        ok &= (x_px < lo - clearance) | (x_px > hi + clearance)
    return ok


def fmt_row(name, r):
    per = r["period"] + ("n" if r["qualified"] else "")
    return (f"{name:20s} {r['walls']:>5s}{mark(r['walls_ok'])} {str(r['polarity']):>6s}{mark(r['polarity_ok'])} "
            f"{r['cells']:>5s}{mark(r['cells_ok'])} {r['d_err']:>6s}{mark(r['d_ok'])} {r['v_err']:>6s}  "
            f"{num(r['recall'])}{mark(r['recall_ok'])} {num(r['link_recall'])}{mark(r['link_recall_ok'])} "
            f"{num(r['precision'])}{mark(r['precision_ok'])} {per:>8s}{mark(r['period_ok'])} "
            f"{r['n_orbits']:>3s} {r['time_s']:5.1f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", default=None, help="comma-separated case names (default: all)")
    ap.add_argument("--frames", type=int, default=None, help="frames per video (default the scene's 540)")
    ap.add_argument("--keep", type=Path, default=None, help="keep the videos in this folder")
    ap.add_argument("--notes", action="store_true", help="print the pipeline's notes of every case")
    args = ap.parse_args(argv)
    wanted = args.cases.split(",") if args.cases else list(CASES)
    unknown = sorted(set(wanted) - set(CASES))
    if unknown:
        ap.error(f"unknown case {unknown[0]!r}; cases: {', '.join(CASES)}")
    from ptv.synth._encode import h264_encoder

    if h264_encoder() is None:
        for n in [n for n in wanted if CASES[n][1] == "h264"]:
            print(f"{n}: skipped (no H.264 encoder: install PyAV)")
            wanted.remove(n)
    workdir = args.keep or Path(tempfile.mkdtemp(prefix="bench_foreign."))
    workdir.mkdir(parents=True, exist_ok=True)
    print(f"bench_foreign: tests/_foreign.py scenes, {UM_PER_PX} um/px, {FPS:.0f} frames/s unless a case says; "
          f"base: {BASE}")
    print("goals: walls <= 1 px, polarity right, cells right (ids/true, ! a wrong shape), d_RBC +-0.3 um, "
          "recall >= 0.95, link recall >= 0.93, precision >= 0.98 (0.95 compressed), period +-5 % "
          "(n: qualified by a note); * = missed")
    print(f"{'case':20s} {'walls':>6s} {'polar':>7s} {'cells':>6s} {'d_err':>7s} {'v_err':>6s}  "
          f"{'recall':>6s} {'lrec':>6s} {'lprec':>6s} {'period':>9s} {'orb':>3s} {'time':>5s}")
    t0 = time.perf_counter()
    n_ok = 0
    try:
        for name in wanted:
            opts, container, option, mirrored = CASES[name]
            if args.frames:
                opts = {**opts, "n_frames": args.frames}
            scene = dataclasses.replace(BASE, **opts)
            frames, truth = render(scene)
            if mirrored:
                frames = np.ascontiguousarray(frames[:, :, ::-1])
            path = write_video(workdir / name, frames, container, option, scene.fps)
            del frames
            video = ptv.open_video(path, fps=scene.fps, um_per_px=scene.um_per_px)
            t1 = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                result = ptv.analyze_video(video, processes=1)
            r = score(result, scene, truth, container in ("mjpeg", "h264"), mirrored)
            r["time_s"] = time.perf_counter() - t1
            n_ok += all(v for k, v in r.items() if k.endswith("_ok"))
            print(fmt_row(name, r), flush=True)
            if args.notes:
                for n in r["notes"]:
                    print(f"    note: {n}")
    finally:
        if args.keep is None:
            shutil.rmtree(workdir, ignore_errors=True)
    print(f"{n_ok}/{len(wanted)} cases meet every goal; {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
