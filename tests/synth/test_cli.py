"""The ``robo-abc synth`` command: clips, scenes and preview end to end, and one-line errors."""

import json

from robo_abc.cli import main


def test_synth_cli_end_to_end(tmp_path, capsys):
    out = tmp_path / "clips"
    rc = main(["synth", "clips", "--out", str(out), "--categories", "cup", "--per-category", "1", "--seed", "3",
               "--formats", "frames", "--duration", "0.5", "--allow-short"])
    assert rc == 0
    clip = out / "cup" / "cup_000"
    assert (clip / "frames" / "frame_0000000001.jpg").exists() and not (clip / "video.mp4").exists()
    assert json.loads((clip / "gt.json").read_text())["n_frames"] == 15
    sc = tmp_path / "scenes"
    assert main(["synth", "scenes", "--out", str(sc), "--categories", "pen", "--seed", "1"]) == 0
    assert (sc / "pen" / "pen_s000" / "rgb.png").exists()
    assert main(["synth", "preview", str(out), "--out", str(tmp_path / "a.png")]) == 0
    assert main(["synth", "preview", str(sc), "--out", str(tmp_path / "b.png")]) == 0
    assert (tmp_path / "a.png").stat().st_size > 1000 and (tmp_path / "b.png").stat().st_size > 1000


def test_synth_cli_errors(tmp_path, capsys):
    assert main(["synth", "clips", "--out", str(tmp_path), "--categories", "teapot"]) == 2
    assert "teapot" in capsys.readouterr().err
    assert main(["synth", "clips", "--out", str(tmp_path), "--formats", "avi"]) == 2
    assert main(["synth", "clips", "--out", str(tmp_path), "--duration", "9"]) == 2
    assert main(["synth", "preview", str(tmp_path), "--out", str(tmp_path / "x.png")]) == 2
    assert "neither" in capsys.readouterr().err
