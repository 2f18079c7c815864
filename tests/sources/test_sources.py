"""Frame sources: every container through open_source, damage handling, seeking, hashing."""

from __future__ import annotations

import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from abc_memory.errors import InputError
from abc_memory.sources import FrameSourceError, cdr, open_source
from abc_memory.sources.mcap_writer import KINDS, write_image_mcap

FIXTURE = Path("/work/shared/fixtures/ros2_compressed_image_sample.mcap")
if not FIXTURE.exists():  # the repo may live elsewhere; shared/ sits beside it
    FIXTURE = (
        Path(__file__).resolve().parents[3] / "shared" / "fixtures" / "ros2_compressed_image_sample.mcap"
    )


def make_frames(n: int = 12, w: int = 64, h: int = 48) -> list[np.ndarray]:
    """Frames that differ strongly from each other (a moving disc, a changing background)."""
    out = []
    for i in range(n):
        f = np.full((h, w, 3), (20 * i) % 200 + 30, np.uint8)
        cv2.circle(f, (5 + 4 * i, h // 2), 6, (0, 0, 255), -1)
        out.append(f)
    return out


def write_video(path: Path, frames, fourcc: str = "mp4v", fps: float = 10.0) -> Path:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h))
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()
    return path


def write_folder(path: Path, frames, ext: str = ".png") -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for i, f in enumerate(frames):
        cv2.imwrite(str(path / f"frame_{i + 1:010d}{ext}"), f)
    return path


# ---- MCAP ----


def test_ros2_fixture_reads():
    with open_source(FIXTURE) as src:
        assert len(src) == 3
        assert src.topic == "/camera/image"
        frames = list(src)
        assert [i for i, _, _ in frames] == [0, 1, 2]
        ts = [t for _, t, _ in frames]
        assert ts[1] - ts[0] == pytest.approx(0.1, abs=1e-6)
        assert src.fps == pytest.approx(10.0)
        # red, green, yellow 1x1 pixels (RGB in the PNGs, BGR here)
        assert [f[0, 0].tolist() for _, _, f in frames] == [[0, 0, 255], [0, 255, 0], [0, 255, 255]]
        assert (src.width, src.height) == (1, 1)
        assert src.read(2)[0, 0].tolist() == [0, 255, 255]
        assert len(src.content_hash()) == 64
        assert src.uri.endswith("#/camera/image")
    assert len(open_source(src.uri)) == 3  # the uri opens the same topic


def test_fixture_cdr_fields():
    from mcap.reader import make_reader

    with open(FIXTURE, "rb") as f:
        _, _, msg = next(iter(make_reader(f).iter_messages()))
    m = cdr.parse_compressed_image(msg.data)
    assert m.frame_id == "camera" and m.format == "png" and m.data.startswith(b"\x89PNG")


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("chunked", [True, False])
def test_mcap_kinds_roundtrip(tmp_path, kind, chunked):
    frames = make_frames(6)
    p = tmp_path / "clip.mcap"
    write_image_mcap(p, frames, kind=kind, fmt="png", fps=15, chunked=chunked)
    with open_source(p) as src:
        assert len(src) == 6 and src.fps == pytest.approx(15.0)
        got = list(src)
        assert all(np.array_equal(f, g) for f, (_, _, g) in zip(frames, got))
        assert np.array_equal(src.read(4), frames[4]) and np.array_equal(src.read(0), frames[0])
        assert src.lenient_frames == 0


def test_cdr_raw_encodings():
    img = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    from abc_memory.sources.mcap_source import McapSource

    for enc, arr, expect in [
        ("bgr8", img, img),
        ("rgb8", img, img[..., ::-1]),
        ("mono8", img[..., 0], np.repeat(img[..., :1], 3, axis=2)),
        ("bgra8", np.dstack([img, np.full((2, 3), 9, np.uint8)]), img),
    ]:
        c = 1 if arr.ndim == 2 else arr.shape[2]
        step = 3 * c + 2  # padded rows
        rows = np.zeros((2, step), np.uint8)
        rows[:, : 3 * c] = arr.reshape(2, -1)
        msg = cdr.parse_image(cdr.write_image(1.5, "cam", 2, 3, enc, step, rows.tobytes()))
        assert msg.stamp == pytest.approx(1.5) and msg.encoding == enc
        out = McapSource.to_bgr(type("S", (), {"lenient_frames": 0})(), msg)
        assert np.array_equal(out, expect), enc
    with pytest.raises(cdr.CdrError):
        cdr.parse_image(cdr.write_image(0, "c", 2, 3, "bgr8", 9, b"x" * 18)[:-5])


def test_mcap_wrong_schema(tmp_path):
    from mcap.writer import Writer

    p = tmp_path / "chatter.mcap"
    with open(p, "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("std_msgs/String", "ros1msg", b"string data")
        cid = w.register_channel("/chatter", "ros1", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=b"\x02\x00\x00\x00hi")
        w.finish()
    with pytest.raises(InputError) as e:
        open_source(p, topic="/chatter")
    assert "/chatter" in str(e.value) and "std_msgs/String" in str(e.value) and str(p.name) in str(e.value)
    with pytest.raises(InputError) as e:
        open_source(p)
    assert "no image topic" in str(e.value) and "std_msgs/String" in str(e.value)
    with pytest.raises(InputError, match="no topic"):
        open_source(p, topic="/camera/image")


def test_mcap_truncated_keeps_good_frames(tmp_path):
    frames = make_frames(8)
    p = tmp_path / "clip.mcap"
    write_image_mcap(p, frames, kind="ros2-compressed", fmt="png", chunked=False)
    data = p.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    src = open_source(cut)
    assert 0 < len(src) < 8 and src.damage
    got = []
    with pytest.raises(FrameSourceError) as e:
        for _i, _, f in src:
            got.append(f)
    assert e.value.frame == len(got) == len(src)
    assert "cut.mcap" in str(e.value)
    assert all(np.array_equal(f, g) for f, g in zip(frames, got))


def test_mcap_corrupt_payload(tmp_path):
    frames = make_frames(4)
    p = tmp_path / "clip.mcap"
    write_image_mcap(p, frames, kind="ros2-compressed", fmt="jpeg", chunked=False)
    data = bytearray(p.read_bytes())
    # garble the third JPEG's header (SOI marker) in place: structure intact, image not
    starts = [i for i in range(len(data) - 1) if data[i : i + 3] == b"\xff\xd8\xff"]
    assert len(starts) == 4
    data[starts[2] : starts[2] + 16] = b"\x00" * 16
    p.write_bytes(bytes(data))
    src = open_source(p)
    got = []
    with pytest.raises(FrameSourceError) as e:
        for i, _, _f in src:
            got.append(i)
    assert got == [0, 1] and e.value.frame == 2
    with pytest.raises(FrameSourceError):
        src.read(2)
    assert src.read(3).shape == frames[3].shape


def test_not_mcap(tmp_path):
    p = tmp_path / "x.mcap"
    p.write_bytes(b"hello world, not mcap")
    with pytest.raises(InputError, match="not an MCAP"):
        open_source(p)


# ---- video ----


def test_video_mp4(tmp_path):
    frames = make_frames(12)
    p = write_video(tmp_path / "clip.mp4", frames)
    with open_source(p) as src:
        assert len(src) == 12 and src.fps == pytest.approx(10.0)
        assert (src.width, src.height) == (64, 48)
        got = list(src)
        assert [i for i, _, _ in got] == list(range(12))
        assert got[3][1] == pytest.approx(0.3)
        # lossy codec: close to the drawn frames, and each frame nearest to its own original
        for i, (_, _, f) in enumerate(got):
            errs = [np.abs(f.astype(int) - g).mean() for g in frames]
            assert int(np.argmin(errs)) == i
        # random access agrees with sequential decoding
        for k in (7, 2, 11, 0):
            assert np.abs(src.read(k).astype(int) - got[k][2]).mean() < 1.0
        sub = [i for i, _, _ in src.iter_frames(4, 7)]
        assert sub == [4, 5, 6]
        h = src.content_hash()
    import hashlib

    assert h == hashlib.sha256(p.read_bytes()).hexdigest()


def test_truncated_mp4(tmp_path):
    p = write_video(tmp_path / "clip.mp4", make_frames(12))
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    with pytest.raises(InputError) as e:
        open_source(p)
    assert "clip.mp4" in str(e.value)
    assert isinstance(e.value, FrameSourceError) and e.value.frame == 0


def test_truncated_avi_keeps_good_frames(tmp_path):
    frames = make_frames(20)
    p = write_video(tmp_path / "clip.avi", frames, fourcc="MJPG")
    data = p.read_bytes()
    p.write_bytes(data[: len(data) // 2])
    src = open_source(p)
    assert len(src) == 20  # what the container declares
    got = []
    with pytest.raises(FrameSourceError) as e:
        for i, _, _ in src:
            got.append(i)
    assert 0 < len(got) < 20 and e.value.frame == len(got)
    assert "clip.avi" in str(e.value) and f"frame {len(got)}" in str(e.value)


# ---- folders ----


def test_folder(tmp_path):
    frames = make_frames(5)
    d = write_folder(tmp_path / "frames", frames)
    (d / "notes.txt").write_text("ignored")
    with open_source(d, fps=50) as src:
        assert len(src) == 5 and src.fps == 50
        got = list(src)
        assert all(np.array_equal(f, g) for f, (_, _, g) in zip(frames, got))
        assert got[2][1] == pytest.approx(2 / 50)
        assert np.array_equal(src.read(0), frames[0])  # index 0 = frame_0000000001
        assert src.frame_path(0).name == "frame_0000000001.png"
        h1 = src.content_hash()
    # the hash follows names and bytes
    shutil.copytree(d, tmp_path / "copy")
    assert open_source(tmp_path / "copy").content_hash() == h1
    (tmp_path / "copy" / "frame_0000000005.png").rename(tmp_path / "copy" / "frame_0000000006.png")
    assert open_source(tmp_path / "copy").content_hash() != h1


def test_folder_corrupt_jpeg(tmp_path):
    frames = make_frames(6)
    d = write_folder(tmp_path / "frames", frames, ext=".jpg")
    bad = d / "frame_0000000004.jpg"
    bad.write_bytes(bad.read_bytes()[:200])  # truncated JPEG
    src = open_source(d)
    got = []
    with pytest.raises(FrameSourceError) as e:
        for i, _, _ in src:
            got.append(i)
    assert got == [0, 1, 2] and e.value.frame == 3
    assert "frame_0000000004.jpg" in str(e.value)
    (d / "frame_0000000005.jpg").write_bytes(b"garbage, not an image")
    with pytest.raises(FrameSourceError, match="frame_0000000005.jpg"):
        src.read(4)
    assert src.read(5).shape == (48, 64, 3)


def test_folder_gap_and_size_change(tmp_path):
    frames = make_frames(4)
    d = write_folder(tmp_path / "frames", frames)
    (d / "frame_0000000002.png").unlink()
    with pytest.raises(FrameSourceError) as e:
        list(open_source(d))
    assert e.value.frame == 1 and "missing" in str(e.value)
    d2 = write_folder(tmp_path / "f2", frames[:2] + [np.zeros((10, 10, 3), np.uint8)])
    with pytest.raises(FrameSourceError) as e:
        list(open_source(d2))
    assert e.value.frame == 2


def test_bad_paths(tmp_path):
    with pytest.raises(InputError, match="no such file"):
        open_source(tmp_path / "missing.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no frames"):
        open_source(tmp_path / "empty")
    clip = tmp_path / "clip"
    write_folder(clip / "frames", make_frames(2))
    with pytest.raises(InputError, match="frames/ folder"):
        open_source(clip)
    (tmp_path / "a.txt").write_text("x")
    with pytest.raises(InputError, match="unsupported"):
        open_source(tmp_path / "a.txt")
    (tmp_path / "e.mp4").write_bytes(b"")
    with pytest.raises(InputError, match="empty"):
        open_source(tmp_path / "e.mp4")


def test_lenient_png_only_for_checksum_damage():
    from abc_memory.sources.images import decode_image

    img = np.random.default_rng(0).integers(0, 255, (5, 7, 3), dtype=np.uint8)
    ok, buf = cv2.imencode(".png", img)
    data = bytearray(buf.tobytes())
    assert decode_image(bytes(data))[1] is False
    # break the IDAT CRC: OpenCV refuses, the lenient path recovers the exact pixels
    i = data.index(b"IDAT")
    (length,) = struct.unpack(">I", data[i - 4 : i])
    data[i + 4 + length] ^= 0xFF
    out, lenient = decode_image(bytes(data))
    assert lenient and np.array_equal(out, img)
    with pytest.raises(ValueError):
        decode_image(b"\x89PNG\r\n\x1a\n" + b"\x00" * 20)
