"""The JSON request bodies (validated by pydantic; unknown fields are errors)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Intrinsics(BaseModel):
    model_config = ConfigDict(extra="forbid")
    fx: float = Field(gt=0)
    fy: float = Field(gt=0)
    cx: float
    cy: float


class AffordanceRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    image: str = Field(description="base64 PNG or JPEG (RGB)")
    box: list[float] | None = Field(None, description="[x1, y1, x2, y2] pixels")
    mask: str | None = Field(None, description="base64 PNG, nonzero = object")
    category: str | None = None
    k: int | None = Field(None, ge=1)
    return_map: bool = Field(False, description="also return the similarity heat map (similarity_map_png)")


class GraspRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    rgb: str | None = Field(None, description="base64 PNG or JPEG; needed unless 'point' is given")
    depth: str = Field(description="base64 .npy (float metres or uint16 mm) or 16-bit PNG (mm)")
    intrinsics: Intrinsics
    cam_to_world: list[list[float]] | None = Field(None, description="4x4, OpenCV camera (x right, y down, z forward)")
    box: list[float] | None = None
    mask: str | None = None
    category: str | None = None
    k: int | None = Field(None, ge=1)
    point: list[float] | None = Field(None, description="known 2-D contact point (x, y); skips the affordance query")
    candidates: list[list[float]] | str | None = Field(
        None, description="GraspGroup array N x 17 (list of lists, or base64 .npy)"
    )
