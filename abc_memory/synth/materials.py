"""Colours of things by material (wood, cork, cardboard, bread, ceramic, steel, plastic, fabric, ...).

Every object part, table and sleeve takes its colour from a material's palette here, never from a
detector's skin rule. Whether a colour is *skin-like* is judged by the generator's own skin model
(:mod:`abc_memory.synth.skin_optics`): a colour is skin-like when some shading of it (``shades``) lies
within ``near_skin_delta_e`` (CIE76 ΔE*ab, D65) of some shading of a tone of the model's whole gamut.

A :class:`Painter` paints one object: each colour *slot* of a builder (``"held"`` for the part people
hold, ``"blade"``, ``"support"``, ...) draws a material from the slot's list and a colour from its
palette. Slots the scene wants skin-like (``skin_slots``) get a colour near the clip's own skin tone
(within ``skin_like_delta_e`` at some shading), from a material that can be that colour (wood, cork,
cardboard, bread, beige plastic, a cream or terracotta glaze, a tan fabric); every other slot gets a
colour that is not skin-like. Palettes are approximate sRGB colours of the materials as they look
under daylight; draws are jittered in CIELAB.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from abc_memory.synth import skin_optics as SO


@dataclass(frozen=True)
class Material:
    """A palette: ``anchors`` (sRGB, 0..1) jittered in CIELAB by ``jitter_lab`` (std. dev. of L*, a*, b*), or
    random hues in HSV (``hsv_sat``, ``hsv_val``) when there are no anchors; ``neutral``: greys (``hsv_val``)."""

    anchors: tuple[tuple[float, float, float], ...] = ()
    jitter_lab: tuple[float, float, float] = (4.0, 2.0, 2.5)
    hsv_sat: tuple[float, float] = (0.35, 0.95)
    hsv_val: tuple[float, float] = (0.25, 0.95)
    neutral: bool = False
    # the palette holds colours near skin (it can paint a skin-like part)
    skin_capable: bool = False


MATERIALS: dict[str, Material] = {
    # finished woods, light to dark: birch, maple, oak, teak, cherry, walnut, wenge
    "wood": Material(((0.80, 0.66, 0.48), (0.84, 0.70, 0.52), (0.70, 0.53, 0.34), (0.60, 0.42, 0.26),
                      (0.58, 0.33, 0.22), (0.37, 0.25, 0.17), (0.22, 0.16, 0.12)), (4.0, 2.0, 3.0),
                     skin_capable=True),
    "cork": Material(((0.72, 0.56, 0.40), (0.62, 0.46, 0.31), (0.78, 0.63, 0.47)), (4.0, 2.0, 3.0),
                     skin_capable=True),
    # kraft board, light kraft, dark kraft
    "cardboard": Material(((0.69, 0.55, 0.39), (0.76, 0.64, 0.48), (0.58, 0.45, 0.31)), (3.0, 1.5, 2.5),
                          skin_capable=True),
    # crust, golden crust, crumb, dark crust
    "bread": Material(((0.72, 0.47, 0.24), (0.82, 0.62, 0.38), (0.93, 0.86, 0.70), (0.55, 0.33, 0.17)),
                      (4.0, 2.5, 3.0), skin_capable=True),
    "beige_plastic": Material(((0.86, 0.78, 0.66), (0.80, 0.70, 0.58), (0.92, 0.85, 0.76), (0.76, 0.62, 0.50)),
                              (3.0, 1.5, 2.0), skin_capable=True),
    # white, cream, bisque, terracotta, blue, celadon, green, mustard, black, red, grey glazes
    "ceramic": Material(((0.93, 0.93, 0.91), (0.92, 0.88, 0.78), (0.85, 0.72, 0.60), (0.72, 0.38, 0.25),
                         (0.20, 0.35, 0.65), (0.55, 0.70, 0.60), (0.30, 0.55, 0.40), (0.85, 0.70, 0.25),
                         (0.12, 0.12, 0.13), (0.70, 0.15, 0.15), (0.55, 0.56, 0.58)), (3.0, 3.0, 3.0),
                        skin_capable=True),
    # clear, green, amber, blue glass
    "glass": Material(((0.75, 0.85, 0.90), (0.35, 0.55, 0.35), (0.55, 0.35, 0.15), (0.35, 0.50, 0.70)),
                      (3.0, 2.0, 2.0)),
    # denim, navy, black, charcoal, grey, red, green, olive, white, beige, camel, pink, burgundy, mustard
    "fabric": Material(((0.25, 0.32, 0.48), (0.12, 0.15, 0.30), (0.08, 0.08, 0.09), (0.25, 0.25, 0.27),
                        (0.50, 0.50, 0.52), (0.62, 0.12, 0.15), (0.20, 0.40, 0.25), (0.40, 0.40, 0.22),
                        (0.88, 0.88, 0.86), (0.76, 0.68, 0.55), (0.70, 0.52, 0.35), (0.90, 0.65, 0.68),
                        (0.45, 0.12, 0.18), (0.78, 0.62, 0.20)), (4.0, 3.0, 3.0), skin_capable=True),
    # any hue: moulded plastic, printed paper, paint
    "plastic": Material(hsv_sat=(0.35, 0.95), hsv_val=(0.25, 0.95)),
    "paper": Material(hsv_sat=(0.2, 0.9), hsv_val=(0.3, 0.95)),
    "paint": Material(hsv_sat=(0.15, 0.6), hsv_val=(0.3, 0.9)),
    "rubber": Material(hsv_sat=(0.0, 0.4), hsv_val=(0.08, 0.35)),
    "steel": Material(neutral=True, hsv_val=(0.55, 0.9)),
    # white enamel / glaze inside bowls
    "enamel": Material(neutral=True, hsv_val=(0.8, 0.95)),
}
# what a skin-like part of a slot made of one of these is painted with instead (plastic parts come in beige)
SKIN_SUBSTITUTE = {"plastic": "beige_plastic", "paper": "cardboard", "paint": "wood", "rubber": "beige_plastic"}


@dataclass(frozen=True)
class MaterialConfig:
    """How colours are drawn and judged against the generator's skin model."""

    # a colour whose shading comes within this CIE76 ΔE*ab of a shaded tone of the skin gamut is skin-like
    # (about the spread of one skin type's colours; two colours this far apart are told apart at a glance)
    near_skin_delta_e: float = 10.0
    # shading factors (linear light) under which skin-likeness is judged: half shadow to highlight (in
    # deeper shadow CIELAB takes any light colour's chroma down to a grey's, and greys are not skin)
    shades: tuple[float, ...] = (0.45, 0.65, 0.85, 1.0, 1.2)
    # a skin-like part lies within this ΔE*ab of the clip's own skin tone at some shading of
    # ``skin_like_shades`` (both lit alike: a table or a handle next to the hand, not the hand in shadow)
    skin_like_delta_e: float = 10.0
    skin_like_shades: tuple[float, ...] = (0.7, 0.85, 1.0, 1.15)
    # draws from a palette before falling back (a non-skin-like colour from another material; a skin-like
    # colour pulled towards the skin tone)
    max_draws: int = 40
    # a lightness shift per shade of a skin-like table's wood grain (ΔL*, so texture features stay strong)
    grain_delta_l: tuple[float, float] = (-30.0, 18.0)


def _to_rgba(rgb) -> tuple[float, float, float, float]:
    c = np.clip(np.asarray(rgb, float), 0.0, 1.0)
    return (round(float(c[0]), 4), round(float(c[1]), 4), round(float(c[2]), 4), 1.0)


def draw(material: str, rng: np.random.Generator, sat=None, val=None) -> tuple[float, float, float]:
    """One colour (sRGB, 0..1) of ``material``; ``sat`` / ``val`` narrow an HSV palette."""
    m = MATERIALS[material]
    if m.anchors:
        a = np.asarray(m.anchors[int(rng.integers(len(m.anchors)))], float)
        lab = SO.linear_rgb_to_lab(SO.decode_srgb(a)) + rng.normal(0.0, 1.0, 3) * np.asarray(m.jitter_lab)
        return tuple(float(v) for v in SO.encode_srgb(SO.lab_to_linear_rgb(lab)))
    v = float(rng.uniform(*(val or m.hsv_val)))
    if m.neutral:
        return (v, v, min(1.0, v * 1.04))
    h = float(rng.uniform(0.0, 1.0))
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, float(rng.uniform(*(sat or m.hsv_sat))), v))


@lru_cache(maxsize=8)
def _gamut_lab(shades: tuple[float, ...], skin: SO.SkinOpticsConfig = SO.SkinOpticsConfig()) -> np.ndarray:
    g = SO.skin_gamut(skin)
    return SO.linear_rgb_to_lab(np.concatenate([np.clip(g * k, 0, 1) for k in shades]))


def _shaded_lab(rgb, shades) -> np.ndarray:
    lin = SO.decode_srgb(np.asarray(rgb, float)[:3])
    return SO.linear_rgb_to_lab(np.stack([np.clip(lin * k, 0, 1) for k in shades]))


def skin_distance(rgb, config: MaterialConfig = MaterialConfig(),
                  skin: SO.SkinOpticsConfig = SO.SkinOpticsConfig()) -> float:
    """Least CIE76 ΔE*ab between shadings of ``rgb`` (sRGB) and shadings of the skin model's gamut."""
    a = _shaded_lab(rgb, config.shades)
    b = _gamut_lab(tuple(config.shades), skin)
    return float(np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min())


def tone_distance(rgb, tone_linear, config: MaterialConfig = MaterialConfig()) -> float:
    """Least ΔE*ab between ``rgb`` (sRGB) and one skin tone (linear sRGB, D65) under shadings of
    ``skin_like_shades``, each shading the colour or the tone."""
    shades = config.skin_like_shades
    a = _shaded_lab(rgb, shades)
    t = np.asarray(tone_linear, float)
    b = SO.linear_rgb_to_lab(np.stack([np.clip(t * k, 0, 1) for k in shades]))
    return float(np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)).min())


def is_skin_like(rgb, config: MaterialConfig = MaterialConfig()) -> bool:
    """Whether the generator's skin model calls ``rgb`` (sRGB) skin-like (see the module docstring)."""
    return skin_distance(rgb, config) < config.near_skin_delta_e


def away_from_skin(materials, rng, config: MaterialConfig = MaterialConfig(), sat=None, val=None):
    """``(material, rgb)``: a colour of one of ``materials`` that is not skin-like (tries each in turn)."""
    order = [materials[int(rng.integers(len(materials)))]] + list(materials)
    per = max(1, config.max_draws // 2)
    for m in dict.fromkeys(order):
        for _ in range(per):
            rgb = draw(m, rng, sat, val)
            if not is_skin_like(rgb, config):
                return m, rgb
    for _ in range(config.max_draws):  # every listed material is skin-like here: a moulded plastic
        rgb = draw("plastic", rng)
        if not is_skin_like(rgb, config):
            return "plastic", rgb
    return "plastic", (0.2, 0.3, 0.8)


def near_tone(materials, tone_linear, rng, config: MaterialConfig = MaterialConfig()):
    """``(material, rgb)``: a colour of a skin-capable material among (or substituting for) ``materials``
    within ``skin_like_delta_e`` of the skin tone (at some shading)."""
    cands = [m if MATERIALS[m].skin_capable else SKIN_SUBSTITUTE.get(m) for m in materials]
    cands = [m for m in dict.fromkeys(cands) if m is not None] or ["beige_plastic"]
    best = None
    for _ in range(config.max_draws):
        m = cands[int(rng.integers(len(cands)))]
        rgb = draw(m, rng)
        d = tone_distance(rgb, tone_linear, config)
        if d < config.skin_like_delta_e:
            return m, rgb
        if best is None or d < best[0]:
            best = (d, m, rgb)
    # none came near enough: pull the nearest draw towards the skin tone (at the shading it matched best)
    _, m, rgb = best
    lin = SO.decode_srgb(np.asarray(rgb, float))
    t = np.asarray(tone_linear, float)
    k = max(config.skin_like_shades, key=lambda s: -np.linalg.norm(SO.linear_rgb_to_lab(np.clip(t * s, 0, 1))
                                                          - SO.linear_rgb_to_lab(lin)))
    target = np.clip(t * k, 0, 1)
    for w in np.linspace(0.9, 0.0, 10):
        out = tuple(float(v) for v in SO.encode_srgb(w * lin + (1 - w) * target))
        if tone_distance(out, t, config) < config.skin_like_delta_e:
            return m, out
    return m, tuple(float(v) for v in SO.encode_srgb(target))


@dataclass
class Painter:
    """Paints one object (see the module docstring). ``skin_slots``: slot names (or prefixes ending in
    ``*``; ``"*"`` for all) to paint skin-like, near ``tone`` (linear sRGB of the clip's skin, D65)."""

    rng: np.random.Generator
    skin_slots: tuple[str, ...] = ()
    tone: tuple[float, float, float] | None = None
    config: MaterialConfig = field(default_factory=MaterialConfig)
    used: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict)

    def wants_skin(self, slot: str) -> bool:
        if self.tone is None:
            return False
        return any(s == "*" or s == slot or (s.endswith("*") and slot.startswith(s[:-1])) for s in self.skin_slots)

    def __call__(self, slot: str, materials, sat=None, val=None) -> tuple[float, float, float, float]:
        if slot in self._cache:
            return self._cache[slot]
        materials = tuple(materials)
        skin = self.wants_skin(slot) and any(
            MATERIALS[m].skin_capable or m in SKIN_SUBSTITUTE for m in materials)
        if skin:
            m, rgb = near_tone(materials, self.tone, self.rng, self.config)
            d = tone_distance(rgb, self.tone, self.config)
        else:
            m, rgb = away_from_skin(materials, self.rng, self.config, sat, val)
            d = skin_distance(rgb, self.config)
        col = _to_rgba(rgb)
        self._cache[slot] = col
        self.used[slot] = {"material": m, "skin_like": bool(skin), "delta_e": round(d, 2)}
        return col


def table_palette(rng: np.random.Generator, n: int, tone=None, material: str = "wood",
                  config: MaterialConfig = MaterialConfig(), base_hue: float | None = None):
    """``(palette of n uint8 RGB colours for the texture's shapes, 2 base colours, description)``.

    ``tone`` None: busy prints in low-saturation colours that are not skin-like. ``tone`` given: a
    ``material`` surface (wood, cork, cardboard) near that skin tone, its grain in lighter and darker
    shades of the same colour (most of it skin-like too; the shading keeps texture features strong).
    """
    if tone is None:
        hue = float(rng.uniform(0, 1)) if base_hue is None else base_hue
        pal, base = [], []
        for want, spread, sat in ((n, 0.25, (0.1, 0.55)), (2, 0.05, (0.05, 0.3))):
            out, tries = [], 0
            while len(out) < want:
                tries += 1
                if tries % 50 == 0:  # this hue has too little room away from skin: move on
                    hue = (hue + 0.17) % 1.0
                h = (hue + rng.normal(0, spread)) % 1.0
                rgb = colorsys.hsv_to_rgb(h, float(rng.uniform(*sat)), float(rng.uniform(0.15, 0.95)))
                if not is_skin_like(rgb, config):
                    out.append(tuple(int(255 * c) for c in rgb))
            (pal if want == n else base).extend(out)
        return pal, base, {"material": "print", "skin_like": False}
    m, rgb = near_tone((material,), tone, rng, config)
    lab0 = SO.linear_rgb_to_lab(SO.decode_srgb(np.asarray(rgb)))
    base = [tuple(int(255 * c) for c in rgb)]
    lab1 = lab0 + np.array([rng.uniform(-6, 6), rng.normal(0, 1.5), rng.normal(0, 2)])
    base.append(tuple(int(255 * c) for c in SO.encode_srgb(SO.lab_to_linear_rgb(lab1))))
    pal = []
    for _ in range(n):
        lab = lab0 + np.array([rng.uniform(*config.grain_delta_l), rng.normal(0, 2.0), rng.normal(0, 3.0)])
        pal.append(tuple(int(255 * c) for c in SO.encode_srgb(SO.lab_to_linear_rgb(lab))))
    return pal, base, {"material": m, "skin_like": True, "srgb": [round(c, 4) for c in rgb],
                       "delta_e": round(tone_distance(rgb, tone, config), 2)}
