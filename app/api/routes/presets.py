"""Paper presets (read-only)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException
from pydantic import BaseModel

from liaison.catalog import PRESET_NAMES, get_preset

router = APIRouter(prefix="/api/presets", tags=["presets"])


class PresetInfo(BaseModel):
    name: str
    description: str
    body: str
    estimated: list[str]
    hypothesis_count: int
    steps: int
    trials: int


@router.get("", response_model=list[PresetInfo])
def list_presets() -> list[PresetInfo]:
    out = []
    for name in PRESET_NAMES:
        s = get_preset(name)
        out.append(PresetInfo(name=name, description=s.description, body=s.body.name, estimated=s.estimated,
                              hypothesis_count=s.hypothesis_count, steps=s.steps, trials=s.trials))
    return out


@router.get("/{name}", response_model=dict[str, Any])
def read_preset(name: str) -> dict[str, Any]:
    """The full scenario of a preset (what ``liaison presets NAME`` prints)."""
    if name not in PRESET_NAMES:
        raise HTTPException(404, f"Preset not found; known presets: {', '.join(PRESET_NAMES)}")
    return get_preset(name).model_dump(mode="json")
