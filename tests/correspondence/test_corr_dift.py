"""The DIFT backend on a tiny random Stable Diffusion saved to a folder and
loaded through the same loader a user takes (no download)."""

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from abc_memory.errors import UserError
from runtime.correspondence import get_backend
from runtime.correspondence.dift import ENV_VAR, DiftConfig

# The paper's t and up_ft_index; small images and 2 noise draws for speed (the first test uses all 8).
CFG = DiftConfig(img_size=32, ensemble_size=2)


@pytest.fixture(scope="module", autouse=True)
def one_torch_thread():
    """Tiny models run fastest on one thread; on a shared 2-core machine two
    threads contend and a map takes ~10x longer."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def backend(tiny_sd_path):
    return get_backend("dift", model_path=tiny_sd_path, config=CFG, device="cpu")


def _image(seed=0, h=24, w=30):
    import cv2

    rng = np.random.default_rng(seed)
    return cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 1.5)


# Away from the border, where upsampled 4x4 feature maps are constant over a few pixels.
PTS = np.array([[7, 6], [20, 10], [23, 17], [9, 16], [14, 8]], np.float32)


def test_self_map_in_one_batched_unet_pass(tiny_sd_path):
    full = get_backend("dift", model_path=tiny_sd_path, config=DiftConfig(img_size=32), device="cpu")
    img = _image()
    calls = []
    h = full.model.unet.register_forward_pre_hook(lambda m, a: calls.append(a[0].shape[0]))
    after = []
    h2 = full.model.unet.conv_out.register_forward_hook(lambda m, a, o: after.append(1))
    try:
        res = full.map_points(img, PTS, img, category="mug", return_maps=True)
    finally:
        h.remove()
        h2.remove()
    # (8 variants + target) x 8 noise draws, one UNet call, stopped after up_blocks[1].
    assert calls == [72] and after == []
    tp, sim, maps = res
    assert tp.shape == (5, 2) and tp.dtype == np.float32
    assert maps.shape == (5, 24, 30) and maps.dtype == np.float32
    # Shared noise: an image matched with itself has identical features at rot0.
    assert res.variant == "rot0" and sim == pytest.approx(1.0, abs=1e-4)
    assert np.abs(tp - PTS).max() <= 1.0
    assert res.backend_id == full.id and full.id.startswith("dift-sd21:tiny-sd21-") and ":img_size=32" in full.id


def test_deterministic_and_batch_split_gives_the_same_features(backend, tiny_sd_path):
    src, tgt = _image(1), _image(2, 28, 20)
    a = backend.map_points(src, PTS, tgt, category="cup", return_maps=True)
    b = backend.map_points(src, PTS, tgt, category="cup", return_maps=True)
    assert np.array_equal(a.target_points, b.target_points) and np.array_equal(a.maps, b.maps)
    split = get_backend("dift", model_path=tiny_sd_path, config=replace(CFG, max_batch=4), device="cpu")
    before = split.model.unet_calls
    c = split.map_points(src, PTS, tgt, category="cup", return_maps=True)
    assert split.model.unet_calls - before == 5  # (8 variants + target) x 2 draws = 18 -> ceil(18 / 4)
    np.testing.assert_allclose(c.maps, a.maps, atol=1e-4)
    assert split.id == backend.id  # batching is not a method parameter
    other = get_backend("dift", model_path=tiny_sd_path, config=replace(CFG, seed=1), device="cpu")
    d = other.map_points(src, PTS, tgt, category="cup", return_maps=True)
    assert not np.allclose(d.maps, a.maps, atol=1e-4)
    assert other.id != backend.id and "seed=1" in other.id


def test_prompts_and_their_cache(backend):
    assert CFG.prompt("mug") == "a photo of a mug"
    assert CFG.prompt(None) == CFG.prompt("") == "a photo of an object"
    assert CFG.prompt("door_handle") == "a photo of a door handle"
    img = _image(3)
    backend.map_points(img, PTS[:1], img, category="kettle")
    backend.map_points(img, PTS[:1], img, category="kettle")
    assert "a photo of a kettle" in backend.model._prompts
    e1 = backend.model.text_embedding("a photo of a kettle")
    assert e1 is backend.model.text_embedding("a photo of a kettle")
    assert not np.allclose(e1.numpy(), backend.model.text_embedding("a photo of a mug").numpy())


def test_earlier_up_block_is_captured(tiny_sd_path):
    b = get_backend("dift", model_path=tiny_sd_path, device="cpu",
                    config=replace(CFG, up_ft_index=0, ensemble_size=1))
    reached = []
    h = b.model.unet.up_blocks[1].register_forward_hook(lambda m, a, o: reached.append(1))
    try:
        ft = b.model.features([_image(4)], "a photo of a mug", b.config)
    finally:
        h.remove()
    assert reached == [] and ft.shape[1] == 64  # up_blocks[0] of the tiny UNet has 64 channels


def test_missing_weights_say_how_to_point_at_them(tmp_path, monkeypatch):
    monkeypatch.delenv(ENV_VAR, raising=False)
    monkeypatch.setenv("HF_HOME", str(tmp_path / "hf"))
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "hf" / "hub"))
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    with pytest.raises(UserError, match=f"--dift-path.*{ENV_VAR}"):
        get_backend("dift", model_path=tmp_path / "nope")
    with pytest.raises(UserError, match="not in the offline Hugging Face cache"):
        get_backend("dift")
    (tmp_path / "half" / "unet").mkdir(parents=True)
    with pytest.raises(UserError, match="lacks vae/, text_encoder/, tokenizer/, scheduler/"):
        get_backend("dift", model_path=tmp_path / "half")


def test_env_var_points_at_the_weights(tiny_sd_path, monkeypatch):
    monkeypatch.setenv(ENV_VAR, str(tiny_sd_path))
    b = get_backend("dift", config=CFG, device="cpu")
    assert b.model.path == Path(tiny_sd_path)


def test_corrupt_weights_are_a_user_error(tiny_sd_path, tmp_path):
    import shutil

    bad = tmp_path / "bad-sd"
    shutil.copytree(tiny_sd_path, bad)
    for f in (bad / "unet").iterdir():
        if f.suffix == ".safetensors":
            f.write_bytes(b"not a safetensors file")
    with pytest.raises(UserError, match="cannot load"):
        get_backend("dift", model_path=bad, device="cpu")


def test_out_of_memory_halves_the_batch(backend, monkeypatch):
    import torch

    src, tgt = _image(5), _image(6)
    want = backend.map_points(src, PTS, tgt, return_maps=True)
    real = type(backend.model)._up_features
    sizes = []

    def small_gpu(self, latents, *a, **k):
        sizes.append(len(latents))
        if len(latents) > 5:
            raise torch.cuda.OutOfMemoryError("CUDA out of memory (simulated)")
        return real(self, latents, *a, **k)

    monkeypatch.setattr(type(backend.model), "_up_features", small_gpu)
    got = backend.map_points(src, PTS, tgt, return_maps=True)
    assert sizes[:2] == [18, 9] and sum(s for s in sizes if s <= 5) == 18  # 18 -> 9 -> 4 4 4 4 2
    np.testing.assert_allclose(got.maps, want.maps, atol=1e-4)


def test_config_is_checked():
    with pytest.raises(ValueError, match="multiple of 8"):
        DiftConfig(img_size=30)
    with pytest.raises(ValueError, match="timestep"):
        DiftConfig(t=1000)
    with pytest.raises(ValueError, match="category"):
        DiftConfig(prompt_template="a photo")
