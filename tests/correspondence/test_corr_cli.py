"""``robo-abc correspond`` through its own parser (the lead registers it in the CLI)."""

import argparse
import json

import cv2
import numpy as np
import pytest

from abc_memory.errors import InputError, UserError
from runtime.correspondence import cli
from runtime.correspondence.synthetic import render_object


def _parser():
    p = argparse.ArgumentParser()
    cli.register(p.add_subparsers())
    return p


def test_correspond_prints_json_and_writes_a_picture(tmp_path, capsys):
    obj = render_object("hammer", seed=2)
    src = tmp_path / "src.png"
    cv2.imwrite(str(src), cv2.cvtColor(obj.rgb, cv2.COLOR_RGB2BGR))
    x, y = obj.contact
    args = _parser().parse_args(["correspond", str(src), str(src), "--points", f"{x},{y}", "--json",
                                 "--out", str(tmp_path / "pair.png")])
    assert args.func(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["backend"] == "default-daisy-v3" and out["variant"] == "rot0"
    assert np.hypot(out["target_points"][0][0] - x, out["target_points"][0][1] - y) <= 2.0
    pic = cv2.imread(str(tmp_path / "pair.png"))
    assert pic.shape[1] == 2 * (obj.rgb.shape[1] + 4)


def test_correspond_errors_are_user_errors(tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    args = _parser().parse_args(["correspond", str(bad), str(bad), "--points", "1,1"])
    with pytest.raises(InputError, match="bad.png: not a readable image"):
        args.func(args)
    args = _parser().parse_args(["correspond", str(bad), str(bad), "--points", "1,1", "--dift-path", "x"])
    with pytest.raises(UserError, match="only used with --backend dift"):
        args.func(args)
    with pytest.raises(SystemExit):
        _parser().parse_args(["correspond", "a", "b", "--points", "1"])
