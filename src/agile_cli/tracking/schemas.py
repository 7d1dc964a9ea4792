"""JSON Schemas of the rollout-log topics, and the small check the writer applies.

Every topic of the MCAP rollout log carries JSON messages described by a JSON Schema
(draft 2020-12). The schemas are stored in the file itself (schema encoding
"jsonschema"), so a log stays self-describing for tools such as Foxglove, and they are
defined here exactly once. ``TOPICS`` maps each topic name to its schema.

Contract for writers: every field a schema lists under ``required`` must be present;
fields documented as nullable take ``None`` when there is no value (for example
``left_right_ratio`` when no env-step commanded the right side). Extra fields are
allowed on every topic, so a new metric can be logged without a schema change.

``check_message`` validates only the top level (required keys, types, enums); it is a
guard against typos and wrong values in the training loop, not a full JSON Schema
validator, so no validator dependency is needed.
"""

from collections.abc import Mapping
from types import MappingProxyType
from typing import Any

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

EPISODE_TOPIC = "/episode"
EPOCH_TOPIC = "/epoch"
CURRICULUM_TOPIC = "/curriculum"
IMPACT_TEST_TOPIC = "/impact_test"
EVENT_TOPIC = "/event"

# Lateral side of a velocity command: "left" means vy > 0, "right" vy < 0, "none" vy == 0.
SIDES = ("left", "right", "none")

_INTEGER = {"type": "integer"}
_NUMBER = {"type": "number"}
_NULLABLE_NUMBER = {"type": ["number", "null"]}
_STRING = {"type": "string"}
_BOOLEAN = {"type": "boolean"}
# Per-term reward sums. Values are nullable because a NaN term is logged as null.
_REWARD_TERMS = {"type": "object", "additionalProperties": _NULLABLE_NUMBER}


def _object_schema(title: str, description: str, properties: dict[str, Any]) -> dict[str, Any]:
    """A message schema in which every listed property is required."""
    return {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": title,
        "description": description,
        "type": "object",
        "properties": properties,
        "required": list(properties),
        "additionalProperties": True,
    }


EPISODE_SCHEMA = _object_schema(
    "agile.Episode",
    "One finished episode of one environment.",
    {
        "epoch": _INTEGER,
        "env": {"type": "integer", "description": "environment index"},
        "command": {
            "type": "object",
            "description": "velocity command: vx, vy in m/s, wz in rad/s",
            "properties": {"vx": _NUMBER, "vy": _NUMBER, "wz": _NUMBER},
            "required": ["vx", "vy", "wz"],
        },
        "side": {"type": "string", "enum": list(SIDES), "description": "left means vy > 0"},
        "length": {"type": "integer", "description": "policy steps"},
        "fell": _BOOLEAN,
        "timed_out": _BOOLEAN,
        "return": _NUMBER,
        "reward_terms": _REWARD_TERMS,
        "terrain": _STRING,
    },
)

EPOCH_SCHEMA = _object_schema(
    "agile.Epoch",
    "Summary of one training epoch. samples_* count env-steps by commanded side.",
    {
        "epoch": _INTEGER,
        "samples_left": _INTEGER,
        "samples_right": _INTEGER,
        "samples_none": _INTEGER,
        "left_right_ratio": {
            "type": ["number", "null"],
            "description": "samples_left / samples_right; null when samples_right is 0",
        },
        "falls_left": _INTEGER,
        "falls_right": _INTEGER,
        "falls_none": _INTEGER,
        "episodes": _INTEGER,
        "mean_reward": _NUMBER,
        "reward_terms": _REWARD_TERMS,
        "lr": _NULLABLE_NUMBER,
        "kl": _NULLABLE_NUMBER,
        "loss_policy": _NULLABLE_NUMBER,
        "loss_value": _NULLABLE_NUMBER,
        "entropy": _NULLABLE_NUMBER,
        "clip_fraction": _NULLABLE_NUMBER,
        "steps_per_s": _NULLABLE_NUMBER,
        "terrain": _STRING,
    },
)

CURRICULUM_SCHEMA = _object_schema(
    "agile.CurriculumTransition",
    "The terrain curriculum moved from one terrain to another.",
    {
        "epoch": _INTEGER,
        "from_terrain": _STRING,
        "to_terrain": _STRING,
        "reason": _STRING,
    },
)

IMPACT_TEST_SCHEMA = _object_schema(
    "agile.ImpactTestRound",
    "One round of the lateral impact test.",
    {
        "round": _INTEGER,
        "v_max": _NUMBER,
        "falls_left": _INTEGER,
        "falls_right": _INTEGER,
        "tests": _INTEGER,
        "result": {"type": ["string", "null"]},
    },
)

EVENT_SCHEMA: dict[str, Any] = {
    "$schema": JSON_SCHEMA_DIALECT,
    "title": "agile.Event",
    "description": "Free-form event payload.",
    "type": "object",
    "additionalProperties": True,
}

TOPICS: Mapping[str, dict[str, Any]] = MappingProxyType(
    {
        EPISODE_TOPIC: EPISODE_SCHEMA,
        EPOCH_TOPIC: EPOCH_SCHEMA,
        CURRICULUM_TOPIC: CURRICULUM_SCHEMA,
        IMPACT_TEST_TOPIC: IMPACT_TEST_SCHEMA,
        EVENT_TOPIC: EVENT_SCHEMA,
    }
)

# JSON Schema type name -> check on the decoded Python value. bool is a subclass of int
# in Python, so it is excluded explicitly from "integer" and "number".
_TYPE_CHECKS = {
    "null": lambda v: v is None,
    "boolean": lambda v: isinstance(v, bool),
    "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
    "number": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
    "string": lambda v: isinstance(v, str),
    "object": lambda v: isinstance(v, Mapping),
    "array": lambda v: isinstance(v, list),
}


def check_message(topic: str, message: Mapping[str, Any]) -> None:
    """Raise ValueError if ``message`` lacks a required key or has a wrongly typed field.

    ``message`` must already be plain JSON data (see ``agile_cli.jsonable.plain_json``), so that
    numpy scalars have become Python numbers and NaN has become None.
    """
    schema = TOPICS.get(topic)
    if schema is None:
        raise ValueError(f"unknown topic {topic!r}; known topics: {', '.join(TOPICS)}")
    if not isinstance(message, Mapping):
        raise ValueError(f"{topic}: message must be an object, got {type(message).__name__}")
    for key in schema.get("required", ()):
        if key not in message:
            raise ValueError(f"{topic}: missing required field {key!r}")
    for key, field_schema in schema.get("properties", {}).items():
        if key not in message:
            continue
        value = message[key]
        types = field_schema.get("type", ())
        types = [types] if isinstance(types, str) else types
        if types and not any(_TYPE_CHECKS[name](value) for name in types):
            # A NaN reaches this point as None, so say so for non-nullable numbers.
            hint = " (NaN and inf are logged as null)" if value is None else ""
            raise ValueError(
                f"{topic}: field {key!r} must be {' or '.join(types)}, "
                f"got {type(value).__name__}{hint}"
            )
        if "enum" in field_schema and value not in field_schema["enum"]:
            raise ValueError(
                f"{topic}: field {key!r} must be one of {field_schema['enum']}, got {value!r}"
            )
