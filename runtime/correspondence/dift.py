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
gives identical features, and the same inputs give the same output. The noise
is drawn per ensemble member, not per image, so an image's features do not
depend on what else is in the batch.

Source and target apart: only the source's features *at its contact points*
take part in the match (per variant, ``[N, C]`` unit vectors), so
:meth:`DiftBackend.source_features` computes those alone and
:meth:`DiftBackend.map_many` maps k memories onto one target running the UNet
on the target once (``ensemble_size`` images), with the memories' source
vectors taken from a content-addressed cache (``runtime.correspondence.dift_cache``)
where it holds them. :meth:`DiftBackend.map_points` keeps the single-pair path
(source variants and target in one batch); the two agree to float rounding
(kernels may round differently at another batch size), see ``map_many``.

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
import threading
from dataclasses import dataclass, field, fields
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
class DiftCacheConfig:
    """Where a query keeps the DIFT features of memory records' contact points
    (``runtime.correspondence.dift_cache``). None of it changes an answer."""

    # Off: every query runs the UNet on all k memories' 8 variants again (k x 64 images more per query).
    enabled: bool = True
    # Relative: inside the store folder (beside memory/, never in it); absolute: anywhere, e.g. a writable
    # disk when the store is on read-only media. Several server processes may share it.
    folder: str = "cache/dift"
    # Records whose source vectors are also kept in the process (LRU); one record is 8 variants x 5
    # points x C float32 (about 200 KB at SD 2.1's C = 1280), so 256 records are about 50 MB.
    memory_items: int = 256

    def __post_init__(self):
        if not str(self.folder).strip():
            raise ValueError("DiftCacheConfig.folder must name a folder (set enabled = false to turn the cache off)")
        if self.memory_items < 0:
            raise ValueError(f"DiftCacheConfig.memory_items must be >= 0, got {self.memory_items}")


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
    # The source-feature cache of AffordanceQuery (engineering, not a feature parameter: not in the id).
    cache: DiftCacheConfig = field(default_factory=DiftCacheConfig)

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
        self._count_lock = threading.Lock()
        self._unet_lock = threading.Lock()
        self._fingerprint: str | None = None
        self.unet_calls = 0  # UNet forward passes made (the tests check the batching)
        self.unet_images = 0  # UNet batch rows whose features were computed (images x ensemble draws)

    def weights_fingerprint(self) -> str:
        """A hash of the weight files' bytes, sampled (size, and 64 KiB at 16 evenly spaced offsets
        of each file): ``id`` covers only names and sizes, so a fine-tune with the same shapes keeps
        the id; the feature cache's key takes this too so that it never serves another model's
        features. Computed once (about 1 MiB read per weight file)."""
        if self._fingerprint is None:
            h = hashlib.sha256()
            chunk, samples = 1 << 16, 16
            for sub in SUBFOLDERS:
                for f in sorted((self.path / sub).iterdir()):
                    if not f.is_file() or f.suffix == ".json":
                        continue
                    size = f.stat().st_size
                    h.update(f"{sub}/{f.name}:{size}".encode())
                    with open(f, "rb") as fh:
                        for j in range(samples):
                            fh.seek(max(0, (size - chunk) * j // (samples - 1)))
                            h.update(fh.read(chunk))
            self._fingerprint = h.hexdigest()[:16]
        return self._fingerprint

    def feature_channels(self, cfg: DiftConfig) -> int:
        """Channels of ``unet.up_blocks[cfg.up_ft_index]``'s output (diffusers' up-block ``i`` ends
        with ``reversed(block_out_channels)[i]`` channels)."""
        chans = list(reversed(self.unet.config.block_out_channels))
        if not 0 <= cfg.up_ft_index < len(chans):
            raise UserError(f"DiftConfig.up_ft_index={cfg.up_ft_index}: this UNet has {len(chans)} up-blocks")
        return int(chans[cfg.up_ft_index])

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

        # One pass at a time: the hook is the module's, so a pass in another thread (the query's
        # worker threads) would fire it and stop, or be read as, this one.
        with self._unet_lock:
            handle = blocks[cfg.up_ft_index].register_forward_hook(hook)
            try:
                with self._count_lock:
                    self.unet_calls += 1
                self.unet(latents, ts, encoder_hidden_states=emb)
            except _StopForward:
                pass
            finally:
                handle.remove()
        if "ft" not in box:
            raise RuntimeError("DIFT: the UNet forward pass never reached the feature up-block")
        with self._count_lock:
            self.unet_images += len(latents)
        return box["ft"]


#: DiftConfig fields that change how features are computed or kept, never their values.
_NOT_FEATURES = ("max_batch", "cache")


def _config_tag(cfg: DiftConfig) -> str:
    """``""`` for the paper's parameters, else ``":name=value,..."`` of those that
    differ (they change the features, so they belong in the id)."""
    d = DiftConfig()
    parts = []
    for f in fields(DiftConfig):
        v = getattr(cfg, f.name)
        if f.name in _NOT_FEATURES or v == getattr(d, f.name):
            continue
        parts.append(f"{f.name}={'+'.join(v) if isinstance(v, tuple) else v}")
    return ":" + ",".join(parts) if parts else ""


class DiftBackend:
    """Dense correspondence from DIFT features (see the module docstring).

    :meth:`map_points` maps one source onto one target (its 8 variants and the
    target in one UNet batch). :meth:`map_many` maps several memory records onto
    one target: the target's features once, each record's source vectors from a
    feature cache when it holds them (:meth:`source_features` otherwise); per
    record the same answer as :meth:`map_points` up to float rounding.
    """

    name = "dift"

    def __init__(self, model_path=None, device=None, config: DiftConfig | None = None, dtype=None):
        self.config = config or DiftConfig()
        self.model = DiftModel(resolve_model_path(model_path), device=device, dtype=dtype)
        self.id = self.model.id + _config_tag(self.config)

    # ------------------------------------------------------------------ the pieces
    def _variant_names(self) -> tuple[str, ...]:
        names = tuple(self.config.variants)
        if not names or any(n not in VARIANT_NAMES for n in names):
            raise ValueError(f"DiftConfig.variants must be a non-empty subset of {VARIANT_NAMES}")
        return names

    @staticmethod
    def _variants(src: np.ndarray, pts: np.ndarray, names) -> tuple[list[np.ndarray], list[np.ndarray]]:
        return [transform_image(src, n) for n in names], [transform_points(pts, src.shape, n) for n in names]

    @staticmethod
    def _point_vectors(ft, v_img, v_pts):
        """``[V, N, C]`` unit vectors: variant ``i``'s feature map ``ft[i]`` upsampled (bilinear) to
        the variant's size and read at its points rounded to pixels."""
        import torch
        import torch.nn.functional as F

        out = []
        for i, (im, p) in enumerate(zip(v_img, v_pts)):
            hv, wv = im.shape[:2]
            sft = F.interpolate(ft[i:i + 1], size=(hv, wv), mode="bilinear", align_corners=False)[0]
            xi = torch.from_numpy(np.clip(np.rint(p[:, 0]), 0, wv - 1).astype(np.int64)).to(sft.device)
            yi = torch.from_numpy(np.clip(np.rint(p[:, 1]), 0, hv - 1).astype(np.int64)).to(sft.device)
            out.append(F.normalize(sft[:, yi, xi].T, dim=1))  # [N, C]
        return torch.stack(out)

    @staticmethod
    def _target_matrix(ft, shape):
        """``[C, Ht*Wt]``: the target's feature map ``ft`` ([1, C, h, w]) upsampled to its size, unit columns."""
        import torch.nn.functional as F

        ht, wt = int(shape[0]), int(shape[1])
        tft = F.interpolate(ft, size=(ht, wt), mode="bilinear", align_corners=False)[0]
        return F.normalize(tft.reshape(tft.shape[0], -1), dim=0)

    def _match(self, svec, tft, shape, names, return_maps) -> CorrespondenceResult:
        """Cosine of every source vector ([V, N, C]) with every target pixel; the variant vote."""
        import torch

        ht, wt = int(shape[0]), int(shape[1])
        n_pts = int(svec.shape[1])
        best = torch.empty((len(names), n_pts))
        arg = torch.empty((len(names), n_pts), dtype=torch.long)
        sims_all = []
        for i in range(len(names)):
            sim = svec[i] @ tft  # [N, Ht*Wt]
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

    def _source_vectors(self, src: np.ndarray, pts: np.ndarray, prompt: str, names) -> np.ndarray:
        """float32 ``[V, N, C]`` source vectors of one checked record, its V variants alone in one
        ``features`` call: the same batch whoever asks (a query, cold or warm, or the warm-up), so the
        vectors are bit-identical wherever they are computed (float kernels may round differently for
        other batch sizes)."""
        v_img, v_pts = self._variants(src, pts, names)
        ft = self.model.features(v_img, prompt, self.config)  # [V, C, h, w]
        return self._point_vectors(ft, v_img, v_pts).cpu().numpy().astype(np.float32, copy=False)

    # ------------------------------------------------------------------ public
    def cache_key(self, prompt: str) -> dict:
        """What the source vectors of a record depend on besides the record (whose id hashes its crop
        and points): the model and the feature parameters (``id``), the weights' bytes, the dtype the
        model runs in, the variants in their order and the prompt."""
        return {"backend_id": self.id, "weights": self.model.weights_fingerprint(),
                "dtype": str(self.model.dtype).replace("torch.", ""), "variants": list(self._variant_names()),
                "prompt": prompt}

    def feature_channels(self) -> int:
        """C, the length of a feature vector."""
        return self.model.feature_channels(self.config)

    def source_features(self, source_rgb, source_points, category=None) -> np.ndarray:
        """float32 ``[V, N, C]``: per variant (``config.variants`` order), the unit feature vectors at
        the variant's contact points, those :meth:`map_many` compares with the target (what
        :meth:`map_points` computes too, there in one batch with the target)."""
        src = check_image(source_rgb, "source image")
        pts = check_points(source_points, src, "source points")
        return self._source_vectors(src, pts, self.config.prompt(category), self._variant_names())

    def map_points(self, source_rgb, source_points, target_rgb, category=None, return_maps=False):
        """Map ``source_points`` onto ``target_rgb``; ``category`` fills the prompt."""
        cfg = self.config
        src = check_image(source_rgb, "source image")
        tgt = check_image(target_rgb, "target image")
        pts = check_points(source_points, src, "source points")
        names = self._variant_names()
        v_img, v_pts = self._variants(src, pts, names)
        ft = self.model.features(v_img + [tgt], cfg.prompt(category), cfg)  # [V+1, C, h, w] float32
        svec = self._point_vectors(ft[:-1], v_img, v_pts)
        return self._match(svec, self._target_matrix(ft[-1:], tgt.shape), tgt.shape, names, return_maps)

    def map_many(self, sources, target_rgb, category=None, return_maps=False, cache=None) -> list[CorrespondenceResult]:
        """Map each ``(record_id, source_rgb, source_points)`` of ``sources`` onto ``target_rgb``.

        The target goes through the UNet once (``ensemble_size`` images). A source's vectors come
        from ``cache`` (``dift_cache.SourceFeatureCache``, or None) when it holds them for this
        record id and :meth:`cache_key`, else they are computed (``len(variants) x ensemble_size``
        images per record) and put there. A ``record_id`` of None is never cached. Results are in
        the order of ``sources``.

        Cache cold, warm or off, the answers are bit-identical: a record's vectors always come from
        the same batch (its variants alone) and the target's from its own. Against
        :meth:`map_points` (variants and target in one batch) they agree to float rounding (about
        1e-6 in a similarity on CPU): float kernels may round differently for another batch size,
        so where two target pixels tie to that precision the argmax may take the other one.
        """
        import torch

        cfg = self.config
        names = self._variant_names()
        tgt = check_image(target_rgb, "target image")
        items = []
        for j, (rid, rgb, pts) in enumerate(sources):
            src = check_image(rgb, f"source image {j}")
            items.append((None if rid is None else str(rid), src, check_points(pts, src, f"source points {j}")))
        if not items:
            return []
        prompt = cfg.prompt(category)
        tft = self._target_matrix(self.model.features([tgt], prompt, cfg), tgt.shape)
        channels = int(tft.shape[0])
        key = cache.key(self.cache_key(prompt)) if cache is not None else None
        vecs: list[np.ndarray | None] = [None] * len(items)
        if cache is not None:
            for j, (rid, _, pts) in enumerate(items):
                if rid is not None:
                    vecs[j] = cache.get(key, rid, (len(names), len(pts), channels))
        for j, (rid, src, pts) in enumerate(items):
            if vecs[j] is None:
                vecs[j] = self._source_vectors(src, pts, prompt, names)
                if cache is not None and rid is not None:
                    cache.put(key, rid, vecs[j])
        # (a copy: cached arrays are read-only)
        return [self._match(torch.from_numpy(np.array(v, dtype=np.float32)).to(tft.device), tft, tgt.shape, names,
                            return_maps) for v in vecs]
