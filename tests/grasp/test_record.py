"""``robo-abc grasp --record episode.rrd``: a grasp episode as a Rerun recording, read back with rerun-sdk's own reader."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from abc_memory.errors import UserError
from robo_abc.cli import main
from runtime.grasp.pipeline import PipelineConfig, ScenePipeline
from runtime.grasp.pointcloud import PointCloudConfig, valid_depth
from runtime.grasp.record import EXTRA, record_episode
from tests.grasp.test_grasp_pipeline import FAST

FAST_SET = [f"sim.{k}={getattr(FAST, k)}" for k in ("settle_time", "move_time", "approach_time", "close_time",
                                                      "lift_time", "hold_time")]
ENTITIES = {
    "/world", "/world/camera", "/world/camera/image", "/world/camera/image/rgb", "/world/camera/image/depth",
    "/world/camera/image/object_box", "/world/camera/image/p_star", "/world/camera/image/gt_point", "/world/points",
    "/world/contact_point", "/world/grasp/candidates", "/world/grasp/candidate_centres", "/world/grasp/chosen",
    "/world/grasp/chosen/gripper", "/world/grasp/chosen/approach", "/world/robot/ee_path", "/world/robot/links",
    "/world/robot/skeleton", "/world/object/position", "/robot/joints/arm", "/robot/joints/fingers", "/robot/phase",
    "/outcome/object_height", "/outcome/lift_success", "/outcome/object_rise", "/outcome/summary",
}


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    from abc_memory.synth.scenes import generate_scenes

    return generate_scenes(tmp_path_factory.mktemp("scenes"), ["knife"], 1, seed=3)[0]


@pytest.fixture(scope="module")
def episode(scene_dir, tmp_path_factory):
    """One ground-truth grasp with its trajectory, recorded through the Python API."""
    traj: list = []
    out = ScenePipeline(None, PipelineConfig(point_source="ground_truth", sim=FAST)).run(scene_dir, trajectory=traj)
    path = record_episode(tmp_path_factory.mktemp("rec") / "episode.rrd", out, scene_dir, trajectory=traj,
                          max_candidates=50)
    return out, traj, path


def read(path) -> dict[str, list]:
    """Entity path -> its chunks as Arrow record batches (the footer must be there: a complete file)."""
    from rerun.chunk import RrdReader

    chunks: dict[str, list] = {}
    for c in RrdReader(path).store().stream():
        chunks.setdefault(c.entity_path, []).append(c.to_record_batch())
    return chunks


def column(chunks, entity, name):
    """Every row of one component column of one entity, in index order, as Python lists."""
    rows = []
    for b in chunks[entity]:
        if name in b.schema.names:
            col = b.column(name).to_pylist()
            if "sim_step" in b.schema.names:
                col = [c for _, c in sorted(zip(b.column("sim_step").to_pylist(), col, strict=True))]
            rows += col
    return rows


def one(chunks, entity, name):
    """The single instance of a static, single-row component (a pose, a matrix, a text)."""
    (row,) = column(chunks, entity, name)
    (value,) = row
    return value


def test_recording_holds_the_episode(episode, scene_dir):
    from abc_memory.synth.scenes import load_scene

    out, traj, path = episode
    assert out.lift_success and traj, out.to_json()
    ch = read(path)
    assert ENTITIES <= set(ch), ENTITIES - set(ch)
    # the depth image as a world cloud: one point per valid depth pixel (stride 1), coloured
    sc = load_scene(scene_dir)
    n_valid = int(valid_depth(sc.depth, PointCloudConfig()).sum())
    (pts,) = column(ch, "/world/points", "Points3D:positions")
    (cols,) = column(ch, "/world/points", "Points3D:colors")
    assert len(pts) == len(cols) == n_valid > 1000
    # the chosen grasp at the outcome's pose
    g = out.plan.grasp
    np.testing.assert_allclose(one(ch, "/world/grasp/chosen", "Transform3D:translation"), g.translation, atol=1e-6)
    m = one(ch, "/world/grasp/chosen", "Transform3D:mat3x3")
    np.testing.assert_allclose(np.reshape(m, (3, 3), order="F"), g.rotation, atol=1e-6)  # Rerun: column-major
    # candidates: capped at max_candidates, two strips per glyph
    assert len(column(ch, "/world/grasp/candidate_centres", "Points3D:positions")[0]) == min(
        50, out.plan.counts["candidates"])
    assert len(column(ch, "/world/grasp/candidates", "LineStrips3D:strips")[0]) == 2 * min(
        50, out.plan.counts["candidates"])
    # the joint trajectory: one row of 7 (arm) and 2 (fingers) per simulation step, in order
    arm = column(ch, "/robot/joints/arm", "Scalars:scalars")
    fingers = column(ch, "/robot/joints/fingers", "Scalars:scalars")
    assert len(arm) == len(fingers) == len(traj) and {len(r) for r in arm} == {7}
    np.testing.assert_allclose(arm, [s.arm_q for s in traj], atol=1e-6)
    steps = sorted(v for b in ch["/robot/joints/arm"] if "sim_step" in b.schema.names
                   for v in b.column("sim_step").to_pylist())
    assert steps == list(range(len(traj)))
    # ... as many steps as the simulation ran (its own account of its time, to rounding of each phase)
    assert abs(len(traj) * FAST.timestep - out.sim.sim_time) <= 6 * FAST.timestep
    links = column(ch, "/world/robot/links", "Points3D:positions")
    assert len(links) == len(traj) and {len(r) for r in links} == {13}  # the base and the Panda's 12 links
    assert len(column(ch, "/outcome/object_height", "Scalars:scalars")) == len(traj)
    labels = column(ch, "/world/robot/ee_path", "LineStrips3D:labels")[0]
    assert labels == ["settle", "move", "approach", "close", "lift", "hold"]
    assert column(ch, "/outcome/lift_success", "Scalars:scalars") == [[1.0]]
    ((rise,),) = column(ch, "/outcome/object_rise", "Scalars:scalars")
    assert rise == pytest.approx(out.sim.object_rise, abs=1e-9)
    # the camera: p* in 3-D, through the logged pose and pinhole, lands on the logged 2-D p*
    cam_t = one(ch, "/world/camera", "Transform3D:translation")
    cam_r = np.reshape(one(ch, "/world/camera", "Transform3D:mat3x3"), (3, 3), order="F")
    k = np.reshape(one(ch, "/world/camera/image", "Pinhole:image_from_camera"), (3, 3), order="F")
    p3 = one(ch, "/world/contact_point", "Points3D:positions")
    p2 = one(ch, "/world/camera/image/p_star", "Points2D:positions")
    q = cam_r.T @ (np.asarray(p3) - cam_t)
    uv = (k @ q)[:2] / q[2]
    np.testing.assert_allclose(uv, p2, atol=0.01)
    np.testing.assert_allclose(np.asarray(p2) - 0.5, out.point, atol=1e-4)  # Rerun: (0, 0) is the corner
    summary = one(ch, "/outcome/summary", "TextDocument:text")
    assert "lift success: **True**" in summary and f"simulation steps recorded: {len(traj)}" in summary


def test_trajectory_does_not_change_the_outcome(episode, scene_dir):
    out, traj, _ = episode
    again = ScenePipeline(None, PipelineConfig(point_source="ground_truth", sim=FAST)).run(scene_dir)
    assert again.sim.to_json() == out.sim.to_json()
    assert [s.phase for s in traj][-1] == "hold" and traj[0].phase == "settle"
    np.testing.assert_allclose(traj[-1].object_position[2] - traj[0].object_position[2], out.sim.object_rise,
                               atol=0.01)


def test_grasp_cli_record(scene_dir, episode, tmp_path, capsys):
    out, traj, _ = episode
    path = tmp_path / "ep.rrd"
    sets = [a for s in FAST_SET for a in ("--set", s)]
    rc = main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--json", "--record", str(path), *sets])
    d = json.loads(capsys.readouterr().out)
    assert rc == 0 and d["recording"] == str(path) and d["lift_success"]
    assert [p.name for p in tmp_path.iterdir()] == ["ep.rrd"]  # no temporary file left beside it
    ch = read(path)
    assert ENTITIES <= set(ch)
    t = one(ch, "/world/grasp/chosen", "Transform3D:translation")
    np.testing.assert_allclose(t, d["grasp"]["grasp"]["translation"], atol=2e-6)
    # the CLI draws at most 200 candidates; the same deterministic episode as the Python API's
    assert len(column(ch, "/world/grasp/candidate_centres", "Points3D:positions")[0]) == min(
        200, d["grasp"]["candidates"]["candidates"])
    assert len(column(ch, "/robot/joints/arm", "Scalars:scalars")) == len(traj)


def test_record_without_the_extra(scene_dir, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # `import rerun` raises ImportError

    def no_sim(*a, **k):
        raise AssertionError("the simulation ran before the missing extra was reported")

    monkeypatch.setattr(ScenePipeline, "run", no_sim)
    rc = main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--record", str(tmp_path / "ep.rrd")])
    err = capsys.readouterr().err
    assert rc == 2 and EXTRA in err and "pip install 'robo-abc-memory[rerun]'" in err and len(err.splitlines()) == 1
    assert not list(tmp_path.iterdir())


def test_record_needs_rerun_046(monkeypatch):
    import rerun

    from runtime.grasp.record import require_rerun

    monkeypatch.setattr(rerun, "__version__", "0.20.3")
    with pytest.raises(UserError, match=r"rerun-sdk 0\.46\.x, found 0\.20\.3"):
        require_rerun()


def test_record_bad_path(scene_dir, episode, tmp_path, capsys):
    for bad in ("ep.mp4", "ep", "ep.rrd.txt"):
        assert main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--record",
                     str(tmp_path / bad)]) == 2
        assert "must end in .rrd" in capsys.readouterr().err
    assert main(["grasp", "--scene", str(scene_dir), "--point", "ground-truth", "--record",
                 str(tmp_path / "missing" / "ep.rrd")]) == 2
    assert "no such folder" in capsys.readouterr().err
    with pytest.raises(UserError, match=r"must end in \.rrd"):
        record_episode(tmp_path / "ep.txt", episode[0], scene_dir)


def test_record_is_atomic(scene_dir, episode, tmp_path, monkeypatch):
    import runtime.grasp.record as record

    out, traj, _ = episode
    target = tmp_path / "ep.rrd"
    target.write_bytes(b"an earlier recording")

    def crash(*a, **k):
        raise RuntimeError("crash while logging")

    monkeypatch.setattr(record, "_log_trajectory", crash)
    with pytest.raises(RuntimeError, match="crash while logging"):
        record_episode(target, out, scene_dir, trajectory=traj)
    assert target.read_bytes() == b"an earlier recording"
    assert [p.name for p in tmp_path.iterdir()] == ["ep.rrd"]
