"""ptv analyze: bad input, one line and exit code 2, and outputs never half-written."""

import json

import numpy as np
import pytest

import ptv
from ptv.cli import main
from ptv.io import write_avi, write_sidecar
from ptv.synth._spots import random_spot_positions, render_spots


@pytest.fixture
def beads(tmp_path):
    # 30 frames of isolated bright spots drifting 1 px/frame to the right
    rng = np.random.default_rng(4)
    xy = random_spot_positions((48, 98), 12, rng=rng, min_distance=10.0, margin=8.0)  # isolated, in view
    frames = []
    for f in range(30):
        img = render_spots((48, 128), xy + [f, 0], sigma_px=1.4, counts=2000, background=8, rng=rng)
        frames.append(np.clip(img, 0, 255).astype(np.uint8))
    path = tmp_path / "beads.avi"
    write_avi(path, frames, fps=9000.0)
    return path


def test_analyze_without_pixel_size_is_exit_2(beads, tmp_path, capsys):
    code = main(["analyze", str(beads), "--fps", "9000", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "um_per_px is unknown: pass --um-per-px" in err
    assert not (tmp_path / "out").exists()


def test_analyze_tracks_beads(beads, tmp_path, capsys):
    write_sidecar(beads, ptv.Acquisition(fps=9000.0, um_per_px=0.23, tracer_polarity="bright"))
    out = tmp_path / "out"
    assert main(["--quiet", "analyze", str(beads), "--diameter", "7", "--no-cells", "-o", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["n_frames"] == 30 and summary["n_tracks"] == 12
    import pandas as pd

    tracks = pd.read_parquet(out / "tracks.parquet")
    # 1 px/frame = 0.23 um * 9000 /s = 2.07 mm/s; each spot has ~2000 photons, so the
    # per-frame localization error is ~0.03 px and the smoothed velocity is exact to ~1%
    assert np.nanmedian(tracks["vx_mm_s"]) == pytest.approx(2.07, rel=0.01)


def test_failed_analysis_leaves_previous_output(beads, tmp_path, capsys, monkeypatch):
    write_sidecar(beads, ptv.Acquisition(fps=9000.0, um_per_px=0.23))
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text('{"old": true}\n')
    import ptv.pipeline as pipeline

    def broken_figures(self, folder):
        raise RuntimeError("disk full while drawing")

    monkeypatch.setattr(pipeline.Analysis, "_figures", broken_figures)
    code = main(["analyze", str(beads), "--no-cells", "-o", str(out)])
    assert code == 1
    assert json.loads((out / "summary.json").read_text()) == {"old": True}
    assert sorted(p.name for p in out.iterdir()) == ["summary.json"]
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]


@pytest.mark.parametrize("args, fragment", [
    (["--diameter", "1"], "diameter must be"),
    (["--polarity", "grey"], "invalid choice"),
    (["--fps", "0"], "fps must be positive"),
    (["--processes", "0"], "processes must be a whole number >= 1"),
    (["--processes", "two"], "invalid int value"),
])
def test_analyze_bad_options(args, fragment, beads, tmp_path, capsys):
    code = main(["analyze", str(beads), "--um-per-px", "0.23", "--fps", "9000", *args, "-o", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and fragment in err, err


def test_empty_scene_is_exit_2(tmp_path, capsys):
    # a uniform grey video with read noise: nothing in it
    rng = np.random.default_rng(0)
    frames = np.clip(rng.normal(120, 2, (20, 48, 128)), 0, 255).astype(np.uint8)
    path = tmp_path / "empty.avi"
    write_avi(path, frames, fps=9000.0)
    code = main(["analyze", str(path), "--fps", "9000", "--um-per-px", "0.23", "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and "nothing to analyze" in err, err
    assert not (tmp_path / "out").exists()
