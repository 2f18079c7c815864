"""Encoders: the weight-free default (shape/colour retrieval) and CLIP through its real offline loader."""

from __future__ import annotations

import numpy as np
import pytest

from abc_memory.encoders import get_encoder
from abc_memory.encoders.default import DefaultEncoder, DefaultEncoderConfig
from abc_memory.errors import InputError, UserError
from abc_memory.synth.shapes import shape_crop


def test_default_shape_norm_determinism():
    enc = get_encoder("default")
    assert enc.id == "default-silhouette-v2" and enc.dim == 512
    rng = np.random.default_rng(1)
    ims = [
        rng.integers(0, 255, (int(rng.integers(1, 80)), int(rng.integers(1, 80)), 3), dtype=np.uint8)
        for _ in range(7)
    ]
    ims.append(np.zeros((5, 9), np.uint8))  # grey, flat
    ims.append(rng.random((30, 20, 4)).astype(np.float32))  # RGBA float in [0, 1]
    v = enc.encode(ims)
    assert v.shape == (9, 512) and v.dtype == np.float32
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(v, enc.encode(ims))
    one = np.concatenate([enc.encode([im]) for im in ims])
    assert np.allclose(one, v, atol=1e-6)
    small_batches = DefaultEncoder(batch_size=2).encode(ims)
    assert np.allclose(small_batches, v, atol=1e-6)
    assert enc.encode([]).shape == (0, 512)
    with pytest.raises(InputError, match="image 1"):
        enc.encode([ims[0], np.zeros((4, 4, 2), np.uint8)])


def test_default_retrieves_by_shape_across_colours():
    enc = get_encoder("default")
    kinds = ["disc", "bar", "mug"]
    colours = [(200, 30, 30), (30, 160, 40), (40, 60, 200), (220, 200, 40)]
    gallery, labels = [], []
    for k in kinds:
        for c in colours[:3]:
            gallery.append(shape_crop(k, c, seed=len(gallery)))
            labels.append(k)
    g = enc.encode(gallery)
    # queries in a colour the gallery never shows, other sizes and noise
    hits = 0
    for qi, k in enumerate(kinds):
        q = enc.encode([shape_crop(k, colours[3], size=(100, 140), seed=100 + qi)])
        best = int(np.argmax(g @ q[0]))
        hits += labels[best] == k
    assert hits == 3


def test_default_colour_separates_same_shape():
    enc = get_encoder("default")
    red, blue = shape_crop("disc", (210, 30, 30), seed=1), shape_crop("disc", (30, 30, 210), seed=2)
    q = enc.encode([shape_crop("disc", (200, 40, 35), seed=3)])[0]
    g = enc.encode([red, blue])
    assert g[0] @ q > g[1] @ q


def test_default_config_changes_id():
    e = DefaultEncoder(DefaultEncoderConfig(orientations=8))
    assert e.id.startswith("default-silhouette-v2:") and e.dim == 512 - 4 * 31
    assert e.encode([shape_crop("bar", (1, 2, 3))]).shape == (1, e.dim)
    with pytest.raises(UserError, match="unknown encoder"):
        get_encoder("resnet")


# ---- CLIP: a tiny random model saved to a folder and loaded the way a user loads the real one ----


@pytest.fixture(scope="module")
def tiny_clip(tmp_path_factory):
    import torch  # dependencies of the project, not optional: a missing one is a failure
    import transformers
    folder = tmp_path_factory.mktemp("tiny-clip")
    cfg = transformers.CLIPVisionConfig(
        hidden_size=32,
        intermediate_size=64,
        num_hidden_layers=2,
        num_attention_heads=4,
        patch_size=16,
        image_size=64,
        projection_dim=16,
    )
    torch.manual_seed(0)
    transformers.CLIPVisionModelWithProjection(cfg).save_pretrained(folder)
    proc_cls = getattr(transformers, "CLIPImageProcessorPil", None) or transformers.CLIPImageProcessor
    proc_cls(size={"shortest_edge": 64}, crop_size={"height": 64, "width": 64}).save_pretrained(folder)
    return folder


def test_clip_tiny(tiny_clip):
    enc = get_encoder("clip", path=tiny_clip, device="cpu", batch_size=3)
    assert enc.dim == 16
    assert enc.id.startswith("clip-vit-h32-l2-p16-i64-d16:") and len(enc.id.split(":")[1]) == 16
    rng = np.random.default_rng(0)
    ims = [
        rng.integers(0, 255, (int(rng.integers(20, 90)), int(rng.integers(20, 90)), 3), dtype=np.uint8)
        for _ in range(7)
    ]
    v = enc.encode(ims)
    assert v.shape == (7, 16) and v.dtype == np.float32
    assert np.allclose(np.linalg.norm(v, axis=1), 1.0, atol=1e-5)
    assert np.allclose(v, enc.encode(ims), atol=1e-6)
    one = np.concatenate([enc.encode([im]) for im in ims])
    assert np.allclose(one, v, atol=1e-5)
    assert not np.allclose(v[0], v[1])
    # same weights, same id; the id follows the weights
    assert get_encoder("clip", path=tiny_clip, device="cpu").id == enc.id


def test_clip_id_follows_weights(tiny_clip, tmp_path):
    import shutil

    import torch
    import transformers

    other = tmp_path / "other"
    shutil.copytree(tiny_clip, other)
    m = transformers.CLIPVisionModelWithProjection.from_pretrained(other)
    with torch.no_grad():
        m.visual_projection.weight.mul_(2)
    m.save_pretrained(other)
    assert (
        get_encoder("clip", path=other, device="cpu").id
        != get_encoder("clip", path=tiny_clip, device="cpu").id
    )


def test_clip_missing_weights_is_a_clear_error(tmp_path, monkeypatch):
    with pytest.raises(UserError, match="does not exist.*save_pretrained"):
        get_encoder("clip", path=tmp_path / "nowhere")
    (tmp_path / "empty").mkdir()
    with pytest.raises(UserError, match="no config.json"):
        get_encoder("clip", path=tmp_path / "empty")
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    with pytest.raises(UserError, match="offline Hugging Face cache"):
        get_encoder("clip")
