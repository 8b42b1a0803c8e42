"""Reading a YAML file into a pydantic model, with errors that name the file and the field."""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

Model = TypeVar("Model", bound=BaseModel)


class DocumentError(ValueError):
    """An invalid document: ``errors`` lists (field path, message) pairs, as a 422 response lists them."""

    def __init__(self, errors: list[tuple[str, str]], source: str = ""):
        self.errors, self.source = errors, source
        head = f"{source}: " if source else ""
        super().__init__(head + "; ".join(f"{loc or '(document)'}: {msg}" for loc, msg in errors))

    def __reduce__(self):
        """Pickled as its arguments: a planner's process, the API's request worker and a campaign's worker send it
        back whole."""
        return type(self), (self.errors, self.source)


def read_document(path: Path, error: type[DocumentError]):
    """The YAML (or JSON) document at ``path``; what stops it being read is ``error`` naming the file."""
    try:
        return yaml.safe_load(path.read_text())
    except OSError as exc:
        raise error([("", f"cannot read: {exc.strerror}")], str(path)) from exc
    except yaml.YAMLError as exc:
        raise error([("", f"not valid YAML or JSON: {exc}")], str(path)) from exc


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
