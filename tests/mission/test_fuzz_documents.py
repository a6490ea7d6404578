"""Generated mission documents (issue 19, fuzzing): every one is accepted or refused
with field paths, and nothing else ever happens (no other exception, no hang).

``FUZZ_EXAMPLES`` sets how many documents each test generates: 400 in the
ordinary run, 10,000 in ``bash scripts/fuzz.sh`` (three tests: 30,000 in all).
"""

from __future__ import annotations

import copy
import json
import os
from typing import Any

import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from mission.model import Mission, MissionRejected, parse_mission_payload
from tests.mission.invalid_cases import VALID_DOCUMENT

EXAMPLES = int(os.environ.get("FUZZ_EXAMPLES", "400"))
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

_scalars = (
    st.none()
    | st.booleans()
    | st.integers()
    | st.floats()
    | st.text(max_size=12)
    | st.sampled_from(["nan", "inf", "-1", "1e400", "0x10", "yes", "~", "", "hierarchical"])
)
_values = st.recursive(
    _scalars,
    lambda inner: (
        st.lists(inner, max_size=5) | st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=16,
)


def _paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    """Every place in ``doc`` a value can be put (each key and list item, nested)."""
    out = [prefix] if prefix else []
    if isinstance(doc, dict):
        for key, value in doc.items():
            out += _paths(value, (*prefix, key))
    elif isinstance(doc, list):
        for k, value in enumerate(doc):
            out += _paths(value, (*prefix, k))
    return out


_PLACES = _paths(VALID_DOCUMENT)


def _put(doc: Any, path: tuple[Any, ...], value: Any, delete: bool) -> None:
    parent = doc
    for step in path[:-1]:
        parent = parent[step]
    if delete:
        del parent[path[-1]]
    else:
        parent[path[-1]] = value


@st.composite
def mutated_documents(draw: st.DrawFn) -> dict[str, Any]:
    """The valid corpus document with 0-6 values anywhere replaced, deleted or added."""
    doc = copy.deepcopy(VALID_DOCUMENT)
    for _ in range(draw(st.integers(0, 6))):
        places = _paths(doc)
        how = draw(st.sampled_from(["replace", "delete", "add"]))
        if how == "add" or not places:
            doc[draw(st.text(max_size=10) | st.sampled_from(["frame", "id", "replace"]))] = draw(
                _values
            )
            continue
        path = draw(st.sampled_from(places))
        _put(doc, path, draw(_values), delete=how == "delete")
    return doc


def _check(payload: bytes, doc: Any | None) -> None:
    if doc == VALID_DOCUMENT:  # unmutated: a reader that refuses everything fails here
        assert isinstance(parse_mission_payload(payload), Mission)
        return
    try:
        mission = parse_mission_payload(payload)
    except MissionRejected as exc:
        assert exc.errors
        for e in exc.errors:
            assert e.path and e.reason, e
            if doc is not None and isinstance(doc, dict) and e.path != "<document>":
                # A path starts at a key of the document (or a missing field's name).
                # Keys are matched whole, as a key may itself hold "." or "[".
                keys = [str(k) for k in doc] + list(Mission.model_fields)
                assert any(e.path == k or e.path.startswith((f"{k}.", f"{k}[")) for k in keys), (
                    e.path,
                    sorted(map(str, doc)),
                )
    else:
        assert isinstance(mission, Mission)


def _as_read(payload: bytes, doc: dict[str, Any]) -> dict[str, Any]:
    """The document as YAML reads ``payload`` back (``doc`` when it reads no mapping).

    PyYAML writes a key holding NEL (U+0085) with the character raw inside its quotes
    and reads it back folded into a space (found by the 10,000-document run): the
    refusal names the key the payload holds, which is what its paths are checked
    against.
    """
    try:
        read = yaml.safe_load(payload)
    except yaml.YAMLError:
        return doc
    return read if isinstance(read, dict) else doc


def _json(doc: Any) -> bytes | None:
    try:
        return json.dumps(doc, allow_nan=True).encode()
    except (TypeError, ValueError):
        return None


@FUZZ
@given(doc=mutated_documents())
@example(doc={**VALID_DOCUMENT, "\x85": None})  # what the 10,000-document run found
def test_mutated_documents_are_accepted_or_refused_with_paths(doc: dict[str, Any]) -> None:
    payload = _json(doc)
    if payload is not None:
        _check(payload, doc)
    text = yaml.safe_dump(doc, allow_unicode=True).encode()
    _check(text, _as_read(text, doc))


@FUZZ
@given(doc=st.dictionaries(st.sampled_from([*Mission.model_fields, "x"]), _values, max_size=12))
def test_documents_of_random_fields_are_accepted_or_refused_with_paths(doc: dict[str, Any]) -> None:
    payload = _json(doc)
    if payload is not None:
        _check(payload, doc)


@FUZZ
@given(
    payload=st.binary(max_size=400)
    | st.text(max_size=400).map(lambda t: t.encode("utf-8", "surrogatepass"))
    | _values.map(lambda v: yaml.safe_dump(v).encode())
)
def test_any_bytes_are_accepted_or_refused_with_paths(payload: bytes) -> None:
    _check(payload, None)
