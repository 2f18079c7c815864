"""DIFT query speed at SD 2.1's real shapes on a GPU: a k=5 affordance query
without the source-feature cache (one ``map_points`` per memory, the path before
``map_many``), with it cold and warm, and the warm-up of a whole store.

No weights are downloaded: a random-weight UNet, VAE and text encoder with
Stable Diffusion 2.1's configuration (UNet: block_out_channels 320/640/1280/1280,
attention_head_dim 5/10/20/20, cross_attention_dim 1024, linear projections,
sample_size 96; VAE: 4 latent channels, scaling factor 0.18215; text encoder:
OpenCLIP-H shaped, hidden 1024, 23 layers; DDIM scheduler) are saved in fp16 to
a temporary folder in the diffusers layout and loaded through the real
``DiftBackend`` path, fp16 on CUDA at 768 px. Random weights cost what real ones
cost (same shapes, same kernels), so the times stand for SD 2.1's; the answers
do not. The tokenizer is a 514-token byte-level stand-in (prompt tokenisation
is no part of the cost).

Prints one JSON document (and writes it to ``--out``): the device, load time,
UNet images / calls / seconds per query for each path (median of
``--repeats``), their ratios to the uncached path, whether cold and warm
answers are bit-identical and agree with the uncached path, peak GPU memory,
and the warm-up's cost per record.

    python benchmarks/gpu/dift_speed.py --out dift_speed.json            # GPU: ~3 min on an H100
    python benchmarks/gpu/dift_speed.py --smoke --out /tmp/smoke.json    # CPU, scaled-down widths, 64 px
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))  # run from a checkout: the project's packages without installing


def _bytes_to_unicode() -> list[str]:
    """CLIP's byte-level alphabet (GPT-2's table)."""
    bs = list(range(ord("!"), ord("~") + 1)) + list(range(ord("¡"), ord("¬") + 1)) + list(range(ord("®"), ord("ÿ") + 1))
    cs = bs[:]
    n = 0
    for b in range(256):
        if b not in bs:
            bs.append(b)
            cs.append(256 + n)
            n += 1
    return [chr(c) for c in cs]


def sd21_configs(smoke: bool) -> dict:
    """SD 2.1's configs (``stabilityai/stable-diffusion-2-1``); ``smoke``: the same block structure with
    narrow widths and 2 text layers, for a CPU run of the code path."""
    unet = dict(
        sample_size=96, in_channels=4, out_channels=4, layers_per_block=2, center_input_sample=False,
        flip_sin_to_cos=True, freq_shift=0, downsample_padding=1, mid_block_scale_factor=1, act_fn="silu",
        down_block_types=("CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "CrossAttnDownBlock2D", "DownBlock2D"),
        up_block_types=("UpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D", "CrossAttnUpBlock2D"),
        block_out_channels=(320, 640, 1280, 1280), attention_head_dim=(5, 10, 20, 20), cross_attention_dim=1024,
        use_linear_projection=True, norm_num_groups=32, norm_eps=1e-5,
    )
    vae = dict(
        in_channels=3, out_channels=3, latent_channels=4, block_out_channels=(128, 256, 512, 512),
        down_block_types=("DownEncoderBlock2D",) * 4, up_block_types=("UpDecoderBlock2D",) * 4,
        layers_per_block=2, norm_num_groups=32, act_fn="silu", sample_size=768, scaling_factor=0.18215,
    )
    text = dict(
        vocab_size=49408, hidden_size=1024, intermediate_size=4096, num_hidden_layers=23, num_attention_heads=16,
        max_position_embeddings=77, hidden_act="gelu", projection_dim=512, layer_norm_eps=1e-5,
        bos_token_id=512, eos_token_id=513, pad_token_id=513,  # the stand-in tokenizer's ids
    )
    if smoke:
        unet.update(block_out_channels=(32, 64, 64, 64), attention_head_dim=(1, 2, 2, 2), cross_attention_dim=64,
                    layers_per_block=1, norm_num_groups=16, sample_size=8)
        vae.update(block_out_channels=(16, 16, 16, 16), layers_per_block=1, norm_num_groups=8, sample_size=64)
        text.update(vocab_size=514, hidden_size=64, intermediate_size=128, num_hidden_layers=2, num_attention_heads=4,
                    projection_dim=64)
    sched = dict(num_train_timesteps=1000, beta_start=0.00085, beta_end=0.012, beta_schedule="scaled_linear",
                 clip_sample=False, set_alpha_to_one=False, steps_offset=1, prediction_type="v_prediction")
    return {"unet": unet, "vae": vae, "text": text, "scheduler": sched}


def build_model(root: Path, smoke: bool, device: str, seed: int = 0) -> tuple[Path, dict]:
    """Random-weight SD 2.1-shaped parts saved (fp16 unless ``smoke``) in the diffusers layout."""
    import torch
    from diffusers import AutoencoderKL, DDIMScheduler, UNet2DConditionModel
    from transformers import CLIPTextConfig, CLIPTextModel, CLIPTokenizer

    cfg = sd21_configs(smoke)
    torch.manual_seed(seed)
    model = root / ("sd21-shaped-smoke" if smoke else "sd21-shaped")
    save_dtype = torch.float32 if smoke else torch.float16
    t0 = time.perf_counter()
    init_device = device if device.startswith("cuda") else "cpu"  # random init on the GPU is quicker
    with torch.device(init_device):
        parts = {
            "unet": UNet2DConditionModel(**cfg["unet"]),
            "vae": AutoencoderKL(**cfg["vae"]),
            "text_encoder": CLIPTextModel(CLIPTextConfig(**cfg["text"])),
        }
    params = {}
    for name, m in parts.items():
        params[name] = sum(p.numel() for p in m.parameters())
        m.to(save_dtype).save_pretrained(model / name)
        del m
    parts.clear()
    if init_device.startswith("cuda"):
        torch.cuda.empty_cache()
    DDIMScheduler(**cfg["scheduler"]).save_pretrained(model / "scheduler")
    chars = _bytes_to_unicode()
    vocab = {c: i for i, c in enumerate(chars)}
    vocab.update({c + "</w>": 256 + i for i, c in enumerate(chars)})
    vocab["<|startoftext|>"], vocab["<|endoftext|>"] = 512, 513
    src = root / "_tok"
    src.mkdir(parents=True, exist_ok=True)
    (src / "vocab.json").write_text(json.dumps(vocab))
    (src / "merges.txt").write_text("#version: 0.2\n")
    CLIPTokenizer(vocab=str(src / "vocab.json"), merges=str(src / "merges.txt"),
                  model_max_length=77).save_pretrained(model / "tokenizer")
    return model, {"parameters": params, "build_and_save_s": round(time.perf_counter() - t0, 2),
                   "saved_dtype": str(save_dtype).replace("torch.", "")}


def build_store(root: Path, n: int, seed: int, crop_px: tuple[int, int]):
    """``n`` memory records of one category ('mug'): random smooth crops of ``crop_px`` side, 5 contact points."""
    import cv2

    from abc_memory.encoders import get_encoder
    from abc_memory.store import MemoryStore
    from abc_memory.store.schema import make_record

    rng = np.random.default_rng(seed)
    enc = get_encoder("default")
    store = MemoryStore.create(root, encoder_id=enc.id, embedding_dim=enc.dim)
    recs = []
    for i in range(n):
        h, w = (int(rng.integers(*crop_px)) for _ in range(2))
        crop = cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (0, 0), 3)
        c = np.array([rng.uniform(8, w - 9), rng.uniform(8, h - 9)])
        pts = (c + rng.uniform(-4, 4, (5, 2))).clip(0, [w - 1, h - 1]).astype(np.float32)
        ok, png = cv2.imencode(".png", cv2.cvtColor(crop, cv2.COLOR_RGB2BGR))
        recs.append(make_record(
            category="mug", crop=png.tobytes(), crop_format="png", crop_size=(w, h), crop_box=[0, 0, w, h],
            contact_points=pts.tolist(), source_uri=f"synthetic://speed/{i}", source_hash=f"speed-{i}",
            frame_contact=1, frame_clear=2, hand_side="right", contact_state="portable_object", blur_score=100.0,
            homography_inliers=40, reprojection_error=0.5, detector="synthetic", embedding=enc.encode([crop])[0],
            encoder_id=enc.id, config_hash="dift-speed"))
    store.append(recs)
    return MemoryStore.open(root, readonly=True)


class MapPointsOnly:
    """The backend as the query used it before map_many: one map_points per memory."""

    def __init__(self, backend):
        self.inner, self.id, self.config = backend, backend.id, backend.config

    def map_points(self, *a, **k):
        return self.inner.map_points(*a, **k)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", required=True, metavar="FILE", help="write the JSON result here")
    ap.add_argument("--smoke", action="store_true",
                    help="CPU, fp32, narrow widths, 64 px, 1 repeat: checks the code path, times nothing real")
    ap.add_argument("--img", type=int, default=None, help="DiftConfig.img_size (default 768; --smoke: 64)")
    ap.add_argument("--k", type=int, default=5, help="memories per query (default 5, the paper's)")
    ap.add_argument("--records", type=int, default=None, help="records in the store (default 12; --smoke: 6)")
    ap.add_argument("--repeats", type=int, default=None, help="timed queries per path (default 3; --smoke: 1)")
    ap.add_argument("--device", default=None, help="torch device (default cuda; --smoke: cpu)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the weights, crops and scene (default 0)")
    args = ap.parse_args(argv)
    img = args.img or (64 if args.smoke else 768)
    records = args.records or (6 if args.smoke else 12)
    repeats = args.repeats or (1 if args.smoke else 3)
    device = args.device or ("cpu" if args.smoke else "cuda")
    if records < args.k:
        ap.error("--records must be at least --k")

    import torch

    if device.startswith("cuda") and not torch.cuda.is_available():
        print("dift_speed: no CUDA device here (use --smoke to check the code path on CPU)", file=sys.stderr)
        return 2
    import diffusers

    from runtime.correspondence import get_backend
    from runtime.correspondence.dift import DiftConfig
    from runtime.correspondence.dift_cache import SourceFeatureCache, warm_cache
    from runtime.query import AffordanceQuery, QueryConfig

    cuda = device.startswith("cuda")

    def sync():
        if cuda:
            torch.cuda.synchronize()

    out: dict = {
        "benchmark": "dift_speed", "seed": args.seed, "smoke": args.smoke, "device": device,
        "device_name": torch.cuda.get_device_name(0) if cuda else platform.processor() or platform.machine(),
        "torch": torch.__version__, "diffusers": diffusers.__version__, "img_size": img, "k": args.k,
        "records": records, "repeats": repeats,
    }
    try:
        from benchmarks.support.common import commit

        out["commit"] = commit()
    except Exception:  # noqa: BLE001 - provenance is best effort on a bare machine
        out["commit"] = "unknown"
    with tempfile.TemporaryDirectory(prefix="dift-speed-") as tmp:
        tmp = Path(tmp)
        model, built = build_model(tmp, args.smoke, device, args.seed)
        out["model"] = built
        t0 = time.perf_counter()
        backend = get_backend("dift", model_path=model, config=DiftConfig(img_size=img), device=device,
                              dtype=None if not args.smoke else "float32")
        sync()
        out["load_s"] = round(time.perf_counter() - t0, 2)
        out["backend_id"], out["dtype"] = backend.id, str(backend.model.dtype).replace("torch.", "")
        crop_px = (24, 48) if args.smoke else (160, 280)
        store = build_store(tmp / "store", records, args.seed, crop_px)
        rng = np.random.default_rng(args.seed + 1)
        import cv2

        side = 64 if args.smoke else 640
        scene = cv2.GaussianBlur((rng.random((side * 3 // 4, side, 3)) * 255).astype(np.uint8), (0, 0), 3)
        box = (side * 0.3, side * 0.2, side * 0.7, side * 0.6)
        qc = QueryConfig(top_k=args.k, workers=1)
        m = backend.model

        def timed(q):
            sync()
            i0, c0, t = m.unet_images, m.unet_calls, time.perf_counter()
            ans = q.query(scene, box=box, category="mug")
            sync()
            return ans, m.unet_images - i0, m.unet_calls - c0, time.perf_counter() - t

        # first pass: kernel selection, allocator growth; not counted in any path
        _, _, _, first = timed(AffordanceQuery(store, backend=backend, config=QueryConfig(top_k=1),
                                               feature_cache=None))
        out["first_query_k1_s"] = round(first, 3)
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        paths: dict = {p: {"s": [], "unet_images": set(), "unet_calls": set()} for p in ("uncached", "cold", "warm")}
        answers: dict = {}
        old_q = AffordanceQuery(store, backend=MapPointsOnly(backend), config=qc, feature_cache=None)
        for r in range(repeats):
            q = AffordanceQuery(store, backend=backend, config=qc,
                                feature_cache=SourceFeatureCache(tmp / "cache" / f"run{r}"))  # empty: cold
            for path, qq in (("uncached", old_q), ("cold", q), ("warm", q)):
                ans, n_img, n_call, dt = timed(qq)
                paths[path]["s"].append(dt)
                paths[path]["unet_images"].add(n_img)
                paths[path]["unet_calls"].add(n_call)
                answers.setdefault(path, ans)
        res = {}
        for path, v in paths.items():
            res[path] = {"median_s": round(statistics.median(v["s"]), 4), "all_s": [round(x, 4) for x in v["s"]],
                         "unet_images": sorted(v["unet_images"]), "unet_calls": sorted(v["unet_calls"])}
        base = res["uncached"]["median_s"]
        for path in ("cold", "warm"):
            res[path]["ratio_vs_uncached"] = round(res[path]["median_s"] / base, 4)
        out["paths"] = res
        a, c, w = answers["uncached"], answers["cold"], answers["warm"]
        out["answers"] = {
            "cold_equals_warm_bitwise": c.point == w.point and all(
                x.correspondence_similarity == y.correspondence_similarity and np.array_equal(x.mapped_points,
                                                                                             y.mapped_points)
                for x, y in zip(c.memories, w.memories)),
            "chosen_same_as_uncached": a.chosen == c.chosen,
            "point_same_as_uncached": a.point == c.point,
            "point_distance_px": float(np.hypot(a.point[0] - c.point[0], a.point[1] - c.point[1])),
            "max_abs_similarity_diff": float(max(abs(x.correspondence_similarity - y.correspondence_similarity)
                                                 for x, y in zip(a.memories, c.memories))),
            "variants_same": all(x.variant == y.variant for x, y in zip(a.memories, c.memories)),
        }
        if cuda:
            out["peak_gpu_memory_gib"] = round(torch.cuda.max_memory_allocated() / 2**30, 2)
        sync()
        t0 = time.perf_counter()
        wcache = SourceFeatureCache(tmp / "cache" / "warm-up")
        w = warm_cache(store, backend, cache=wcache)
        sync()
        dt = time.perf_counter() - t0
        out["warm_up"] = {"records": w["records"], "computed": w["computed"], "unet_images": w["unet_images"],
                          "s": round(dt, 3), "s_per_record": round(dt / max(1, w["computed"]), 4),
                          "bytes_per_record": int(np.mean([f.stat().st_size for f in wcache.folder.rglob("*.npy")]))}
    text = json.dumps(out, indent=1, default=str)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
