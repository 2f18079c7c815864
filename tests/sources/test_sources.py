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


def test_folder_gap_is_a_frame_it_lacks_not_damage(tmp_path):
    frames = make_frames(4)
    d = write_folder(tmp_path / "frames", frames)
    (d / "frame_0000000002.png").unlink()
    with open_source(d) as src:
        assert len(src) == 3 and src.indices().tolist() == [0, 2, 3] and src.end == 4
        got = [(i, f) for i, _, f in src]
        assert [i for i, _ in got] == [0, 2, 3]
        assert np.array_equal(got[1][1], frames[2])  # frame 2 is file number 3, whatever is missing
        assert 1 not in src and 2 in src
        with pytest.raises(FrameSourceError, match="no frame file number 2") as e:
            src.read(1)
        assert e.value.frame == 1
    d2 = write_folder(tmp_path / "f2", frames[:2] + [np.zeros((10, 10, 3), np.uint8)])
    with pytest.raises(FrameSourceError) as e:
        list(open_source(d2))
    assert e.value.frame == 2


def _write_numbered(folder: Path, numbers, frames) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for n, f in zip(numbers, frames):
        cv2.imwrite(str(folder / f"frame_{n:010d}.png"), f)
    return folder


def test_folder_of_a_segment_and_of_every_sixth_frame(tmp_path):
    frames = make_frames(10)
    seg = _write_numbered(tmp_path / "seg", range(16827, 16837), frames)
    with open_source(seg, fps=60) as src:
        assert src.indices().tolist() == list(range(16826, 16836))  # number on disk - 1
        assert np.array_equal(src.read(16830), frames[4])
        assert [i for i, _, _ in src.iter_frames(16830, 16833)] == [16830, 16831, 16832]
        assert list(src.iter_frames(0, 100)) == []
        _, t, _ = next(src.iter_frames(16830))
        assert t == pytest.approx(16830 / 60)
    sixth = _write_numbered(tmp_path / "sixth", range(1, 60, 6), frames)
    with open_source(sixth) as src:
        assert src.indices().tolist() == list(range(0, 59, 6)) and len(src) == 10
        assert np.array_equal(src.read(54), frames[9])


def _write_tar(path: Path, folder: Path, prefix: str = "./") -> Path:
    import tarfile

    with tarfile.open(path, "w") as tf:
        for p in sorted(folder.iterdir()):
            tf.add(p, arcname=f"{prefix}{p.name}")
    return path


def test_epic_frame_tar_read_in_place(tmp_path):
    frames = make_frames(8)
    d = write_folder(tmp_path / "frames", frames, ext=".jpg")
    (d / "frame_0000000003.jpg").unlink()
    tar = _write_tar(tmp_path / "P01_01.tar", d)
    with open_source(d) as folder, open_source(tar, fps=50) as src:
        assert type(src).__name__ == "FrameTarSource" and src.random_access
        assert src.indices().tolist() == folder.indices().tolist() == [0, 1, 3, 4, 5, 6, 7]
        for k in (7, 0, 4):  # any order: one seek and one read each
            assert np.array_equal(src.read(k), folder.read(k))
        assert [i for i, _, _ in src] == folder.indices().tolist()
        assert src.fps == 50 and src.damage is None
        with pytest.raises(FrameSourceError, match="no frame file number 3"):
            src.read(2)
        import hashlib

        assert src.content_hash() == hashlib.sha256(tar.read_bytes()).hexdigest()
    # members under a folder name work too; a truncated archive keeps its whole members
    tar2 = _write_tar(tmp_path / "P01_02.tar", d, prefix="P01_02/")
    assert open_source(tar2).indices().tolist() == [0, 1, 3, 4, 5, 6, 7]
    data = tar.read_bytes()
    cut = tmp_path / "cut.tar"
    cut.write_bytes(data[: len(data) // 2])
    with open_source(cut) as src:
        assert 0 < len(src) < 7 and src.damage
        assert all(src.read(i).shape == frames[0].shape for i in src.indices().tolist())


def test_bad_tars(tmp_path):
    (tmp_path / "x.tar").write_bytes(b"not a tar at all" * 100)
    with pytest.raises(InputError, match="x.tar"):
        open_source(tmp_path / "x.tar")
    (tmp_path / "x.tar.gz").write_bytes(b"\x1f\x8b")
    with pytest.raises(InputError, match="compressed tar cannot be read in place"):
        open_source(tmp_path / "x.tar.gz")
    import tarfile

    with tarfile.open(tmp_path / "notes.tar", "w") as tf:
        (tmp_path / "a.txt").write_text("x")
        tf.add(tmp_path / "a.txt", arcname="a.txt")
    with pytest.raises(InputError, match="no frames"):
        open_source(tmp_path / "notes.tar")


def _stamped(i: int, w: int = 160, h: int = 96) -> np.ndarray:
    """A frame whose number is written in its top row as 12 black/white blocks, over varying texture."""
    rng = np.random.default_rng(i)
    img = rng.integers(0, 60, (h, w, 3), dtype=np.uint8) + 60
    cv2.circle(img, (10 + (3 * i) % (w - 20), 60), 8, (0, 0, 255), -1)
    for b in range(12):
        img[0:12, b * 12 : (b + 1) * 12] = 255 if (i >> b) & 1 else 0
    return img


def _stamp_of(img: np.ndarray) -> int:
    return sum(1 << b for b in range(12) if img[3:9, b * 12 + 3 : b * 12 + 9].mean() > 127)


@pytest.mark.parametrize("fourcc,ext", [("mp4v", ".mp4"), ("MJPG", ".avi"), ("XVID", ".avi"), ("FFV1", ".mkv"),
                                        ("mp4v", ".mov"), ("VP80", ".webm")])
def test_video_seeks_land_on_the_frame_they_name(tmp_path, fourcc, ext):
    n = 150
    vw = cv2.VideoWriter(str(tmp_path / f"v{ext}"), cv2.VideoWriter_fourcc(*fourcc), 30.0, (160, 96))
    if not vw.isOpened():
        pytest.skip(f"this OpenCV build cannot write {fourcc}")
    for i in range(n):
        vw.write(_stamped(i))
    vw.release()
    with open_source(tmp_path / f"v{ext}") as src:
        assert not src.random_access
        for k in (97, 3, 140, 12, 13, 60, 149, 0, 61, 75):  # backwards, forwards, next to each other
            assert _stamp_of(src.read_next(k)) == k, (fourcc, k)
        assert src.seek_exact and src.seeks > 0
        # short jumps forward grab rather than seek
        seeks = src.seeks
        for k in (100, 105, 120):
            assert _stamp_of(src.read_next(k)) == k
        assert src.seeks == seeks and src.frames_grabbed >= 4 + 14


def test_video_falls_back_to_grabbing_when_a_seek_misses(tmp_path, monkeypatch):
    vw = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 96))
    for i in range(80):
        vw.write(_stamped(i))
    vw.release()
    src = open_source(tmp_path / "v.mp4")
    real_set = src._cap.set

    def lying_set(prop, value):  # a container whose seeks land 3 frames early
        return real_set(prop, max(0, value - 3))

    monkeypatch.setattr(src, "_cap", type("Cap", (), {"set": staticmethod(lying_set),
                                                       "read": src._cap.read, "grab": src._cap.grab,
                                                       "get": src._cap.get, "release": src._cap.release})())
    assert _stamp_of(src.read_next(50)) == 50
    assert not src.seek_exact
    assert _stamp_of(src.read_next(20)) == 20 and _stamp_of(src.read_next(70)) == 70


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


def test_window_reader_reads_each_frame_once_and_recycles_only_unheld_buffers(tmp_path):
    from abc_memory.sources.windows import WindowReader

    vw = cv2.VideoWriter(str(tmp_path / "v.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 96))
    for i in range(200):
        vw.write(_stamped(i))
    vw.release()
    src = open_source(tmp_path / "v.mp4")
    reader = WindowReader(src)
    kept = None
    for lo, hi in [(10, 20), (15, 30), (100, 110), (105, 140), (190, 199)]:
        win = reader.window(lo, hi)
        assert win.indices() == list(range(lo, hi + 1))
        assert all(_stamp_of(win[i]) == i for i in win.indices())
        if lo == 15:
            kept = (15, win[15])  # the caller still holds a frame of an earlier window
    assert _stamp_of(kept[1]) == kept[0]  # its buffer was not decoded into
    # overlapping windows decode their shared frames once; never more than a window is held
    assert reader.stats.frames_decoded == 11 + 10 + 11 + 30 + 10
    assert reader.stats.peak_frames_held <= 36
    with pytest.raises(ValueError, match="in order"):
        reader.window(0, 5)


def test_window_reader_damage_is_local_for_files_and_final_for_a_stream(tmp_path):
    from abc_memory.sources.windows import WindowReader

    frames = make_frames(12)
    d = write_folder(tmp_path / "frames", frames, ext=".jpg")
    (d / "frame_0000000004.jpg").write_bytes(b"not a jpeg")
    (d / "frame_0000000008.jpg").unlink()
    win = WindowReader(open_source(d)).window(2, 9)
    assert win.indices() == [2, 4, 5, 6, 8, 9] and list(win.failed) == [3] and win.absent == [7]
    avi = write_video(tmp_path / "v.avi", make_frames(40), fourcc="MJPG")
    data = avi.read_bytes()
    avi.write_bytes(data[: len(data) // 2])
    reader = WindowReader(open_source(avi))
    first = reader.window(0, 5)
    later = reader.window(30, 35)
    assert first.indices() == list(range(6)) and not later.frames
    assert reader.damaged_from is not None and reader.damaged_from <= 30
    assert all(e.frame == reader.damaged_from for e in later.failed.values())
