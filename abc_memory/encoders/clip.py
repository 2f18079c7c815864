"""CLIP ViT-B/32 image embeddings (the paper's retrieval encoder), loaded offline through ``transformers``.

The vision tower with its projection (``CLIPVisionModelWithProjection``) and CLIP's
own preprocessing (``CLIPImageProcessor``: shortest side to 224 bicubic, centre
crop, CLIP mean/std) are read from a local folder or from an offline Hugging Face
cache; nothing is ever downloaded (``local_files_only=True``, ``HF_HUB_OFFLINE=1``).
Runs under ``torch.inference_mode`` on CUDA when present.

The id names the architecture and the exact weights: ``clip-vit-b32:<sha>`` where
``sha`` is the sha256 (first 16 hex) of ``config.json`` plus the weight files;
another architecture (tests' tiny models) is named by its sizes instead of ``b32``.
"""

from __future__ import annotations

import hashlib
import os
from functools import lru_cache
from pathlib import Path

import numpy as np

from abc_memory.encoders.base import Encoder
from abc_memory.errors import UserError

DEFAULT_MODEL = "openai/clip-vit-base-patch32"
WEIGHT_FILES = ("model.safetensors", "pytorch_model.bin")

HOW_TO = (
    "put the CLIP ViT-B/32 weights in a folder and pass it (--encoder-path / path=): on a machine with "
    'internet run `python -c "from transformers import CLIPVisionModelWithProjection as M, CLIPImageProcessor '
    f"as P; M.from_pretrained('{DEFAULT_MODEL}').save_pretrained('clip-vit-b32'); "
    f"P.from_pretrained('{DEFAULT_MODEL}').save_pretrained('clip-vit-b32')\"` and copy the folder here "
    "(or use `--encoder default`, which needs no weights)"
)


def _weight_files(folder: Path) -> list[Path]:
    files = [folder / n for n in WEIGHT_FILES if (folder / n).is_file()]
    files += sorted(folder.glob("model-*-of-*.safetensors")) + sorted(folder.glob("pytorch_model-*-of-*.bin"))
    return files


@lru_cache(maxsize=8)
def _hash_files(files: tuple[tuple[str, int, int], ...]) -> str:
    """sha256 of the files' bytes; keyed by (path, size, mtime) so a second load does not re-read GBs."""
    h = hashlib.sha256()
    for name, _, _ in files:
        h.update(Path(name).name.encode() + b"\0")
        with open(name, "rb") as f:
            while chunk := f.read(1 << 22):
                h.update(chunk)
    return h.hexdigest()[:16]


def weights_digest(folder: Path) -> str:
    files = [folder / "config.json", *_weight_files(folder)]
    return _hash_files(tuple((str(p), p.stat().st_size, int(p.stat().st_mtime_ns)) for p in files))


def architecture_name(cfg) -> str:
    b32 = (cfg.hidden_size, cfg.num_hidden_layers, cfg.patch_size, cfg.image_size, cfg.projection_dim)
    if b32 == (768, 12, 32, 224, 512):
        return "clip-vit-b32"
    return (
        f"clip-vit-h{cfg.hidden_size}-l{cfg.num_hidden_layers}-p{cfg.patch_size}"
        f"-i{cfg.image_size}-d{cfg.projection_dim}"
    )


def resolve_folder(path: str | Path | None, model: str = DEFAULT_MODEL) -> Path:
    """The local folder holding the model: ``path`` itself, or the offline HF cache snapshot of ``model``."""
    if path is not None:
        folder = Path(path).expanduser()
        if not folder.is_dir():
            raise UserError(f"CLIP weights folder {folder} does not exist: {HOW_TO}")
    else:
        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        try:
            from huggingface_hub import snapshot_download

            folder = Path(snapshot_download(model, local_files_only=True))
        except Exception as exc:  # noqa: BLE001 - any cache miss means the same thing to the user
            raise UserError(f"CLIP model {model} is not in the offline Hugging Face cache: {HOW_TO}") from exc
    if not (folder / "config.json").is_file() or not _weight_files(folder):
        raise UserError(f"{folder} has no config.json and weight file ({', '.join(WEIGHT_FILES)}): {HOW_TO}")
    if not (folder / "preprocessor_config.json").is_file():
        raise UserError(f"{folder} has no preprocessor_config.json (CLIP's preprocessing): {HOW_TO}")
    return folder


class ClipEncoder(Encoder):
    def __init__(self, path: str | Path | None = None, device: str | None = None, batch_size: int = 32):
        import torch
        import transformers

        os.environ.setdefault("HF_HUB_OFFLINE", "1")
        folder = resolve_folder(path)
        processor_cls = (
            getattr(transformers, "CLIPImageProcessorPil", None) or transformers.CLIPImageProcessor
        )
        try:
            self.model = transformers.CLIPVisionModelWithProjection.from_pretrained(
                str(folder), local_files_only=True
            ).eval()
            self.processor = processor_cls.from_pretrained(str(folder), local_files_only=True)
        except (OSError, ValueError) as exc:
            raise UserError(f"cannot load CLIP from {folder}: {exc}. {HOW_TO}") from exc
        self.device = torch.device(device or ("cuda" if torch.cuda.is_available() else "cpu"))
        self.model.to(self.device)
        self.folder = folder
        self.batch_size = int(batch_size)
        self.dim = int(self.model.config.projection_dim)
        self.id = f"{architecture_name(self.model.config)}:{weights_digest(folder)}"

    def _encode_batch(self, images: list[np.ndarray]) -> np.ndarray:
        import torch

        inputs = self.processor(images=list(images), return_tensors="pt")
        pixels = inputs["pixel_values"].to(self.device, dtype=next(self.model.parameters()).dtype)
        with torch.inference_mode():
            emb = self.model(pixel_values=pixels).image_embeds
        emb = torch.nn.functional.normalize(emb.float(), dim=-1)
        return emb.cpu().numpy()
