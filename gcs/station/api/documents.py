"""Request bodies to mission documents: JSON or YAML only, JSON's types only, nested at most MAX_DEPTH deep.

Every refusal is a :class:`DocumentError` with a field path, which the API answers as 422 (415 for a
content type other than JSON or YAML: a browser can send ``text/plain`` and form bodies cross-site
without asking, so they are never parsed). YAML's own types (``!!binary`` bytes, dates, sets) are
refused where they stand, as is nesting deeper than a mission document needs: a parser recursing
into 1000 levels is a RecursionError, not a 422.
"""

from __future__ import annotations

import datetime as dt
import json

import yaml

MAX_DEPTH = 32  # levels of mappings and sequences; a mission document needs 5 (obstacles.0.center.0)
JSON_TYPES = ("application/json",)
YAML_TYPES = ("application/yaml", "application/x-yaml", "text/yaml", "text/x-yaml")
YAML_NAMES = {bytes: "binary (!!binary)", dt.datetime: "timestamp", dt.date: "date", set: "set (!!set)"}


class DocumentError(ValueError):
    """``status`` 415 or 422; ``errors`` (field path, message) pairs."""

    def __init__(self, status: int, errors: list[tuple[str, str]]):
        self.status, self.errors = status, errors
        super().__init__("; ".join(f"{loc or '(document)'}: {msg}" for loc, msg in errors))

    def __reduce__(self):  # pickled whole: documents are parsed in a worker process
        return type(self), (self.status, self.errors)


def _too_deep(loc: str) -> DocumentError:
    return DocumentError(422, [(loc, f"nested deeper than {MAX_DEPTH} levels of mappings and lists")])


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader refusing a mapping or list at depth MAX_DEPTH (as _check does) while it composes: it
    recurses twice a level."""

    def __init__(self, stream):
        super().__init__(stream)
        self._path: list[str] = []

    def compose_node(self, parent, index):
        key = index.value if isinstance(index, yaml.ScalarNode) else ("" if index is None else str(index))
        self._path.append(str(key))
        if len(self._path) > MAX_DEPTH and self.check_event(yaml.MappingStartEvent, yaml.SequenceStartEvent):
            raise _too_deep(".".join(self._path[1:]))  # the document itself is the first: depth 0
        try:
            return super().compose_node(parent, index)
        finally:
            self._path.pop()


def _check(doc) -> None:
    """Only JSON's types, depth at most MAX_DEPTH; iterative, so that no depth can make it recurse."""
    todo = [(doc, [], 0)]
    while todo:
        value, path, depth = todo.pop()
        loc = ".".join(path)
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                raise _too_deep(loc)
            items = value.items() if isinstance(value, dict) else enumerate(value)
            for key, item in items:
                if isinstance(value, dict) and not isinstance(key, str):
                    raise DocumentError(422, [(".".join([*path, str(key)]),
                                               f"a key must be a string, not a {_name(key)}")])
                todo.append((item, [*path, str(key)], depth + 1))
        elif not (value is None or isinstance(value, bool | int | float | str)):
            raise DocumentError(422, [(loc, f"a YAML {_name(value)} is not a JSON value: use a string or a number")])


def _name(value) -> str:
    return next((name for kind, name in YAML_NAMES.items() if isinstance(value, kind)), type(value).__name__)


def parse_document(body: bytes, content_type: str | None) -> dict:
    """The mapping a request body holds; raises DocumentError. No content type is JSON (curl -d sends form's)."""
    kind = (content_type or "application/json").split(";")[0].strip().lower()
    if kind not in JSON_TYPES + YAML_TYPES:
        raise DocumentError(415, [("", f"content type {kind!r} is not a mission document: send "
                                   "application/json or application/yaml")])
    is_json = kind in JSON_TYPES
    try:
        doc = json.loads(body) if is_json else yaml.load(body, Loader=_Loader)  # a SafeLoader
    except DocumentError:
        raise
    except RecursionError:  # json's C parser: its own limit (about 1000 levels) before MAX_DEPTH is checked
        raise _too_deep("") from None
    except (ValueError, yaml.YAMLError) as exc:
        raise DocumentError(422, [("", f"not valid {'JSON' if is_json else 'YAML'}: {exc}")]) from None
    if not isinstance(doc, dict):
        raise DocumentError(422, [("", f"expected a mapping of fields, got {type(doc).__name__}")])
    _check(doc)
    return doc
