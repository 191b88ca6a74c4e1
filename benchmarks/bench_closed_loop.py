"""The closed loop at video level: bim-flow synthetic videos, analysed, compared with their own simulation.

    python benchmarks/bench_closed_loop.py [--cases pair6 pair10 pair14 single] [--fine 0.6]

Each case renders a ``ptv synth`` video whose tracers are carried by a ``ptv.bim``
flow around cells drawn from the very meshes it was solved for
(``make_scene(kind, flow="bim")``), runs ``ptv analyze`` on it, then ``ptv compare``
at the default resolution (timed) and at a finer one (``--fine``: the error of the
default), and once more on the analysis with the true scene put in (d_RBC and the
cells' outline from the ground truth: the "oracle" column separates the scene
reconstruction's error from the rest of the chain).  Printed per case:

* v_RBC: the video's true cell speed against the measured one (goal 1 %);
* d_RBC true / measured, and the width of the cells' outline true / measured;
* per orbit seen >= 0.8 turn: measured period over compare's simulated one (goal
  1 +- 0.05), over the true period of that very tracer (its ground-truth path traced in
  the flow that made the video: the analysis' own error) and over compare's with the
  oracle scene;
* the co-moving field's RMS difference / v_RBC where both have data (goal <= 10 %);
* single cell: the median sigmoid amplitude ratio measured / simulated (goal 10 %);
* the time of each compare (goal < 2 min per pair) and its error against ``--fine``.

Measured (2026-12-24, 15:15-15:28 and 15:43-15:56 UTC, ``--cases pair6 pair10 --fine 0``, main
aa4307f before, h/edges 6505b56 after): the surface the flow is solved on is the meshes'
curved (quadratic) elements; ``Shape.axis_extent``, which the "mesh" of the 13:36 run below
was, intersects the vertices' flat triangles and puts ``bim.croissant()``'s rear surface on
the axis 0.094 um behind the curved one (nose 0.004).  So the video was drawing the rear
0.020 um behind the curved surface, not 0.073 ahead (its signed distance's zero level; nose
0.007 ahead), and 0.023 um downstream (the exposure's motion blur a box of 4 whole samples
at 3.64 mm/s, half a sample off centre); compare placed its simulated cells on the flat
triangles (its gap d_RBC + 0.09 um, centred 0.045 um downstream of the measured frame's);
and the 13:36 table's "true" gap 5.94 was 6.03 on the curved elements.  ``ptv.synth`` now
draws and tells a mesh cell on its curved elements (``tests/test_synth_mesh_edges.py``),
compare and this benchmark measure on them (``ptv.compare._axis_extent``), and
``make_scene(d_rbc_um=6)`` is 6.00 um between them (the scene, its seeds and its orbits
are therefore not the same as before).  The cells' edges against the video's truth
(median over the frames, um; before: against the truth of then, the signed-distance body;
``/tmp`` script over the saved analyses):

    case    cell       nose before -> after   rear before -> after
    pair6   trailing   +0.054 -> +0.022       -
    pair6   leading    -                      +0.083 -> +0.214
    pair10  trailing   +0.044 -> +0.009       -
    pair10  leading    -                      +0.037 -> +0.135

    case    orbit (before / after: other tracers)  seen  T/T_sim  seed +-0.5 px  T/T_true  T/T_oracle
    pair6   9 / 43        1.25 / 1.19   1.060 -> 1.114   0.982-1.125 -> 1.052-1.164   1.001 -> 1.001   0.991 -> 1.018
    pair6   40 / 44       1.20 / 1.19   1.073 -> 1.102   1.007-1.131 -> 1.047-1.153   1.001 -> 1.001   1.012 -> 1.004
    pair6   11 / 10 (*)   1.36 / 1.37   0.956 -> 0.981   0.926-0.985 -> 0.951-1.004   0.999 -> 0.998   1.001 -> 0.997
    pair6   26 / 25 (*)   1.36 / 1.36   0.949 -> 0.976   0.920-0.978 -> 0.944-0.999   0.997 -> 0.997   0.994 -> 0.991
    pair10  31 / 30       1.64          0.976 -> 0.973   0.972-0.979 -> 0.970-0.976   1.000 -> 1.000   0.999 -> 0.999
    pair10  6 / 5 (*)     1.55          0.986 -> 0.986   0.981-0.990 -> 0.981-0.991   1.000 -> 1.000   1.002 -> 1.004
    pair10  11 / 10 (*)   1.50          0.974 -> 0.975   0.964-0.983 -> 0.965-0.983   1.001 -> 1.000   1.005 -> 1.004
    (*) set aside by the analysis' period

d_RBC pair6 true 5.94 (flat; 6.03 curved) measured 6.03 -> true 6.00 measured 6.19 um, pair10
9.94 (9.99 curved) / 9.99 -> 10.00 / 10.13 um; v_RBC 1.000 both; field RMS / v_RBC pair6 1.4 ->
2.1 % (near the cells 1.3 -> 4.5 %), pair10 1.9 -> 2.0 %; links 0.9994 / 0.9997 -> 0.9993 /
0.9998; compare 62 -> 50 s and 47 -> 54 s.  The oracle (the true scene, the frame re-centred
on the flow's curved gap) closes the loop at d = 6 um (0.991-1.018); compare's own scene
does not: the trailing nose is now found within 0.01-0.02 um, and the leading cell's rear
surface (``ptv.detect.cells.dimple._cap_summit``, the summit of the nose-mirrored mean profile
D) 0.13-0.21 um downstream, which widens the simulated gap by that and moves the frame's
centre 0.12 um (about what the 0.107 um of before was: 0.062 from the edges, 0.045 from
compare's flat placement).  Why the cap summit is off (found on noise-free renders of the
mesh croissant at 3.64 mm/s, 40 frames, ``detect_cells`` per frame and
``_dimple_depth``'s mean profile): D is flat over 1 px about its maximum (within 0.001 of a
0.227 contrast), so the rim line's residue that a mirror point off the rim's centre
leaves moves the maximum many times that offset, and not monotonically: mirrored about
the true outline the summit lies 0.011 um from the rear surface; about the detected nose
(0.0077 um, 0.034 px downstream of it) 0.132 um; 0.05 / 0.10 px further, -0.01 / -0.06 um
(``tests/test_cells_mesh_edges.py``, the last an xfail).
The body's own blurred summit (the drawn thickness blurred as the video is, no rim) lies
0.04 um ahead of the rear surface.  Not fixed here: a rear surface at the tenth of a pixel
the d = 6 um loops need takes an estimator that does not rest on the maximum of a plateau
(a model of the rim and the body's cusp fitted together, say).  Before, the thickness of 64
slices had a plateau of its own (0.14 um) whose maximum happened to fall nearer.

Measured (2026-12-24, 13:36-13:45 UTC, ``--cases pair6 pair10 --fine 0``, h/loop6 f28d852;
then the oracle alone, re-centred as below, on that run's saved analyses): why T/T_oracle of
pair6's orbits 39 and 41 (here 9 and 40: the analysis' ids changed since) was 5-6 % off.
Not the flow: the oracle's scene is the video's (the same meshes, positions, channel, 5166
unknowns, h 0.744 um, U_cell 1.5741 / 1.5732, mean flow 2.3125 mm/s), and compare's
solution traced from the true tracer's first position gives T/T 1.010 / 1.012 / 1.001 /
1.003 (the video's own table flow 1.001 / 1.001 / 0.996 / 0.997).  Not the depth: ptv.synth
seeds the trapped tracers at z = 0 and they stay there (true z 0.00 over the whole track).
The seed's x: the measured gap frame lies 0.113 um (0.49 px) behind the flow's (median of
x_gap_um - true over the 1635 in-gap samples, sd 0.005), because the cells' edges are found
0.054 (trailing nose) and 0.083 um (leading rear) downstream of the video's bodies and the
video draws the leading cell's rear surface (its signed-distance body) 0.073 um ahead of
the mesh the flow was solved for; and these loops' periods are steep in the seed's x (the
video's flow, orbit 39's seed moved -0.05 / -0.10 / +0.10 um: T/T 1.037 / 1.071 / 0.919; 10
and 25: 2-3 % per 0.1 um).  The old oracle moved the gap frame by half the gap's error
(+0.045 um, as if the trailing nose were exact), leaving 0.07 um; it is now re-centred on
the flow's gap centre (``_mesh_gap_centre``).  compare gives each orbit's ratio over seeds
moved +-0.5 px along the axis (``ratio_range``, printed ``seed +-0.5 px``) and a note when
that spans more than 5 %:

    case    orbit  seen  T/T_sim  seed +-0.5 px  T/T_true  T/T_oracle old -> re-centred (its +-0.5 px)
    pair6   9      1.25  1.060    0.982-1.125    1.001     1.043 -> 0.991 (0.893-1.070)
    pair6   40     1.20  1.073    1.007-1.131    1.001     1.057 -> 1.012 (0.924-1.081)
    pair6   11     1.36  0.956    0.926-0.985    0.999     0.980 -> 1.003 (0.970-1.025)   (set aside by the analysis)
    pair6   26     1.36  0.949    0.920-0.978    0.997     0.972 -> 0.996 (0.963-1.018)   (set aside by the analysis)
    pair10  31     1.64  0.976    0.972-0.979    1.000     1.000 -> 0.999 (0.995-1.002)
    pair10  6      1.55  0.986    0.981-0.990    1.000     1.005 -> 1.002 (0.996-1.008)   (set aside)
    pair10  11     1.50  0.974    0.964-0.983    1.001     1.001 -> 1.005 (0.995-1.014)   (set aside)

(pair10's T/T_sim the same as before the range was added; its partial orbits 72 (0.47
turn) and 24 (0.76): 0.983 / 0.952, oracle re-centred 0.999 / 0.990.)  So the chain closes
at d = 6 um given the gap frame right (the oracle 0.991-1.012); compare's own T/T_sim of 9
and 40 (1.060, 1.073) miss 1 +- 0.05 but their ranges hold 1: at d = 6 um a loop's period
cannot be compared to better than 6-7 % from seeds whose position relative to the cells is
known to half a pixel.  What moves the frame lies outside compare: the cells' edges
(``ptv/detect/cells``) and the synthetic video's drawn body against its mesh
(``ptv/synth``).  pair6 in this run: v_RBC 1.000, d_RBC 6.03 um, field RMS 1.4 % of
v_RBC, compare 42 s, links 0.9994 / 0.9997; pair10: 1.000, 9.99 um, 1.9 %, 62 s.

Measured (2026-12-24, 12:47-12:55 UTC, ``--cases pair6 --fine 0``, main 7a388ae before, h/rear
after, one run each in the same session): d_RBC, the leading croissant's rear surface now
found on its track's mean profile (``ptv.detect.cells.dimple._cap_summit``: the bottom of
ptv.bim's dimple lies 0.8 um behind its nose, inside the nose's rim line, where the kink
search did not look; before, d_RBC ended at the rear outline, with the range 3.69-6.80
um in the warning):

    d_RBC true 5.94 measured 3.69 -> 6.03 um (outline width 9.59 um both: extent_y)
    orbit  seen  T/T_sim          T/T_true        T/T_oracle
    39     1.25  0.997 -> 1.078   1.001 -> 1.001  1.063 -> 1.062
    41     1.20  0.999 -> 1.076   1.001 -> 1.001  1.058 -> 1.057
    10     1.36  0.943 -> 0.959   0.999 -> 0.999  0.980 -> 0.979   (set aside by the analysis)
    25     1.36  0.935 -> 0.951   0.997 -> 0.997  0.973 -> 0.971   (set aside by the analysis)

(v_RBC 1.000, links 0.9995 / 0.9997, field RMS 1.4 % of v_RBC, sigmoid 1.043 -> 1.042, compare
39.0 / 42.6 s: unchanged.)  With the gap right, compare's own scene gives the oracle's periods
(T/T_sim within 1.5-2.1 % of T/T_oracle on the four orbits; 3.8-6.2 % apart before): orbits 10 and
25 come within the goal (0.959, 0.951) and 39 and 41 leave it (1.078, 1.076).  Their 0.997 /
0.999 before was the short gap cancelling what makes the oracle's simulated periods of these
two loops 5.4-5.9 % short of the video's (the measured periods are right: T/T_true
0.997-1.001): that part lies in compare (the scene it solves against the one the video was
made of), not in the cells' measurement; not looked into here.

Measured (2026-12-24, 09:29-09:48 UTC, ``--fine 0``, main b37d355, load 4-5; then
09:55-10:03 ``--cases pair6 pair10`` after compare fits each orbit's simulated period
over the time the measured orbit was seen and T_true is traced over that window too;
before -> after):

    case    orbit  seen  T/T_sim          T/T_true         T/T_oracle
    pair6   39     1.25  0.989 -> 0.997   1.002 -> 1.001   1.051 -> 1.063
    pair6   41     1.20  0.991 -> 0.999   1.002 -> 1.001   1.045 -> 1.058
    pair6   10     1.36  0.930 -> 0.943   0.974 -> 0.999   0.966 -> 0.980   (set aside by the analysis)
    pair6   25     1.36  0.921 -> 0.935   0.941 -> 0.997   0.958 -> 0.973   (set aside by the analysis)
    pair10  31     1.64  0.977 -> 0.977   0.999 -> 1.000   1.000 -> 1.000
    pair10  6      1.55  0.986 -> 0.986   0.995 -> 1.000   1.005 -> 1.005   (set aside)
    pair10  11     1.50  0.976 -> 0.977   0.993 -> 1.001   1.001 -> 1.001   (set aside)
    pair14  6, 11  1.64  0.982, 0.982     1.000, 1.000     1.001, 1.001     (before only)
    pair14  23     1.55  0.971            0.993            0.994            (set aside; before only)

The loops at d = 6 um are not closed: the ground-truth tracer behind orbit 10, traced
finely in the video's own flow, takes 37.07, 38.40, 40.06, 42.21 ms for its first four
turns (it drifts outwards from loop to loop on the central plane; orbit 39's tracer
41.3, 43.9, 47.5 ms), so a period depends on the window it is fitted over: 37.19 ms over
the 1.36 turns the video shows, 39.41 ms over three times that.  The measured periods
are exact over their window (T/T_true 0.997-1.001 on every orbit; before, T_true was
fitted over three times the track's duration and gave orbits 10 and 25 3-6 % short),
and compare's simulated period over the same window moves 39 and 41 to 0.997-0.999 and
10 and 25 to 0.943 / 0.935: those two, set aside by the analysis, stay 6 % off, which is
the scene compare rebuilds at d = 6 um (the oracle scene gives 0.97-0.98 on them and
1.06 on 39 and 41: at this gap the period of a loop is that sensitive to the cells'
lengths and the gap; not resolved).  The rest of the run (per case: v_RBC 1.000; field
RMS 1.4 / 1.4 / 1.9 / 1.7 % of v_RBC; sigmoid amplitude ratio 1.043 / 0.973 / 0.890 /
0.849, verdicts met / met / met within the depth range / met within the depth range,
weighted by the fits' errors 1.017 +- 0.087, 0.973 +- 0.102, 0.890 +- 0.094, 0.858 +-
0.068; compare 43.5 / 37.2 / 75.2 / 29.6 s; links precision 0.9984-0.9995, recall
0.9990-0.9997; pair6 d_RBC 3.69 um for the true 5.94 in the low look, with its range
3.69-6.80 um in the note).

Measured (2026-12-24, 06:22-06:29 UTC, ``--cases single --fine 0``; before: the run of
05:30 on main 95758b5, the same command), after the cells' near-label mask became the
cell's image (``ptv.detect.cells.detect._IMAGE_FRACTION``) and compare's sigmoid ratios
their standard errors:

    single          median (range; verdict)                 weighted (fits' errors)   oracle median
    before          0.859 (0.739-1.070; within range)        0.910 +- 0.061 (by hand)   0.858
    after           0.907 (0.739-1.083; met)                 0.885 +- 0.070              0.894

    track   meas/sim before -> after   +- (after)   meas/true   sim/true before -> after
    4       0.859 -> 0.907             0.166        0.796        0.927 -> 0.878
    34      0.969 -> 0.930             0.096        0.997        1.029 -> 1.072
    60      0.789 -> 0.792             0.128        0.803        1.018 -> 1.014

The measured amplitudes did not change (meas/true the same: the three tracks end where
they did, at the cell's rim, below); the median moved with the simulated side (the
tracks' fitted depths, from a depth calibration on 50 tracks instead of 49: z 3.601 ->
3.610 um on 4, whose amplitude is steep in z).  So the goal "sigmoid amplitudes within
10 %" reads "met" on the median and 0.885 +- 0.070 on the error-weighted mean: the three
tracks' fits (10-17 % each) cannot decide a 10 % agreement; a video with a larger step
or more passing tracers can.  Links 0.9994 / 0.9997 (before 0.9994 / 0.9997), field
RMS 1.6 / 2.2 % of v_RBC (1.5 / 2.1), compare 71 s.

The single croissant's tracks 4 and 60 (2026-12-24, 05:30-05:45 UTC, the analysis of main
95758b5: median amplitude ratio 0.859, as below): they are measured right.  Against their
own ground truth, per 1 um of the co-moving x, their positions are off by at most
0.01-0.03 um (median per bin, no trend towards the cell) and their velocities agree
with the truth's within the noise (e.g. 4, 0-3 um ahead of the nose: -1.59 / -1.61 /
-1.66 mm/s measured, -1.60 / -1.62 / -1.65 true).  Both end where the tracer reaches the
cell (4 at the nose, 60 at the rear), at |y| 4.35-4.40 um, 0.2-0.3 um beyond the cell's
half-width, and |z| 3.5-3.7 um: over the rim's image in projection, where its spot
overlaps the cell's and no position is usable (the cells' mask, ``ptv/detect/cells``,
rightly drops it there).  The transition is a small step (0.10-0.14 mm/s) whose centre
lies 4 widths from the track's end (track 4) and the fit's own amplitude error is 18 %
and 16 % (track 34: 8 %): the truth's own positions with the measured localization noise
(23-25 nm) give amplitude ratios scattered 0.68 to far beyond 1 (10-90 %, 20 draws;
track 34's 0.98-1.02).  So meas/true 0.80 is one standard error of those fits, not a
bias of the measurement; compare now gives each ratio its standard error (from the two
fits') and the ratios weighted by it (``ptv/_compare_sigmoids.py``: 0.910 +- 0.061 on
this run's three, against the median 0.859), and says which ratios are too uncertain to
test 10 % alone.

Measured (2026-12-24, 03:01-03:24 UTC, ``--fine 0``, compare's depths with their range,
``ptv/_compare_depth.py``; the analysis of main 4a177d9; columns as in the tables below;
sigmoid: the median amplitude ratio measured / simulated of the tracks compared, in
brackets the ratio over their depth ranges and the verdict; before: the run of 23:55):

    case    look    v_RBC  T/T_sim (>= 0.8 turn)  field RMS    sigmoid now (range; verdict)        before   oracle  compare
    pair6   low     1.000  0.989 0.991 (0.930 0.922)  1.6 / 1.3 %  1.032 (0.879-1.230; met)           1.099    1.004    77 s
    pair10  filled  1.000  0.977 (0.986 0.976)        1.7 / 1.3 %  1.000 (0.903-1.090; met)           1.158    0.906    91 s
    pair14  filled  1.000  0.982 0.982 (0.970)        1.8 / 1.7 %  0.940 (0.877-1.042; met)           1.131    0.900   130 s
    single  filled  1.000  -                          1.7 / 2.2 %  0.861 (0.739-1.047; within range)  1.053    0.830    66 s

The tracks compared: pair6 32 and 37 (1.092, 0.972), pair10 38 (1.000), pair14 36
(0.940), single 4, 34 and 60 (0.861, 0.954, 0.789; 60 is new: the analysis of main
follows it whole).  The four tracers at a true |z| of 0.72 um (37, 38, 36, 34) are now
given 0.49-1.06 um (before 1.3-1.6), with ranges 0-1.2 / 0.42-1.42 um that hold the
truth: the tracers' images read them near the mid-plane (``z_image`` 0.00) where the
velocities alone put them at 1.30-1.61 um, and the simulated amplitude at those depths
is 1.003-1.070 of the true one (before 0.866-0.934).  Over all tracks the true depth
lies in its range for 0.92-0.96 of them; within 1.2 um of the mid-plane the median error
falls from 0.39-0.53 um (velocities alone) to 0.12-0.34 um (pair6, pair10, pair14; on the
single video both 0.12-0.13).  The image's line 1/peak = a + b z^2 is calibrated on 49-64
tracks per video, z^2 to 0.57-0.73 um^2 (one standard deviation).  The field RMS rises
0.1-0.5 % of v_RBC (the velocities' best depth minimises it by construction; goal 10 %).
On the single video the median 0.861 is not within 10 %: tracks 4 and 60 (|z| 3.5-3.7 um)
are measured 20 % low against their own ground truth (meas/true 0.796, 0.803; the
simulated amplitude is 0.925 / 1.018 of the true one): the measurement's error near the
cell (the tracer lost within ~1 um of the outline, see below), which compare cannot
see; their amplitude is steep in the depth, so their range is wide (0.54-1.26 on 4).  The
oracle (true d_RBC and outline) is no closer now (0.83-1.00): these steps are 2-3 % of
v_RBC (-0.05 to -0.10 mm/s), so 10 % of them is 0.2-0.3 % of v_RBC, the level of the
scene's and the solver's errors (T_sim moves 0.1-0.4 % from h = 0.8 to 0.6 um).
The depth range's extra traces cost under 1 % of a compare: on this run's pair14
analysis, compared three times in one process (03:26-03:33), 139.9 s (the first, with
the imports and compilation), 104.1 s without the sigmoid range and 104.9 s with it
(compare times on this loaded machine: 66-130 s above, goal < 2 min).

The channel's width, 12.11 um from the walls for the true 12.00 (compare's scene takes
it): ``ptv.synth``'s "line" wall has the darker PDMS (``outside_level`` 0.85) beyond its
dark line, which pulls the line's minimum 0.23 px outward on each side (the rows of the
background alone, with a parabola through the darkest three: 12.99 px for the wall at
13.22; the detector gives 12.98): a convention of the synthetic look against the wall
detector (``ptv/detect/_walls.py``, ``ptv/synth/_optics.py``), not changed here.

Measured again (2026-12-23, 23:55-00:27 UTC, ``--fine 0``, after the walls' band of
the tracer detector was flattened, ``ptv._cell_stage._CellStage.flatten``; columns as
in the table below it): tracers beside a cell, which are within 2 um of a wall, are
now found and tracked (``benchmarks/bench_track_loss.py``), so that tracks pass whole
cells and their sigmoid transitions are resolved on both sides:

    case    look    v_RBC  T/T_sim (>= 0.8 turn)  field RMS  sigmoid (compared / fitted both; whole passes)  ratio meas/sim (oracle)  links
    pair6   low     1.000  0.990 0.992 (0.930 0.921)  1.5 / 1.2 %  2 / 6; 2 of 12           1.099 (1.052)   0.9994 / 0.9997
    pair10  filled  1.000  0.977 (0.986 0.976)        1.3 / 1.2 %  1 / 4; 2 of 12           1.158 (1.013)   0.9992 / 0.9996
    pair14  filled  1.000  0.982 0.982 (0.971)        1.4 / 1.5 %  1 / 4; 2 of 12           1.131 (0.977)   0.9986 / 0.9992
    single  filled  1.000  -                          1.2 / 2.0 %  2 / 3; -                 1.053 (1.005)   0.9996 / 0.9999

(single: run before the whole passes were printed; compare times 59-129 s; run before
the band was gated on a static scene, which these videos pass: the croissant's band has
a median variance ratio of 1.07, gate 1.2, and bench_track_loss gives it the same shares.)  The tracks compared: single 4
and 34 (ratios 1.008, 1.098), pair6 32 and 37 (1.137, 1.062), pair10 38, pair14 36.
Measured against the tracer's own ground truth (meas/true) those amplitudes are
0.992-1.003 on the four tracers at |z| 0.72 um (34, 37, 38, 36: a small step, -0.07 to
-0.10 mm/s) and 1.065 / 0.806 on 32 and 4: the measurement is right where the step
is seen whole; the simulated amplitude is 7-13 % low on the four (sim/true
0.866-0.934), whose fitted depth is 1.3-1.6 um against the true 0.72 (the flow is even
in z: a track near the mid-plane has its depth found to about 1 um only), and the
oracle scene (true d_RBC and outline) brings the ratio to 0.98-1.05.  So the goal
"sigmoid amplitudes within 10 %" is now measurable on every case and met on the single
cell (median 1.053) and at d = 6 um (1.099, borderline), not at d = 10 and 14 um
(1.158, 1.131 on one track each): the error is compare's scene and the virtual tracer's
depth, not the tracking.

Measured (2026-12-23, 20:56-21:28 UTC, `--fine 0`, this 2-core machine at load 7-9:
times several times a quiet machine's; default element size 0.8 um on both sides, the
synthetic flow's table at 0.25 um; ratios measured / simulated; d true: between the
flow's meshes on the axis; orbits in brackets: those the analysis' period set aside as
outliers, compared since this run (compare.py ``_pair_orbits``); field RMS at the
tracks' fitted depths, whole frame / near the cells, in brackets the central plane's;
sigmoid: tracks whose transition both sides resolve (both plateaus seen) / fitted on
both sides; links: ``ptv.track.link_accuracy`` of the analysis' tracks against the
video's tracers, precision / recall):

    case    look    v_RBC  d true/meas  T/T_sim                  T/T_true                 T/T_oracle               field RMS             sigmoid  compare  links
    pair6   low     1.000  5.94/3.69    0.990 0.992 (0.930 0.922) 1.002 1.002 (0.974 0.941) 1.050 1.043 (0.963 0.955) 1.4 / 1.4 % (42 / 13)  0 / 2    140 s    0.9991 / 0.9994
    pair10  filled  1.000  9.94/7.71    0.977 (0.986 0.976 0.956) 0.999 (0.995 0.993 1.000) 1.000 (1.005 1.000 0.981) 2.5 / 1.0 % (40 / 11)  0 / 2    114 s    0.9993 / 0.9998
    pair14  filled  1.000  13.94/11.71  0.982 0.982 (0.971)       1.000 1.000 (0.993)       1.001 1.001 (0.993)       0.9 / 1.4 % (38 / 14)  0 / 3    137 s    0.9991 / 0.9995
    single  filled  1.000  -            -                        -                        -                        1.2 / 2.2 % (47 / 30)  0 / 1     71 s    0.9998 / 1.0000

(pair14 also shows two partial orbits, 0.43-0.44 turn: no goal.)  compare's mean flow /
the video's: 0.997-0.998, the oracle's 1.000.  From the earlier run (18:21-18:56, before
the set-aside orbits): T_sim changes by 0.1-0.4 % from h = 0.8 to 0.6 um (2.0-2.5x the
time for the pairs).  The fitted track depths are within 0.02-0.04 um of the true ones
(median over 69-95 tracks).

The oracle: with the true channel width (the walls give 12.11 um for 12.00) and the gap
between the flow's meshes (``Scene.gaps_um`` measures it on the signed-distance bodies,
0.06 um wider) put in, the oracle gives the true periods at d = 10 and 14 um (T/T_oracle
0.993-1.005 on the loops seen >= 1.5 turns, against 0.973-0.976 before): the 2-2.5 %
left in T/T_sim there is the scene compare rebuilds from the measurement (the channel's
width from the walls, 12.11 um on the single video; the cells stretched 1-2 % to the
measured outline; the mean flow 0.2-0.3 % low).  At d = 6 um (low look) the
oracle stays 4-5 % off while compare's own scene gives 0.99: not resolved.  The two
scenes differ by 0.015 um in the gap on the axis, 1.5-2 % in the cells' length and 0.9 %
in the channel's width, and at d = 6 um the period is that sensitive: on orbits 28 and
38 (compare of the saved analysis, max_seeds 2), T/T_sim is 0.990 / 0.993 with the
measured scene, 1.055 / 1.048 with the oracle's, 1.032 / 1.031 with the oracle's but the
walls' width (12.11 um) and 1.020 / 1.017 with the oracle's but the measured cells'
length.  So the measured scene's errors (a wider channel and longer cells lengthen the
period) happen to cancel what keeps the oracle 5 % short; what that is was not found
(the oracle re-centres the measured gap frame on the trailing cell's measured nose, so
an error of that nose in the low look moves its seeds against the true cells).

The orbits set aside: at d = 10 and 14 um the analysis' period (``summary_period``)
rejects whole loops of 28.5-38.6 ms against the pair's 27.0 / 36.3 ms, but they are
true (T/T_true 0.993-1.000): in the Stokes flow each loop has its own period, and the
simulation gives it per seed (T/T_sim 0.956-0.986).  At d = 6 um the two set aside are
measured 3-6 % short of their true periods (two 1.36-turn tracks of 37.1 ms).

Sigmoids: compare now refuses a transition that runs into a track's end (its centre
within 3 widths of it: one plateau seen, the amplitude extrapolated) and, as ``ptv
analyze``, tracks of fewer than 15 samples and steps sharper than a frame, and a pair's
tracks seen in the gap only (orbits).  The earlier medians 1.04 / 1.06 / 0.92 rested on
those: at d = 10 um the five tracks compared were four trapped tracers' orbits (not
sigmoids) and an 11-sample piece (ratio 11.8).  No track of these videos resolves a
whole transition (the tables printed per case give each fitted track's measured,
simulated and true amplitude: the partial ones scatter 0.77-1.23, measured/true
0.80-1.13, simulated/true 0.86-1.03): the goal is not measurable on them.  Why:
a tracer that passes a cell is lost while it is within about 1 um of the cell's outline
in the image (pair10 video: of the ground-truth samples outside the cell's true
projection but within 1 um of it, 4 % detected and kept, 22 % detected but dropped as
on the cell, 74 % not detected; beyond 1.5 um 83 % kept):
the segmented mask (``extent_y`` 44 px = 10.05 um for an 8.25 um wide croissant) covers
them, so the track ends before its second plateau (on the single video, tracer 4 ahead
of the cell is lost for 139 frames from 0.5 um ahead of its nose, and its last
positions before are pulled: measured v_rx -0.19 mm/s where the truth is -0.55).  That
is in the cells' mask and the detector (``ptv/detect/cells``, ``ptv/_cell_stage.py``),
not in the linker: the links are right (precision and recall 0.999-1.000), the
detections are missing.  The single video lasts while the cell is in view (610 frames):
its first 300 hold no whole sigmoid in the ground truth either.
"""

import argparse
import copy
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

CASES = {"pair6": ("cluster", 6.0), "pair10": ("cluster", 10.0), "pair14": ("cluster", 14.0),
         "single": ("croissant", None)}
# The look of each case's video (ptv.synth Optics.cell_style; None: the default "filled").
# pair6: in the default look (the whole projected body dark, its rim 0.5 um beyond the
# outline) the detector loses the trapped tracers within about 1 um of the cells'
# outlines, and the 6 um gap's orbits come that close to both cells at each end: their
# tracks were split into pieces of 0.37-0.43 turn although the video lasted 1.25 turns
# (a brighter tracer, contrast 0.9, the same).  "low" (the body and rim at a third of the
# contrast: weak absorption, green or red light) shows them over 1.2-1.25 turns with the
# outline still the cell's projection; "section" (only the in-focus section dark) over
# 1.36 turns, but its outline is the section (0.08 um long on the axis), not the
# projection, and d_RBC comes out 6.71 um.
LOOKS = {"pair6": "low"}


def _true_period(flow, gt, track, fps, window_s=None):
    """Orbit period (s) of the ground-truth tracer behind a measured track, traced in the video's flow.

    Over ``window_s`` from the track's start (the time the measured orbit was seen:
    a loop need not be closed, and its period then changes from turn to turn; see
    ``ptv.compare._windowed_periods``); None: over three times the track's duration.
    """
    from ptv.analysis import orbit_periods
    from ptv.synth._flow import follow_comoving

    f0 = int(track["frame"].min())
    first = track[track["frame"] == f0].iloc[0]
    g = gt[gt["frame"] == f0]
    if not len(g):
        return None
    k = int(np.argmin(np.hypot(g["x"] - first["x"], g["y"] - first["y"])))
    if np.hypot(g["x"].iloc[k] - first["x"], g["y"].iloc[k] - first["y"]) > 1.5:
        return None
    t0 = f0 / fps
    p = np.array([[g["x_um"].iloc[k] - flow.v * 1e3 * t0, g["y_um"].iloc[k], g["z_um"].iloc[k]]])
    T = float(track["t_s"].max() - track["t_s"].min()) * 3.0 + 0.01 if window_s is None else float(window_s)
    n = max(200, int(round(T * fps)))
    path = follow_comoving(flow, p, T / n, n)
    tr = pd.DataFrame({"particle": 0, "t_s": np.arange(n + 1) * T / n, "x": path[:, 0, 0], "y": path[:, 0, 1]})
    fit = orbit_periods(tr, x="x", y="y", t="t_s", id="particle")
    return float(fit["period_s"].iloc[0]) if bool(fit["success"].iloc[0]) else None


def _true_depths(tracks, gt):
    """Per measured track, the median |z| (um) of the ground-truth tracer nearest to it in each frame."""
    out = {}
    gf = dict(tuple(gt.groupby("frame")))
    for pid, g in tracks.groupby("particle"):
        zs = []
        for f, x, y in zip(g["frame"], g["x"], g["y"]):
            h = gf.get(f)
            if h is None:
                continue
            d = np.hypot(h["x"].to_numpy() - x, h["y"].to_numpy() - y)
            k = int(np.argmin(d))
            if d[k] < 1.5:
                zs.append(abs(float(h["z_um"].iloc[k])))
        if zs:
            out[pid] = float(np.median(zs))
    return pd.Series(out, dtype=float)


def _true_ids(tracks, gt, max_px=1.5):
    """Per row of ``tracks``, the ground-truth tracer within ``max_px`` (nearest), else a
    unique negative id (a detection of no tracer: every link to it is false)."""
    out = np.empty(len(tracks), np.int64)
    gf = {f: (h["x"].to_numpy(), h["y"].to_numpy(), h["particle"].to_numpy()) for f, h in gt.groupby("frame")}
    for i, (f, x, y) in enumerate(zip(tracks["frame"].to_numpy(), tracks["x"].to_numpy(), tracks["y"].to_numpy())):
        h = gf.get(f)
        out[i] = -1 - i
        if h is not None:
            d = np.hypot(h[0] - x, h[1] - y)
            k = int(np.argmin(d))
            if d[k] < max_px:
                out[i] = h[2][k]
    return out


def _link_scores(tracks, gt):
    """ptv.track.link_accuracy of the analysis' tracks against the video's tracers."""
    from ptv.track import link_accuracy

    acc = link_accuracy(tracks.assign(true_id=_true_ids(tracks, gt)))
    return {k: acc[k] for k in ("precision", "recall", "n_true", "n_found")}


def _sigmoid_truth(comp, tracks, gt, v_rbc):
    """Per track whose sigmoid compare fitted on both sides: the measured, simulated and
    true amplitudes (the true one fitted on the ground-truth tracer's own positions over
    the track's frames, differentiated as the measured ones), the fitted and true depth."""
    from ptv.analysis import sigmoid_fits, velocity

    diff = comp.summary["difference"]
    rows = []
    ids = _true_ids(tracks, gt)
    for r in diff.get("sigmoid_amplitude_ratio") or []:
        pid = r["particle"]
        sel = (tracks["particle"] == pid).to_numpy()
        m = tracks[sel]
        own = ids[sel][ids[sel] >= 0]
        if not len(own):
            continue
        gid = int(np.bincount(own).argmax())
        g = gt[(gt["particle"] == gid) & gt["frame"].between(m["frame"].min(), m["frame"].max())].sort_values("frame")
        if len(g) < 15:
            continue
        g = g.assign(v=velocity(g["t_s"].to_numpy(), g["x_um"].to_numpy()) - v_rbc, p=0)
        ft = sigmoid_fits(g, t="t_s", v="v", id="p").iloc[0]
        fm = sigmoid_fits(m.dropna(subset=["vx_rel_mm_s"]).assign(p=0), t="t_s", v="vx_rel_mm_s", id="p").iloc[0]
        a_true = float(ft["amplitude_mm_s"]) if bool(ft["success"]) else float("nan")
        a_meas = float(fm["amplitude_mm_s"])
        rows.append({"particle": pid, "resolved": r.get("resolved", True), "n": int(sel.sum()),
                     "meas/sim": r["ratio"], "+-": r.get("ratio_stderr", np.nan), "meas/true": a_meas / a_true, "sim/true": a_meas / r["ratio"] / a_true,
                     "a_true": a_true, "purity": float(np.mean(ids[sel] == gid)),
                     "z_fit": float(comp.depths["depth_um"].get(pid, np.nan)) if comp.depths is not None else np.nan,
                     "z_lo": _depth_col(comp, "depth_lo_um", pid), "z_hi": _depth_col(comp, "depth_hi_um", pid),
                     "z_image": _depth_col(comp, "depth_image_um", pid),
                     "z_vel": _depth_col(comp, "depth_velocity_um", pid),
                     "z_true": float(g["z_um"].abs().median()),
                     "ratio_lo": (r.get("ratio_range") or [np.nan])[0], "ratio_hi": (r.get("ratio_range") or [np.nan])[-1]})
    return pd.DataFrame(rows)


def _depth_col(comp, col, pid):
    """compare's depth table's ``col`` for track ``pid`` (NaN: none)."""
    d = comp.depths
    return float(d[col].get(pid, np.nan)) if d is not None and col in d else np.nan


def _mesh_gaps(scene):
    """The interior gaps on the axis between the meshes the video's flow was solved for (um).

    On the meshes' curved elements, the surface the solver integrates over
    (``ptv.compare._axis_extent``), as ``Scene.gaps_um`` now does (the video's cells are
    drawn from those elements).  Before, on the vertices' flat triangles, which put the
    rear surface 0.094 um behind the curved one and the nose 0.004 um: 5.94 for 6.03 um.
    """
    from ptv.compare import _axis_extent

    flow = scene.flow
    pos = np.asarray(flow.positions_um, float)
    order = np.argsort(pos[:, 0])
    out = []
    for a, b in zip(order[:-1], order[1:]):
        out.append(float(_axis_extent(flow.shapes[b])[0] + pos[b, 0] - _axis_extent(flow.shapes[a])[1] - pos[a, 0]))
    return out


def _oracle(analysis, scene):
    """The analysis with the true scene put in: d_RBC (between the flow's meshes), the
    cells' true outline (length, width, rear) and the channel's true width."""
    from ptv.compare import _axis_extent, _tail_on_axis_row
    from ptv.pipeline import Analysis
    from ptv.synth._cells import cell_axis_extent

    summary = copy.deepcopy(analysis.summary)
    cells = analysis.cells.copy()
    um = summary["um_per_px"]
    gaps = _mesh_gaps(scene)
    walls = summary.get("walls_px")
    if isinstance(walls, dict) and walls.get("top") is not None and walls.get("bottom") is not None:
        # the measured walls, re-spaced about their centre to the true width (12.11 um
        # measured on the single croissant's video against 12.00)
        mid, half = 0.5 * (walls["top"] + walls["bottom"]), 0.5 * scene.channel_width_um / um
        summary["walls_px"] = dict(walls, top=mid - half, bottom=mid + half, tilt=0.0)
    if gaps and summary.get("d_rbc_um") is not None:
        summary["d_rbc_um"] = float(gaps[0])
    spec = scene.cells[0]
    body = scene.flow.shapes[0]
    rear, nose = cell_axis_extent(spec)
    lo, hi = body.extent()
    cells["extent_y"] = (hi[1] - lo[1]) / um
    cells["tail_x"] = cells["nose_x"] - (_axis_extent(body)[1] - _tail_on_axis_row(body)) / um
    cells["rear_x"] = cells["nose_x"] - (nose - rear) / um
    tracks = analysis.tracks
    if gaps and analysis.summary.get("d_rbc_um") is not None and {"x_gap_um", "x_um", "t_s"} <= set(tracks.columns):
        # the measured gap frame is centred on the measured cells' edges: re-centre it on the
        # flow's own gap centre (between the meshes' nose and rear surface on the axis, moving
        # at the cells' speed).  Before, it was shifted by half the gap's error, which
        # assumed the trailing nose exact; on pair6 (h/rear) the measured centre lies
        # 0.113 um ahead of the true one (median over the 1635 in-gap samples, sd 0.005):
        # the edges are found 0.05-0.08 um downstream, and the video draws the leading
        # cell's rear surface (its signed-distance body) 0.07 um ahead of the mesh's
        x0 = _mesh_gap_centre(scene)
        tr = tracks["x_um"].to_numpy(float) - (x0 + scene.flow.v * 1e3 * tracks["t_s"].to_numpy(float))
        tracks = tracks.assign(x_gap_um=np.where(tracks["x_gap_um"].notna(), tr, np.nan))
    return Analysis(cells=cells, tracks=tracks, summary=summary)


def _mesh_gap_centre(scene):
    """Lab x (um) at t = 0 of the first gap's centre on the axis, between the flow's meshes."""
    from ptv.compare import _axis_extent

    flow = scene.flow
    pos = np.asarray(flow.positions_um, float)
    a, b = np.argsort(pos[:, 0])[:2]
    return 0.5 * float(_axis_extent(flow.shapes[a])[1] + pos[a, 0] + _axis_extent(flow.shapes[b])[0] + pos[b, 0])


def run_case(name, args, tmp):
    from ptv.compare import compare
    from ptv.pipeline import analyze_video
    from ptv.synth import make_scene, write_synthetic

    kind, d = CASES[name]
    t0 = time.perf_counter()
    opts = {"d_rbc_um": d} if d else {}
    scene = make_scene(kind, flow="bim", cell_x_um=args.cell_x, **opts)
    t_scene = time.perf_counter() - t0
    fps, v = scene.fps, scene.v_rbc_mm_s
    if scene.flow.orbit_periods_s:
        # the cells move v T during an orbit of period T, whatever the speed: a frame wide
        # enough for args.turns of the longest seeded orbit (the default 1024 columns show
        # 0.35 turn at d = 6 um)
        need = args.cell_x + 2.0 + v * 1e3 * args.turns * max(scene.flow.orbit_periods_s)
        cols = int(np.ceil(need / scene.um_per_px))
        if cols > scene.frame_shape[1]:
            scene = dataclasses.replace(scene, frame_shape=(scene.frame_shape[0], cols))
    view = scene.frame_shape[1] * scene.um_per_px
    in_view = int((view - args.cell_x - 2.0) / (v * 1e3) * fps)
    if scene.flow.orbit_periods_s:
        n = min(int(np.ceil(args.turns * max(scene.flow.orbit_periods_s) * fps)), in_view)
    else:
        # single cell: the whole time the cell stays in view (610 frames at the default
        # 2.83 mm/s). Its first 300 frames hold no whole sigmoid: fitted on the ground
        # truth's own velocities, the one large transition (amplitude 0.5 mm/s, a tracer
        # ahead of the cell slowing to its speed) is centred 0.7 ms, 0.4 widths, before
        # the video's end, so neither side could show both plateaus
        n = in_view if args.single_frames is None else min(args.single_frames, in_view)
    path = tmp / f"{name}.avi"
    look = LOOKS.get(name) if args.look is None else (None if args.look == "filled" else args.look)
    if look is not None:
        scene = dataclasses.replace(scene, optics=dataclasses.replace(scene.optics, cell_style=look))
    write_synthetic(path, scene, n, seed=args.seed)
    gt = pd.read_parquet(tmp / f"{name}.tracers.parquet")
    t1 = time.perf_counter()
    a = analyze_video(path, processes=1)
    t_an = time.perf_counter() - t1
    a.save(tmp / name, figures=False)  # for re-runs of compare (printed at the end)
    res = {"name": name, "frames": n, "columns": scene.frame_shape[1], "look": look or "filled", "scene_s": t_scene, "analyze_s": t_an, "v_true": v,
           "v_meas": a.summary.get("v_rbc_mm_s"), "d_true": _mesh_gaps(scene)[0] if d else None,
           "d_meas": a.summary.get("d_rbc_um"), "notes": list(a.summary.get("notes", [])),
           "mean_true": scene.flow.scale}
    body = scene.flow.shapes[0]
    res["width_true"] = float(np.ptp(body.vertices[:, 1]))
    runs = {}
    for label, h, an in (("default", None, a), ("fine", args.fine, a), ("oracle", None, None)):
        if label == "fine" and not args.fine > 0:
            runs[label] = {"error": "skipped (--fine 0)"}
            continue
        if label == "oracle":
            an = _oracle(a, scene)
        t2 = time.perf_counter()
        try:
            c = compare(an, element_size_um=h)
        except Exception as exc:  # a failed compare is a result of the loop, printed
            runs[label] = {"error": f"{type(exc).__name__}: {exc}"}
            continue
        runs[label] = {"time_s": time.perf_counter() - t2, "summary": c.summary, "comparison": c}
    res["runs"] = runs
    comp = runs["default"].get("comparison")
    if comp is not None and comp.depths is not None and len(comp.depths):
        true = _true_depths(a.tracks, gt)
        err = (comp.depths["depth_um"] - true.reindex(comp.depths.index)).abs().dropna()
        if len(err):
            res["depth_error"] = (f"|fitted - true| median {err.median():.2f}, max {err.max():.2f} um "
                                  f"over {len(err)} tracks")
            dd = comp.depths.assign(true=true.reindex(comp.depths.index)).dropna(subset=["true"])
            if "depth_lo_um" in dd and len(dd):
                inside = (dd["true"] >= dd["depth_lo_um"] - 1e-9) & (dd["true"] <= dd["depth_hi_um"] + 1e-9)
                near = dd["true"] < 1.2
                res["depth_inside"] = (f"{inside.mean():.2f} of {len(dd)} tracks ({inside[near].mean():.2f} of the "
                                       f"{int(near.sum())} within 1.2 um of the mid-plane, where |fitted - true| has "
                                       f"median {(dd['depth_um'] - dd['true']).abs()[near].median():.2f} um; the "
                                       f"velocities' alone "
                                       f"{(dd['depth_velocity_um'] - dd['true']).abs()[near].median():.2f} um)")
    res["link"] = _link_scores(a.tracks, gt)
    if comp is not None:
        res["sigmoid_truth"] = _sigmoid_truth(comp, a.tracks, gt, v)
    s = runs["default"].get("summary")
    if s:
        fits = s["scene"]["cells"]
        res["width_meas"] = fits[0]["measured"]["width"] if fits[0].get("measured") else None
    # the true period of each measured orbit's tracer
    true_T = {}
    orbits = (s or {}).get("difference", {}).get("period_ratio", []) or [
        {"particle": o["particle"], "period_measured_s": o["period_s"], "fraction_observed": o["fraction_observed"]}
        for o in a.summary.get("orbits") or []]
    for o in orbits:
        tr = a.tracks[a.tracks["particle"] == o["particle"]]
        true_T[o["particle"]] = _true_period(scene.flow, gt, tr, fps,
                                             window_s=o["fraction_observed"] * o["period_measured_s"])
    res["true_T"] = true_T
    return res


def _range(r):
    return "-" if not r else f"{r[0]:.3f}-{r[1]:.3f}"


def _fmt(x, f="{:.3f}"):
    return "-" if x is None or (isinstance(x, float) and not np.isfinite(x)) else f.format(x)


def report(res):
    print(f"\n== {res['name']}: {res['frames']} frames of {res['columns']} columns, cells {res['look']}; scene (solve + table) {res['scene_s']:.0f} s, "
          f"analyze {res['analyze_s']:.0f} s")
    dv = (res["v_meas"] - res["v_true"]) / res["v_true"] if res["v_meas"] else None
    print(f"v_RBC true {res['v_true']:.3f} measured {_fmt(res['v_meas'])} mm/s (rel {_fmt(dv, '{:+.4f}')}, goal 1 %)")
    print(f"d_RBC true {_fmt(res['d_true'], '{:.2f}')} measured {_fmt(res['d_meas'], '{:.2f}')} um; "
          f"outline width true {res['width_true']:.2f} measured {_fmt(res.get('width_meas'), '{:.2f}')} um")
    runs = res["runs"]
    for label, r in runs.items():
        if "error" in r:
            print(f"compare {label}: {r['error']}")
    per = {}
    for label in ("default", "fine", "oracle"):
        s = runs[label].get("summary")
        for o in (s or {}).get("difference", {}).get("period_ratio", []):
            per.setdefault(o["particle"], {"frac": o["fraction_observed"], "T": o["period_measured_s"],
                                           "rejected": o.get("rejected_by_analysis")})[label] = o["period_simulated_s"]
            if o.get("ratio_range"):
                per[o["particle"]][label + "_range"] = o["ratio_range"]
    if per:
        print(f"{'orbit':>6} {'seen':>5} {'T_meas ms':>9} {'/T_sim':>7} {'/T_true':>8} {'/T_oracle':>10} "
              f"{'T_sim |dT|/T vs fine':>21} {'/T_sim seed +-0.5 px':>21} {'/T_oracle seed +-0.5 px':>24}")
        for pid, o in per.items():
            tt = res["true_T"].get(pid)
            r = [None if o.get(k) is None else o["T"] / o[k] for k in ("default",)]
            rt = None if tt is None else o["T"] / tt
            ro = None if o.get("oracle") is None else o["T"] / o["oracle"]
            err = (None if o.get("default") is None or o.get("fine") is None
                   else abs(o["default"] - o["fine"]) / o["fine"])
            flag = "" if o["frac"] >= 0.8 else "  (< 0.8 turn: no goal)"
            if o.get("rejected"):
                flag += "  (set aside by the analysis' period: " + o["rejected"] + ")"
            print(f"{pid:>6} {o['frac']:5.2f} {1e3 * o['T']:9.2f} {_fmt(r[0]):>7} {_fmt(rt):>8} {_fmt(ro):>10} "
                  f"{_fmt(err, '{:.4f}'):>21} {_range(o.get('default_range')):>21} {_range(o.get('oracle_range')):>24}{flag}")
    for label in ("default", "fine", "oracle"):
        s = runs[label].get("summary")
        if not s:
            continue
        diff, sim = s["difference"], s["simulation"]
        amp = diff.get("sigmoid_amplitude_ratio_median")
        print(f"compare {label:>7}: {runs[label]['time_s']:6.1f} s, h {_fmt(sim.get('element_size_um'), '{}')}, "
              f"{sim['n_unknowns']} unknowns, mean flow {sim['mean_velocity_mm_s']:.4f} mm/s "
              f"(true {res['mean_true']:.4f}), field RMS/v_RBC "
              f"{_fmt(diff.get('velocity_rms_rel'))} ({diff.get('velocity_bins', 0)} bins; near the cells "
              f"{_fmt(diff.get('velocity_rms_rel_near_cells'))} in {diff.get('velocity_bins_near_cells', 0)}; "
              f"the central plane instead: {_fmt(diff.get('velocity_rms_rel_central_plane'))}, near the cells "
              f"{_fmt(diff.get('velocity_rms_rel_near_cells_central_plane'))}), sigmoids compared on "
              f"{diff.get('sigmoid_tracks_compared', 0)} tracks (of {diff.get('sigmoid_tracks_fitted_both', 0)} fitted on "
              "both sides)" + ("" if amp is None else f", amplitude ratio {amp:.3f}")
              + ("" if diff.get("sigmoid_amplitude_ratio_weighted") is None else
                 f" (weighted by the fits' errors {diff['sigmoid_amplitude_ratio_weighted']:.3f} +- "
                 f"{diff['sigmoid_amplitude_ratio_weighted_stderr']:.3f})"))
        goal = diff.get("sigmoid_goal")
        if goal:
            print(f"  sigmoid goal: {'measurable' if goal['measurable'] else 'not measurable'}; "
                  f"{goal['tracks_near_cells']} tracks near the cells, {goal['whole_passes']} passing a whole cell "
                  f"{goal['whole_pass_tracks']}, compared {goal['tracks_compared']}"
                  + (f": {goal['reason']}" if goal["reason"] else "")
                  + (f"; verdict {goal['verdict']} (ratio over the depth ranges {goal['amplitude_ratio_range'][0]:.3f}"
                     f"-{goal['amplitude_ratio_range'][1]:.3f})" if goal.get("verdict") else ""))
        dep = diff.get("track_depth_um")
        if dep and label == "default":
            img = dep.get("image") or {}
            print(f"  the tracers' images: {'used' if img.get('used') else 'not used'} ("
                  + (f"calibrated on {img['n_tracks']} tracks, z^2 sd {img['w_sd_um2']:.2f} um^2"
                     if img.get("used") else str(img.get("reason"))) + f"); depth range median "
                  f"{_fmt(dep.get('range_um_median'), '{:.2f}')} um; the true depth inside the range: "
                  f"{res.get('depth_inside', '-')}")
            print(f"  fitted track depths: median |z| {_fmt(dep['median'], '{:.2f}')} um, "
                  f"{_fmt(dep['fraction_within_1um_of_mid_plane'], '{:.2f}')} of {dep['n_tracks']} tracks within 1 um "
                  f"of the mid-plane; the true depths: {res.get('depth_error', '-')}")
    lk = res.get("link")
    if lk:
        print(f"links of the analysis' tracks against the video's tracers: precision {lk['precision']:.4f}, "
              f"recall {lk['recall']:.4f} ({lk['n_found']} found, {lk['n_true']} true)")
    st = res.get("sigmoid_truth")
    if st is not None and len(st):
        print("sigmoids fitted on both sides (resolved: both plateaus seen on both; true: the tracer's own "
              "positions over the track's frames):")
        print(st.to_string(index=False, float_format=lambda x: f"{x:.3f}"))
    for note in res["notes"]:
        print(f"  analysis note: {note}")
    for note in (runs["default"].get("summary") or {}).get("notes", []):
        print(f"  compare note: {note}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--fine", type=float, default=0.6, help="finer element size (um) for the error of the default (0: not run)")
    ap.add_argument("--cell-x", type=float, default=40.0, dest="cell_x", help="front cell's nose at t = 0 (um)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--look", default=None, help="cell_style of every case's video (default: LOOKS, else filled)")
    ap.add_argument("--single-frames", type=int, default=None, dest="single_frames",
                    help="single: frames of the video (default: while the cell is in view)")
    ap.add_argument("--turns", type=float, default=1.25,
                    help="pairs: the video lasts this many of the longest seeded orbit's periods (frame widened)")
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="ptv_loop_"))
    for name in args.cases:
        report(run_case(name, args, tmp))
        sys.stdout.flush()
    print(f"\nvideos and analyses in {tmp}")
    print("goals: period ratio 1 +- 0.05 (orbits >= 0.8 turn), v_RBC 1 %, field RMS <= 10 % of v_RBC, "
          "sigmoid amplitudes 10 %, compare < 2 min per pair")
    return 0


if __name__ == "__main__":
    sys.exit(main())
