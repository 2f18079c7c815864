"""The generator's skin and scene model is its own: no detector rule in it, tones from light to dark skin
(some outside the detectors' box), a set share of skin-like clips recorded in the ground truth."""

import ast
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

import abc_memory.synth as synth
from abc_memory.synth import materials as MT
from abc_memory.synth import objects as O
from abc_memory.synth import skin_optics as SO
from abc_memory.synth.clips import ClipConfig, clip_seed, plan_clip
from abc_memory.synth.look import NO_SKIN_LIKE_OBJECT, SKIN_LIKE_PARTS, LookConfig, sample_look

SYNTH_FILES = sorted(Path(synth.__file__).parent.glob("*.py"))
# what the detectors' skin step is made of: importing any of it into the generator would share its rule
DETECTOR_SKIN_NAMES = {"ycrcb_rule", "rule_mask", "skin_mask", "SkinModel", "SkinConfig", "contact_points",
                       "BuiltinDetector", "BuiltinDetectorConfig", "smooth_mask"}
# the ITU-R BT.601 Cr / Cb weights a YCrCb box needs (the old generator computed YCrCb to stay outside it)
YCRCB_WEIGHTS = {0.713, 0.564}


def _detector_bounds() -> set[tuple[float, float]]:
    """The Cr / Cb bounds of the contact skin step and of the built-in detector (read here, in the test)."""
    from abc_memory.contact.config import SkinConfig
    from abc_memory.detections.builtin_config import BuiltinDetectorConfig

    s, b = SkinConfig(), BuiltinDetectorConfig()
    return {tuple(float(v) for v in t) for t in (s.cr_range, s.cb_range, b.skin_cr, b.skin_cb)}


def _numbers(node) -> list[float] | None:
    """The numbers of a tuple / list literal of numbers (negatives included), else None."""
    out = []
    for e in node.elts:
        if isinstance(e, ast.UnaryOp) and isinstance(e.op, ast.USub) and isinstance(e.operand, ast.Constant):
            e = ast.Constant(-e.operand.value)
        if not isinstance(e, ast.Constant) or isinstance(e.value, bool) or not isinstance(e.value, (int, float)):
            return None
        out.append(float(e.value))
    return out


@pytest.mark.parametrize("path", SYNTH_FILES, ids=lambda p: p.name)
def test_generator_neither_imports_nor_copies_the_detector_rule(path):
    tree = ast.parse(path.read_text(), filename=str(path))
    bounds = _detector_bounds()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            mod = node.module or ""
            assert not mod.startswith("abc_memory.contact"), f"{path.name}:{node.lineno} imports {mod}"
            assert not mod.startswith("abc_memory.detections.builtin"), f"{path.name}:{node.lineno} imports {mod}"
            names = {a.name for a in node.names}
            assert not names & DETECTOR_SKIN_NAMES, f"{path.name}:{node.lineno} imports {names & DETECTOR_SKIN_NAMES}"
        elif isinstance(node, ast.Import):
            for a in node.names:
                assert not a.name.startswith(("abc_memory.contact", "abc_memory.detections.builtin")), a.name
        elif isinstance(node, ast.Attribute):
            assert node.attr not in DETECTOR_SKIN_NAMES, f"{path.name}:{node.lineno} uses .{node.attr}"
        elif isinstance(node, (ast.Tuple, ast.List)):
            nums = _numbers(node)
            if nums is not None and len(nums) == 2:
                assert tuple(nums) not in bounds, f"{path.name}:{node.lineno} holds the detector's bounds {nums}"
        elif isinstance(node, ast.Constant) and isinstance(node.value, float):
            assert node.value not in YCRCB_WEIGHTS, f"{path.name}:{node.lineno} holds a YCrCb weight {node.value}"
    text = path.read_text()
    for word in ("SKIN_CR", "SKIN_CB", "ycrcb"):
        assert word not in text, f"{path.name} names {word}"


def test_colour_tables_are_the_cie_ones():
    # D65 through the CIE 1931 observer: the D65 white point (CIE 015: 0.9504, 1, 1.0888; 10 nm sums)
    assert np.allclose(SO.d65_white(), (0.9504, 1.0, 1.0888), atol=0.003)
    # sRGB of a perfect white under D65 is neutral, and a 6500 K black body nearly so
    assert np.allclose(SO.XYZ_TO_SRGB @ np.array(SO.d65_white()), 1.0, atol=0.01)
    cast = np.array(SO.make_illuminant(6500.0, 0.0).cast)
    assert np.abs(cast - 1).max() < 0.06
    warm = SO.make_illuminant(2700.0, 0.0).cast
    assert warm[0] > warm[1] > warm[2], "a warm lamp records red-orange"
    assert SO.make_illuminant(2700.0, 1.0).cast == pytest.approx((1.0, 1.0, 1.0), abs=1e-6)
    # haemoglobin's Soret peaks are where they are (oxy 410-420 nm, deoxy 430 nm)
    assert SO.WAVELENGTHS[np.argmax(SO.HBO2_EXTINCTION)] in (410.0, 420.0)
    assert SO.WAVELENGTHS[np.argmax(SO.HB_EXTINCTION)] == 430.0


def test_skin_tones_span_light_to_dark():
    rng = np.random.default_rng(0)
    tones = [SO.sample_skin(rng) for _ in range(400)]
    ita = np.array([t.ita_deg for t in tones])
    assert ita.max() > 50 and ita.min() < -20
    # every ITA class of Del Bino and Bernerd 2013 occurs: very light > 55, light, intermediate, tan, brown,
    # dark < -30
    classes = np.digitize(ita, [-30, 10, 28, 41, 55])
    assert set(classes.tolist()) == set(range(6))
    # the reflectances are skin's: reddish-yellow (a*, b* > 0), darker with more melanin
    lab = np.array([t.lab for t in tones])
    assert (lab[:, 1] > 3).all() and (lab[:, 2] > 8).all()
    mel = np.array([t.melanin for t in tones])
    assert np.corrcoef(mel, lab[:, 0])[0, 1] < -0.9


def test_some_tones_fall_outside_the_detector_box():
    """The camera's colour of skin (model spectrum x the scene's light x white balance x shading) is not
    kept inside the detectors' Chai-Ngan box: some of it falls outside, most of it inside (the box was
    fitted to real skin, so a model of real skin lands mostly in it)."""
    from abc_memory.contact.config import SkinConfig

    sc = SkinConfig()
    rng = np.random.default_rng(1)
    look = LookConfig()
    cols = []
    for _ in range(300):
        tone = SO.sample_skin(rng, look.skin)
        light = SO.sample_illuminant(rng, look.illuminant)
        cam = SO.camera_rgb(SO.skin_reflectance(tone.melanin, tone.blood, tone.saturation, look.skin), light)
        for k in (0.25, 0.5, 0.8, 1.0, 1.3):  # shadow to a lit highlight
            cols.append(SO.encode_srgb(cam * k))
    bgr = (np.array(cols)[None, :, ::-1] * 255 + 0.5).astype(np.uint8)
    ycc = cv2.cvtColor(bgr, cv2.COLOR_BGR2YCrCb)[0].astype(int)
    inside = ((ycc[:, 0] >= sc.min_luma) & (ycc[:, 1] >= sc.cr_range[0]) & (ycc[:, 1] <= sc.cr_range[1])
              & (ycc[:, 2] >= sc.cb_range[0]) & (ycc[:, 2] <= sc.cb_range[1]))
    assert 0.01 <= 1 - inside.mean() <= 0.5, f"outside the box: {1 - inside.mean():.3f}"


def test_skin_like_share_and_parts():
    cfg = LookConfig()
    looks = [sample_look(s, "mug", cfg) for s in range(600)]
    share = np.mean([lk.skin_like for lk in looks])
    assert abs(share - cfg.skin_like_share) < 0.06
    for lk in looks:
        assert bool(lk.skin_like_parts) == lk.skin_like
        assert set(lk.skin_like_parts) <= set(SKIN_LIKE_PARTS)
        assert len(lk.skin_like_parts) <= cfg.skin_like_max_parts
    seen = {p for lk in looks for p in lk.skin_like_parts}
    assert seen == set(SKIN_LIKE_PARTS)
    for cat in NO_SKIN_LIKE_OBJECT:
        assert all("object" not in sample_look(s, cat, cfg).skin_like_parts for s in range(200))
    assert sample_look(7, "mug", cfg) == sample_look(7, "mug", cfg), "same seed, same look"
    assert LookConfig(skin_like_share=0.0) and all(not sample_look(s, "cup", LookConfig(skin_like_share=0.0)).skin_like
                                                   for s in range(50))
    with pytest.raises(ValueError, match="skin_like_share"):
        LookConfig(skin_like_share=1.5)


def _first_seed(cat, want, cfg=ClipConfig()):
    for i in range(200):
        s = clip_seed(0, cat, i)
        lk = sample_look(s, cat, cfg.look)
        if want(lk):
            return s
    raise AssertionError("no such seed")


def test_plans_record_and_honour_what_is_skin_like():
    cfg = ClipConfig()
    mc = cfg.look.materials
    # a skin-like held part: painted near the clip's own skin tone, recorded in the plan's look
    s = _first_seed("knife", lambda lk: "object" in lk.skin_like_parts)
    plan = plan_clip("knife", s, cfg)
    meta = plan.look_meta
    assert meta["skin_like"] and "object" in meta["skin_like_parts"]
    held = plan.spec.extra["paint"]["held"]
    assert held["skin_like"] and held["delta_e"] < mc.skin_like_delta_e
    handle = next(p for p in plan.spec.parts if p.name == "handle")
    assert MT.tone_distance(handle.color[:3], plan.look.tone, mc) < mc.skin_like_delta_e
    # the same instance's shape whatever its paint
    plain = O.sample_object("knife", np.random.default_rng(s))
    assert [p.size for p in plain.parts] == [p.size for p in plan.spec.parts]
    assert not plain.extra["paint"]["held"]["skin_like"]
    # a skin-like table and sleeve
    s = _first_seed("mug", lambda lk: {"table", "sleeve"} & set(lk.skin_like_parts))
    plan = plan_clip("mug", s, cfg)
    if "table" in plan.look_meta["skin_like_parts"]:
        pal, base = plan.table_colours
        assert plan.look_meta["table"]["skin_like"]
        assert MT.tone_distance(np.array(base[0]) / 255, plan.look.tone, mc) < mc.skin_like_delta_e + 1
    if "sleeve" in plan.look_meta["skin_like_parts"]:
        assert MT.tone_distance(plan.hand.sleeve[:3], plan.look.tone, mc) < mc.skin_like_delta_e
    # a clip that is not skin-like holds nothing skin-like but the hand (by the generator's own model)
    s = _first_seed("bottle", lambda lk: not lk.skin_like)
    plan = plan_clip("bottle", s, cfg)
    assert not plan.look_meta["skin_like"] and plan.table_colours is None
    for spec in [plan.spec] + [d for d, _ in plan.distractors]:
        for p in spec.parts:
            assert not MT.is_skin_like(p.color[:3], mc), (spec.category, p.name, p.color)
    assert not MT.is_skin_like(plan.hand.sleeve[:3], mc)
    assert MT.is_skin_like(SO.encode_srgb(plan.look.tone), mc), "the hand itself is skin"


def test_materials_and_painter():
    rng = np.random.default_rng(3)
    mc = MT.MaterialConfig()
    for _ in range(30):
        m, rgb = MT.away_from_skin(("wood", "plastic"), rng, mc)
        assert not MT.is_skin_like(rgb, mc)
    tone = SO.sample_skin(rng).linear_rgb
    for mats in (("wood",), ("plastic",), ("steel", "rubber"), ("fabric",)):
        m, rgb = MT.near_tone(mats, tone, rng, mc)
        assert MATERIALS_OK(m) and MT.tone_distance(rgb, tone, mc) < mc.skin_like_delta_e
    p = MT.Painter(np.random.default_rng(0), ("held*",), tone, mc)
    a, b, c = p("held", ("plastic",)), p("held_band", ("paper",)), p("blade", ("steel",))
    assert p("held", ("plastic",)) == a, "a slot keeps its colour"
    assert p.used["held"]["skin_like"] and p.used["held_band"]["skin_like"] and not p.used["blade"]["skin_like"]
    assert all(0 <= v <= 1 for v in a + b + c)
    # a texture palette for a skin-like table: its base near the tone, its grain lighter and darker
    pal, base, info = MT.table_palette(np.random.default_rng(1), 24, tone=tone, material="wood")
    assert info["skin_like"] and len(pal) == 24 and len(base) == 2
    lum = [0.3 * c[0] + 0.6 * c[1] + 0.1 * c[2] for c in pal]
    assert max(lum) - min(lum) > 40, "grain contrast for texture features"
    pal, base, info = MT.table_palette(np.random.default_rng(1), 24)
    assert not info["skin_like"] and not any(MT.is_skin_like(np.array(c) / 255, mc) for c in pal + base)


def MATERIALS_OK(m):
    return m in MT.MATERIALS and MT.MATERIALS[m].skin_capable


def test_realism_applies_the_illuminant_cast():
    from abc_memory.synth.clip_config import RealismConfig
    from abc_memory.synth.realism import apply_realism

    cfg = RealismConfig()
    grey = np.full((8, 8, 3), 180, np.uint8)
    state = {"blurred": {}, "gain": [1.0], "gamma": 1.0, "sigma": 0.0, "jpeg_quality": 90}
    neutral = apply_realism(grey, 0, np.random.default_rng(0), state, cfg, 30.0)
    warm = apply_realism(grey, 0, np.random.default_rng(0), {**state, "cast": SO.make_illuminant(2700, 0.4).cast},
                         cfg, 30.0)
    assert np.abs(neutral.astype(int) - 180).max() <= 1
    r, g, b = warm[0, 0].astype(int)
    assert r > g > b and math.isclose(g, 180, abs_tol=12)
