"""Dense semantic correspondence: map a memory crop's contact points onto a new
object (Robo-ABC Sec. 3.3).

``get_backend("default")`` is weight-free (DAISY on the crop and its silhouette,
CPU); ``get_backend("dift", model_path=DIR)`` uses Stable Diffusion 2.1 features
(DIFT, Tang et al. 2023). Both try the 8 rotation/flip variants of the source and
keep the one with the highest similarity.
"""

from __future__ import annotations

from .base import CorrespondenceResult, similarity_heatmap
from .dift_cache import SourceFeatureCache, open_feature_cache, warm_cache
from .variants import VARIANT_NAMES, make_variants

BACKENDS = ("default", "dift")


def get_backend(name: str = "default", **options):
    """A correspondence backend by name.

    ``default`` takes ``config=DefaultConfig(...)``; ``dift`` takes
    ``model_path`` (a saved ``stabilityai/stable-diffusion-2-1`` folder; else
    env ``ROBO_ABC_DIFT_PATH``; else the offline Hugging Face cache),
    ``device`` (``None``: CUDA if present, else CPU) and ``config=DiftConfig(...)``.
    """
    from abc_memory.errors import UserError

    key = (name or "default").strip().lower()
    if key == "default":
        from .default import DefaultBackend

        unknown = set(options) - {"config", "device", "model_path"}
        if unknown:
            raise UserError(f"correspondence backend 'default' takes no option(s) {sorted(unknown)}")
        if options.get("model_path"):
            raise UserError("correspondence backend 'default' is weight-free: it takes no model_path")
        return DefaultBackend(config=options.get("config"))
    if key == "dift":
        from .dift import DiftBackend

        unknown = set(options) - {"config", "device", "model_path", "dtype"}
        if unknown:
            raise UserError(f"correspondence backend 'dift' takes no option(s) {sorted(unknown)}")
        return DiftBackend(**options)
    raise UserError(f"unknown correspondence backend {name!r}; choose one of {', '.join(BACKENDS)}")


__all__ = [
    "BACKENDS",
    "VARIANT_NAMES",
    "CorrespondenceResult",
    "SourceFeatureCache",
    "get_backend",
    "make_variants",
    "open_feature_cache",
    "similarity_heatmap",
    "warm_cache",
]
