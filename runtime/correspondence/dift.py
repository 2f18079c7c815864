"""DIFT correspondence: Stable Diffusion 2.1 UNet features (Tang et al. 2023,
"Emergent Correspondence from Image Diffusion"), as Robo-ABC uses them.

Per image: resize to ``img_size`` square, VAE-encode (x scaling factor), add
noise at timestep ``t`` with the scheduler, run the UNet once conditioned on
"a photo of a <category>", and keep the output of ``unet.up_blocks[up_ft_index]``
(a forward hook captures it and stops the rest of the pass). ``ensemble_size``
noise draws are averaged. Source and target features are bilinearly upsampled
to their crop sizes; each source point's feature is compared (cosine) with every
target pixel and the argmax is the mapped point.

Batched: the 8 rotation/flip variants of the source and the target, times the
ensemble, go through the VAE and the UNet as one batch (split only when it is
larger than ``max_batch``). The ensemble's noise (and the VAE's latent sample)
is seeded and *shared* by all images of a call (common random numbers): the
source and the target are perturbed alike, so an image matched with itself
gives identical features, and the same inputs give the same output.

Weights are never downloaded: they come from ``model_path`` (a folder in the
diffusers layout: ``unet/ vae/ text_encoder/ tokenizer/ scheduler/``, e.g.
``StableDiffusionPipeline.from_pretrained("stabilityai/stable-diffusion-2-1")
.save_pretrained(DIR)`` run once where there is a network), else env
``ROBO_ABC_DIFT_PATH``, else the offline Hugging Face cache. CUDA in fp16 when
present, CPU in fp32 otherwise.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, fields
from pathlib import Path
from typing import ClassVar

import numpy as np

from abc_memory.errors import UserError

from .base import CorrespondenceResult, check_image, check_points, pick_variant
from .variants import VARIANT_NAMES, transform_image, transform_points

ENV_VAR = "ROBO_ABC_DIFT_PATH"
HF_REPO = "stabilityai/stable-diffusion-2-1"
SUBFOLDERS = ("unet", "vae", "text_encoder", "tokenizer", "scheduler")


@dataclass(frozen=True)
class DiftConfig:
    """DIFT's parameters, with the values of Tang et al. for SD 2.1."""

    PAPER: ClassVar[dict[str, str]] = {
        "img_size": "768 (DIFT on SD 2.1, Tang et al. 2023)", "t": "261 (DIFT)", "up_ft_index": "1 (DIFT)",
        "ensemble_size": "8 (DIFT)", "variants": "all 8 rotations and flips of the source",
    }

    img_size: int = 768  # images are resized to img_size x img_size
    t: int = 261  # diffusion timestep of the added noise
    up_ft_index: int = 1  # features = output of unet.up_blocks[up_ft_index]
    ensemble_size: int = 8  # noise draws averaged
    prompt_template: str = "a photo of a {category}"
    empty_prompt: str = "a photo of an object"  # when no category is given
    seed: int = 0
    # UNet images per call; (8 variants + target) x 8 draws = 72 is one call. Halved
    # automatically on a CUDA out-of-memory error.
    max_batch: int = 72
    variants: tuple[str, ...] = VARIANT_NAMES

    def __post_init__(self):
        if self.img_size < 8 or self.img_size % 8:
            raise ValueError(f"DiftConfig.img_size must be a positive multiple of 8 (the VAE's stride), got {self.img_size}")
        if not 0 <= self.t < 1000:
            raise ValueError(f"DiftConfig.t must be a training timestep in [0, 1000), got {self.t}")
        if self.ensemble_size < 1 or self.max_batch < 1:
            raise ValueError("DiftConfig.ensemble_size and max_batch must be at least 1")
        if "{category}" not in self.prompt_template:
            raise ValueError(f"DiftConfig.prompt_template must contain '{{category}}', got {self.prompt_template!r}")

    def prompt(self, category: str | None) -> str:
        cat = (category or "").strip().replace("_", " ")
        return self.prompt_template.format(category=cat) if cat else self.empty_prompt


_HOW = (
    f"point --dift-path (or env {ENV_VAR}) at a local Stable Diffusion 2.1 folder in the diffusers layout "
    f"({'/, '.join(SUBFOLDERS)}/), e.g. one written by "
    f"StableDiffusionPipeline.from_pretrained('{HF_REPO}').save_pretrained(DIR) on a machine with a network; "
    "weights are never downloaded at run time"
)


def resolve_model_path(model_path: str | os.PathLike | None = None) -> Path:
    """The Stable Diffusion folder to load: ``model_path``, else env
    ``ROBO_ABC_DIFT_PATH``, else the offline Hugging Face cache; a
    :class:`UserError` saying what to do when none is there."""
    where = None
    if model_path:
        where = "model_path"
    elif os.environ.get(ENV_VAR):
        model_path, where = os.environ[ENV_VAR], f"env {ENV_VAR}"
    if model_path:
        p = Path(model_path).expanduser()
        if not p.is_dir():
            raise UserError(f"DIFT weights: {p} ({where}) is not a folder; {_HOW}")
    else:
        try:
            from huggingface_hub import snapshot_download

            p = Path(snapshot_download(HF_REPO, local_files_only=True))
        except Exception:  # noqa: BLE001 - any failure means "not cached"
            raise UserError(f"DIFT weights: no model folder given and {HF_REPO} is not in the offline "
                            f"Hugging Face cache; {_HOW}") from None
    missing = [d for d in SUBFOLDERS if not (p / d).is_dir()]
    if missing:
        raise UserError(f"DIFT weights: {p} lacks {', '.join(d + '/' for d in missing)}; {_HOW}")
    return p


def model_id(path: Path) -> str:
    """``dift-sd21:<folder>-<hash>``: the hash covers the UNet's config and the
    names and sizes of every weight file, so other weights get another id."""
    h = hashlib.sha256()
    for sub in SUBFOLDERS:
        d = path / sub
        for f in sorted(d.iterdir()):
            if not f.is_file():
                continue
            h.update(f"{sub}/{f.name}:{f.stat().st_size}".encode())
            if f.suffix == ".json":
                h.update(f.read_bytes())
    return f"dift-sd21:{path.name}-{h.hexdigest()[:10]}"


class _StopForward(Exception):
    """Raised by the feature hook: nothing after the wanted up-block is needed."""


class DiftModel:
    """The loaded SD 2.1 parts and a per-prompt text-embedding cache."""

    def __init__(self, path: Path, device=None, dtype=None):
        import torch
        from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
        from transformers import CLIPTextModel, CLIPTokenizer

        if device is None:
            device = "cuda" if torch.cuda.is_available() else "cpu"
        self.device = torch.device(device)
        if dtype is None:
            dtype = torch.float16 if self.device.type == "cuda" else torch.float32
        elif isinstance(dtype, str):
            dtype = getattr(torch, dtype)
        self.dtype = dtype
        kw = {"local_files_only": True}
        try:
            self.unet = UNet2DConditionModel.from_pretrained(path, subfolder="unet", torch_dtype=dtype, **kw)
            self.vae = AutoencoderKL.from_pretrained(path, subfolder="vae", torch_dtype=dtype, **kw)
            self.text_encoder = CLIPTextModel.from_pretrained(path, subfolder="text_encoder", torch_dtype=dtype, **kw)
            self.tokenizer = CLIPTokenizer.from_pretrained(path, subfolder="tokenizer", **kw)
            self.scheduler = DDIMScheduler.from_pretrained(path, subfolder="scheduler", **kw)
        except (OSError, ValueError, KeyError) as exc:
            raise UserError(f"DIFT weights: cannot load {path}: {str(exc).splitlines()[0]}; {_HOW}") from None
        for m in (self.unet, self.vae, self.text_encoder):
            m.to(self.device).eval().requires_grad_(False)
        self.path = path
        self.id = model_id(path)
        self._prompts: dict[str, object] = {}
        self.unet_calls = 0  # UNet forward passes made (the tests check the batching)

    def text_embedding(self, prompt: str):
        """[1, L, D] CLIP text embedding of ``prompt``, computed once per prompt."""
        import torch

        if prompt not in self._prompts:
            ids = self.tokenizer(
                prompt, padding="max_length", max_length=self.tokenizer.model_max_length,
                truncation=True, return_tensors="pt",
            ).input_ids.to(self.device)
            with torch.no_grad():
                self._prompts[prompt] = self.text_encoder(ids)[0].to(self.dtype)
        return self._prompts[prompt]

    def features(self, images: list[np.ndarray], prompt: str, cfg: DiftConfig):
        """Ensemble-averaged up-block features of RGB uint8 images: float32 [B, C, h, w]."""
        import torch
        import torch.nn.functional as F

        s = cfg.img_size
        # Per-image resize (the variants' shapes differ) to img_size x img_size, as DIFT does.
        x = torch.cat([
            F.interpolate(torch.from_numpy(np.ascontiguousarray(im)).permute(2, 0, 1)[None].float(),
                          size=(s, s), mode="bilinear", align_corners=False, antialias=True)
            for im in images
        ])
        x = (x / 127.5 - 1.0).clamp(-1, 1).to(self.device, self.dtype)
        b, e = x.shape[0], cfg.ensemble_size
        gen = torch.Generator(device="cpu").manual_seed(int(cfg.seed))
        with torch.no_grad():
            dist = self.vae.encode(x).latent_dist
            mean, std = dist.mean, dist.std
            shape = (e, 1, *mean.shape[1:])
            eps = torch.randn(shape, generator=gen).to(self.device, self.dtype)
            noise = torch.randn(shape, generator=gen).to(self.device, self.dtype)
            lat = (mean[None] + std[None] * eps) * self.vae.config.scaling_factor  # [E, B, 4, h, w]
            lat = lat.reshape(e * b, *mean.shape[1:])
            noise = noise.expand(e, b, *mean.shape[1:]).reshape(e * b, *mean.shape[1:])
            ts = torch.full((e * b,), int(cfg.t), dtype=torch.long, device=self.device)
            noisy = self.scheduler.add_noise(lat, noise, ts)
            emb = self.text_embedding(prompt)
            feats, i, step = [], 0, max(1, int(cfg.max_batch))
            while i < e * b:
                chunk = noisy[i:i + step]
                try:
                    feats.append(self._up_features(chunk, ts[: len(chunk)], emb.expand(len(chunk), -1, -1), cfg))
                except torch.cuda.OutOfMemoryError:
                    if len(chunk) == 1:
                        raise
                    # A smaller GPU: retry this chunk in halves (same result, more calls).
                    torch.cuda.empty_cache()
                    step = max(1, len(chunk) // 2)
                    continue
                i += len(chunk)
            ft = torch.cat(feats).float().reshape(e, b, *feats[0].shape[1:]).mean(0)
        return ft

    def _up_features(self, latents, ts, emb, cfg: DiftConfig):
        blocks = self.unet.up_blocks
        if not 0 <= cfg.up_ft_index < len(blocks):
            raise UserError(f"DiftConfig.up_ft_index={cfg.up_ft_index}: this UNet has {len(blocks)} up-blocks")
        box = {}

        def hook(_module, _inputs, output):
            box["ft"] = output[0] if isinstance(output, tuple) else output
            raise _StopForward

        handle = blocks[cfg.up_ft_index].register_forward_hook(hook)
        try:
            self.unet_calls += 1
            self.unet(latents, ts, encoder_hidden_states=emb)
        except _StopForward:
            pass
        finally:
            handle.remove()
        if "ft" not in box:
            raise RuntimeError("DIFT: the UNet forward pass never reached the feature up-block")
        return box["ft"]


def _config_tag(cfg: DiftConfig) -> str:
    """``""`` for the paper's parameters, else ``":name=value,..."`` of those that
    differ (they change the features, so they belong in the id)."""
    d = DiftConfig()
    parts = []
    for f in fields(DiftConfig):
        v = getattr(cfg, f.name)
        if f.name == "max_batch" or v == getattr(d, f.name):
            continue
        parts.append(f"{f.name}={'+'.join(v) if isinstance(v, tuple) else v}")
    return ":" + ",".join(parts) if parts else ""


class DiftBackend:
    """Dense correspondence from DIFT features (see the module docstring)."""

    name = "dift"

    def __init__(self, model_path=None, device=None, config: DiftConfig | None = None, dtype=None):
        self.config = config or DiftConfig()
        self.model = DiftModel(resolve_model_path(model_path), device=device, dtype=dtype)
        self.id = self.model.id + _config_tag(self.config)

    def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
        """Map ``source_points`` onto ``target_rgb``; ``category`` fills the prompt."""
        import torch
        import torch.nn.functional as F

        cfg = self.config
        src = check_image(source_rgb, "source image")
        tgt = check_image(target_rgb, "target image")
        pts = check_points(source_points, src, "source points")
        names = tuple(cfg.variants)
        if not names or any(n not in VARIANT_NAMES for n in names):
            raise ValueError(f"DiftConfig.variants must be a non-empty subset of {VARIANT_NAMES}")
        v_img = [transform_image(src, n) for n in names]
        v_pts = [transform_points(pts, src.shape, n) for n in names]

        ft = self.model.features(v_img + [tgt], cfg.prompt(category), cfg)  # [V+1, C, h, w] float32
        ht, wt = tgt.shape[:2]
        tft = F.interpolate(ft[-1:], size=(ht, wt), mode="bilinear", align_corners=False)[0]
        tft = F.normalize(tft.reshape(tft.shape[0], -1), dim=0)  # [C, Ht*Wt]
        n_pts = len(pts)
        best = torch.empty((len(names), n_pts))
        arg = torch.empty((len(names), n_pts), dtype=torch.long)
        sims_all = []
        for i, (im, p) in enumerate(zip(v_img, v_pts)):
            hv, wv = im.shape[:2]
            sft = F.interpolate(ft[i:i + 1], size=(hv, wv), mode="bilinear", align_corners=False)[0]
            xi = torch.from_numpy(np.clip(np.rint(p[:, 0]), 0, wv - 1).astype(np.int64)).to(sft.device)
            yi = torch.from_numpy(np.clip(np.rint(p[:, 1]), 0, hv - 1).astype(np.int64)).to(sft.device)
            vec = F.normalize(sft[:, yi, xi].T, dim=1)  # [N, C]
            sim = vec @ tft  # [N, Ht*Wt]
            m, a = sim.max(dim=1)
            best[i], arg[i] = m.cpu(), a.cpu()
            sims_all.append(sim if return_maps else None)
        scores = {n: float(best[i].mean()) for i, n in enumerate(names)}
        win = pick_variant(scores)
        vi = names.index(win)
        a = arg[vi].numpy()
        out = np.stack([a % wt, a // wt], axis=1).astype(np.float32)
        maps = sims_all[vi].reshape(n_pts, ht, wt).float().cpu().numpy() if return_maps else None
        return CorrespondenceResult(
            target_points=out, similarity=scores[win], maps=maps, variant=win, variant_scores=scores,
            point_similarities=best[vi].numpy().astype(np.float32), backend_id=self.id,
        )
