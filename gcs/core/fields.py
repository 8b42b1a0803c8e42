"""The field types that the scenario's documents share: finite numbers within a sane range, and fixed-length
vectors of them, in strict frozen models that refuse unknown fields."""

from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e5, le=1e5)]
Positive = Annotated[float, Field(allow_inf_nan=False, gt=0, le=1e5)]
Vec2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]


class Strict(BaseModel):
    """A document's part: unknown fields are errors, and a parsed document never changes."""

    model_config = ConfigDict(extra="forbid", frozen=True)
