"""Reading a YAML file into a pydantic model, with errors that name the file and the field."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

Model = TypeVar("Model", bound=BaseModel)


def describe(exc: ValidationError, prefix: str = "") -> str:
    """'a.b.0: message; ...' for every problem pydantic found, with an optional path prefix."""
    head = (prefix,) if prefix else ()
    return "; ".join(f"{'.'.join(map(str, (*head, *e['loc']))) or '(document)'}: {e['msg']}" for e in exc.errors())


def load_model(path: str | Path, model: type[Model], error: type[Exception] = ValueError,
               section: str | None = None) -> Model:
    """Validate the YAML document at ``path`` (or its top-level ``section``) as ``model``."""
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text())
    except OSError as exc:
        raise error(f"{path}: cannot read: {exc.strerror}") from exc
    except yaml.YAMLError as exc:
        raise error(f"{path}: not valid YAML: {exc}") from exc
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise error(f"{path}: expected a mapping of fields, got {type(doc).__name__}")
    if section is not None:
        if section not in doc:
            raise error(f"{path}: no '{section}' section")
        doc = doc[section]
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        raise error(f"{path}: {describe(exc, section or '')}") from exc
