"""The restricted reader of mission documents: bytes in, plain data out.

An upload is checked for size and UTF-8, then read as JSON (when it looks like
JSON) or as one YAML document built from the parser's events: no anchors,
aliases, merge keys, custom tags, duplicate keys, second documents or nesting
deeper than :data:`MAX_DEPTH`; nothing is ever expanded. What comes out is
dicts, lists and scalars, for the schema (:mod:`mission.model`) to validate.
Every problem is a :class:`~mission.errors.MissionRejected` at ``<document>``
(or at the duplicate key's path).
"""

from __future__ import annotations

import json
from typing import Any

import yaml

from mission.errors import reject as _reject

MAX_MISSION_BYTES = 256 * 1024
"""Largest payload accepted, bytes (checked before anything is parsed)."""
MAX_DEPTH = 8
"""Deepest nesting of mappings and lists a document may have (a mission needs 4)."""

_SCALAR_TAGS = frozenset(f"tag:yaml.org,2002:{t}" for t in ("str", "int", "float", "bool", "null"))
_Loader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def _yaml_data(text: str) -> Any:
    """One YAML document as plain dicts, lists and scalars, built from the parser's
    events: anchors, aliases, merge keys, tags other than the standard scalars,
    complex or duplicate keys, a second document and nesting deeper than
    MAX_DEPTH are refused as they arrive (nothing is ever expanded)."""
    loader = _Loader(text)
    try:
        return _build(loader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark else ""
        raise _reject("<document>", f"not valid YAML{where}: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise _reject("<document>", f"not valid YAML: {exc}") from None
    finally:
        loader.dispose()


class _Frame:
    __slots__ = ("container", "key", "path")

    def __init__(self, container: dict[Any, Any] | list[Any], path: str) -> None:
        self.container = container
        self.key: Any = _NO_KEY
        self.path = path


_NO_KEY = object()


def _build(loader: Any) -> Any:
    stack: list[_Frame] = []
    documents = 0
    result: Any = None

    def line(event: Any) -> str:
        return f"line {event.start_mark.line + 1}"

    def child_path(frame: _Frame | None) -> str:
        if frame is None:
            return "<document>"
        if isinstance(frame.container, list):
            return f"{frame.path}[{len(frame.container)}]"
        base = "" if frame.path == "<document>" else f"{frame.path}."
        return f"{base}{frame.key}"

    def put(value: Any, event: Any) -> None:
        nonlocal result
        if not stack:
            result = value
            return
        top = stack[-1]
        if isinstance(top.container, list):
            top.container.append(value)
        elif top.key is _NO_KEY:
            if isinstance(value, dict | list):
                raise _reject(top.path, f"{line(event)}: keys must be scalars")
            if value in top.container:
                raise _reject(child_path_key(top, value), f"{line(event)}: duplicate key")
            top.key = value
        else:
            top.container[top.key] = value
            top.key = _NO_KEY

    def child_path_key(frame: _Frame, key: Any) -> str:
        base = "" if frame.path == "<document>" else f"{frame.path}."
        return f"{base}{key}"

    while loader.check_event():
        event = loader.get_event()
        if isinstance(event, yaml.DocumentStartEvent):
            documents += 1
            if documents > 1:
                raise _reject("<document>", f"{line(event)}: one YAML document per mission")
            continue
        if isinstance(event, yaml.AliasEvent):
            raise _reject("<document>", f"{line(event)}: aliases are not accepted")
        if isinstance(event, yaml.NodeEvent) and event.anchor is not None:
            raise _reject("<document>", f"{line(event)}: anchors are not accepted")
        if isinstance(event, yaml.CollectionStartEvent):
            if event.tag is not None:
                raise _reject("<document>", f"{line(event)}: tag {event.tag} is not accepted")
            if len(stack) >= MAX_DEPTH:
                raise _reject("<document>", f"{line(event)}: nested deeper than {MAX_DEPTH}")
            container: dict[Any, Any] | list[Any] = (
                {} if isinstance(event, yaml.MappingStartEvent) else []
            )
            frame = _Frame(container, child_path(stack[-1] if stack else None))
            if stack and isinstance(stack[-1].container, dict) and stack[-1].key is _NO_KEY:
                put(container, event)  # a collection as a key: refused there
            stack.append(frame)
        elif isinstance(event, yaml.CollectionEndEvent):
            done = stack.pop()
            put(done.container, event)
        elif isinstance(event, yaml.ScalarEvent):
            put(_scalar(loader, event), event)
    if documents == 0:
        return None
    return result


def _scalar(loader: Any, event: Any) -> Any:
    if event.tag is not None and event.tag != "!":
        tag = event.tag
        if tag.startswith("!!"):
            tag = "tag:yaml.org,2002:" + tag[2:]
        if tag not in _SCALAR_TAGS:
            raise _reject(
                "<document>",
                f"line {event.start_mark.line + 1}: tag {event.tag} is not accepted",
            )
    else:
        tag = loader.resolve(yaml.ScalarNode, event.value, event.implicit)
    if tag == "tag:yaml.org,2002:merge":
        raise _reject(
            "<document>", f"line {event.start_mark.line + 1}: merge keys (<<) are not accepted"
        )
    if tag not in _SCALAR_TAGS:
        # An implicit timestamp, binary or value: text, as YAML 1.2 and JSON read it.
        tag = "tag:yaml.org,2002:str"
    node = yaml.ScalarNode(tag, event.value, event.start_mark, event.end_mark, event.style)
    return loader.construct_object(node)


def _json_data(text: str) -> Any:
    def pairs(items: list[tuple[str, Any]]) -> dict[str, Any]:
        out: dict[str, Any] = {}
        for key, value in items:
            if key in out:
                raise _reject(key, "duplicate key")
            out[key] = value
        return out

    try:
        data = json.loads(text, object_pairs_hook=pairs)
    except RecursionError:
        raise _reject("<document>", f"nested deeper than {MAX_DEPTH}") from None
    todo: list[tuple[Any, int]] = [(data, 0)]
    while todo:
        value, depth = todo.pop()
        if isinstance(value, dict | list):
            if depth >= MAX_DEPTH:
                raise _reject("<document>", f"nested deeper than {MAX_DEPTH}")
            items = value.values() if isinstance(value, dict) else value
            todo.extend((v, depth + 1) for v in items)
    return data


def _document(payload: bytes | bytearray, max_bytes: int) -> Any:
    if not isinstance(payload, bytes | bytearray):
        raise _reject("<document>", f"a payload is bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise _reject("<document>", f"{len(payload)} bytes, more than the {max_bytes} accepted")
    try:
        text = bytes(payload).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise _reject("<document>", f"not UTF-8 (byte offset {exc.start})") from None
    text = text.removeprefix("\ufeff")
    if text.lstrip()[:1] in ("{", "["):
        try:
            return _json_data(text)
        except json.JSONDecodeError:
            pass  # YAML flow style (``{name: x, ...}``) is not JSON
    return _yaml_data(text)


def read_mission_document(payload: bytes | bytearray, *, max_bytes: int = MAX_MISSION_BYTES) -> Any:
    """The document of an upload exactly as :func:`mission.model.parse_mission_payload`
    reads it (plain dicts, lists and scalars; duplicate keys, aliases, tags and a
    second document refused, nothing expanded), before the mission's own checks. For
    a client that must change a key and re-send: never re-read YAML loosely.

    Raises:
        MissionRejected: at ``<document>`` for size, encoding and syntax problems.
    """
    return _document(payload, max_bytes)


__all__ = ["MAX_DEPTH", "MAX_MISSION_BYTES", "read_mission_document"]
