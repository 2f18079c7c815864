"""Parameters of the synthetic egocentric clips (:mod:`abc_memory.synth.clips` renders them)."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

from abc_memory.synth import objects as O
from abc_memory.synth.hand import HandConfig
from abc_memory.synth.look import LookConfig

FORMATS = ("mp4", "frames", "mcap")
CLIP_STREAM = 1  # seed stream of clip instances; scenes use another (see scenes.SCENE_STREAM)
DISTRACTOR_POOL = ("bottle", "bowl", "cup", "mug", "wine_glass", "pen", "fork", "toothbrush", "knife", "spatula",
                   "scissors")


@dataclass(frozen=True)
class RealismConfig:
    """Camera artefacts applied to the rendered RGB (masks come from the clean render)."""

    motion_blur_prob: float = 0.12
    motion_blur_px: tuple[int, int] = (3, 9)
    noise_sigma: tuple[float, float] = (1.0, 3.5)
    jpeg_quality: tuple[int, int] = (78, 93)
    exposure_drift: float = 0.12
    exposure_jitter: float = 0.025
    gamma: tuple[float, float] = (0.9, 1.1)


@dataclass(frozen=True)
class ClipConfig:
    """Everything a clip's look and timing depend on; defaults follow EPIC-KITCHENS (456x256, 30 fps)."""

    width: int = 456
    height: int = 256
    fps: float = 30.0
    duration_s: float = 3.0
    vfov_deg: float = 52.0
    near: float = 0.02
    far: float = 8.0
    view_fill: float = 0.62
    camera_distance: tuple[float, float] = (0.5, 1.1)
    camera_elevation_deg: tuple[float, float] = (48.0, 62.0)
    stationary_elevation_deg: tuple[float, float] = (28.0, 40.0)
    head_rotation_deg: float = 2.5
    head_translation_m: float = 0.012
    n_distractors: tuple[int, int] = (2, 3)
    left_hand_prob: float = 0.2
    # timeline, as fractions of the clip: start -> hover (drift) -> reach -> grasp pose -> closed (F_j) -> move
    hover_at: float = 0.3
    reach_at: float = 0.39
    grasp_at: float = 0.47
    closed_at: float = 0.53
    move_start: float = 0.57
    move_end: float = 0.88
    lift_m: tuple[float, float] = (0.035, 0.06)
    toward_m: tuple[float, float] = (0.02, 0.045)
    hover_back_m: float = 0.18
    hover_out_m: float = 0.08
    hover_up_m: float = 0.02
    drift_fraction: float = 0.12
    shoulder_right_m: float = 0.2
    shoulder_down_m: float = 0.45
    shoulder_back_m: float = 0.1
    start_fraction: float = 1.0
    side_approach_deg: float = 40.0
    texture_px: int = 2048
    min_hand_pixels: int = 30
    occlusion_min_fraction: float = 0.01
    light_ambient: tuple[float, float] = (0.45, 0.7)
    light_diffuse: tuple[float, float] = (0.35, 0.6)
    light_specular: tuple[float, float] = (0.05, 0.3)
    hand: HandConfig = field(default_factory=HandConfig)
    # the person's skin (optical model), the scene's illuminant, materials and the skin-like share
    look: LookConfig = field(default_factory=LookConfig)
    realism: RealismConfig = field(default_factory=RealismConfig)

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 16 or self.fps <= 0 or self.duration_s <= 0:
            raise ValueError(f"clip size/fps/duration must be positive, got {self.width}x{self.height} "
                             f"{self.fps} fps {self.duration_s} s")
        marks = (self.hover_at, self.reach_at, self.grasp_at, self.closed_at, self.move_start, self.move_end)
        if not all(0 < a < b <= 1 for a, b in zip(marks, marks[1:])):
            raise ValueError(f"clip timeline fractions must increase within (0, 1], got {marks}")

    @property
    def n_frames(self) -> int:
        return int(round(self.duration_s * self.fps))

    @property
    def fy(self) -> float:
        return self.height / (2 * math.tan(math.radians(self.vfov_deg) / 2))

    def intrinsics(self) -> dict:
        f = round(self.fy, 6)
        return {"fx": f, "fy": f, "cx": self.width / 2, "cy": self.height / 2}

    def to_json(self) -> dict:
        return O.round_tree(asdict(self))
