"""The dotted parameters of wire models (goal.pose, optimizer.sigma0, ...) read from their pydantic
fields and JSON Schema: the CLI's help, and "did you mean" for unknown fields."""

from __future__ import annotations

import difflib
import functools
import json
import re
from dataclasses import dataclass
from types import UnionType
from typing import Any, Union, get_args, get_origin

from pydantic import BaseModel, TypeAdapter
from pydantic.errors import PydanticInvalidForJsonSchema, PydanticUserError
from pydantic_core import to_jsonable_python

_UNIT_SUFFIXES = {"_g_cm3": "g/cm^3", "_mm": "mm", "_cm": "cm", "_deg": "deg", "_rad": "rad",
                  "_s": "s", "_ms": "ms", "_hz": "Hz", "_n": "N", "_g": "g", "_px": "px"}
"""Units as the field names carry them (`size_mm`, `lease_s`, `force_n`)."""
_UNIT_IN_TEXT = re.compile(r"\((rad|m|mm|cm|N|N/m|s|deg|Hz|px)\)")
"""Units as descriptions carry them: "Initial mutation std (rad)."."""


@dataclass(frozen=True)
class Param:
    """One settable leaf of a model: its dotted name and what the schema says about it."""

    name: str
    type: str
    required: bool
    default: Any
    units: str
    description: str
    items: type[BaseModel] | None = None
    """The model of each item, for a list of models (its fields are the items' fields)."""


def kinds(union: Any, tag: str = "kind") -> dict[str, type[BaseModel]]:
    """The members of a discriminated union (`Annotated[A | B, Field(discriminator=...)]`) by
    their tag value, in declaration order."""
    members = get_args(get_args(union)[0]) if get_args(union) else ()
    return {m.model_fields[tag].default: m for m in members}


def summary(model: type[BaseModel]) -> str:
    """The first sentence of a model's docstring, on one line."""
    first = " ".join((model.__doc__ or "").strip().split("\n\n")[0].split())
    end = first.find(". ")
    return first if end < 0 else first[:end + 1]


def _nested_model(annotation: Any) -> type[BaseModel] | None:
    """The model a field holds, alone or as `Model | None`; None for anything else."""
    options = get_args(annotation) if get_origin(annotation) in (Union, UnionType) else (
        annotation,)
    rest = [o for o in options if o is not type(None)]
    if len(rest) == 1 and isinstance(rest[0], type) and issubclass(rest[0], BaseModel):
        return rest[0]
    return None


@functools.cache
def _properties(model: type[BaseModel]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A model's JSON Schema properties and definitions."""
    schema = model.model_json_schema()
    return schema.get("properties", {}), schema.get("$defs", {})


def _dump(value: Any) -> Any:
    """A default as the JSON a user would write (models, in lists too, as objects)."""
    return to_jsonable_python(value, fallback=str)


def _item_model(annotation: Any) -> type[BaseModel] | None:
    """The model each item of a `list[Model]` (or `list[Model] | None`) field holds."""
    options = get_args(annotation) if get_origin(annotation) in (Union, UnionType) else (
        annotation,)
    for option in options:
        if get_origin(option) is list and (args := get_args(option)):
            return _nested_model(args[0])
    return None


def params(model: type[BaseModel], prefix: str = "",
           defaults: dict[str, Any] | None = None) -> list[Param]:
    """Every leaf parameter of `model`, nested models flattened to dotted names; a default
    comes from the enclosing model's default where it has one (goal.pose of an es_primitive)."""
    props, _ = _properties(model)
    out: list[Param] = []
    for name, field in model.model_fields.items():
        if not prefix and name == "kind":
            continue
        dotted = f"{prefix}{name}"
        required = field.is_required() and not (defaults and name in defaults)
        default = (defaults[name] if defaults and name in defaults
                   else None if required else _dump(field.get_default(call_default_factory=True)))
        sub = _nested_model(field.annotation)
        if sub is not None and default is None and not required:
            out.append(Param(dotted, f"{sub.__name__} or null", False, None, "",
                             field.description or summary(sub)))
        if sub is not None:
            out += params(sub, f"{dotted}.", default if isinstance(default, dict) else None)
            continue
        text = field.description or ""
        out.append(Param(dotted, describe_type(props.get(name, {}), _properties(model)[1]),
                         required, default, _units(name, text), text,
                         _item_model(field.annotation)))
    return out


def names(model: type[BaseModel]) -> set[str]:
    """Every dotted name a `--param` may set: the leaves and the nested models above them."""
    out: set[str] = set()
    for p in params(model):
        parts = p.name.split(".")
        out.update(".".join(parts[:i]) for i in range(1, len(parts) + 1))
    return out


def closest(name: str, candidates: set[str] | list[str]) -> str | None:
    """The candidate nearest `name` (difflib's ratio >= 0.6), if any."""
    found = difflib.get_close_matches(name, sorted(candidates), n=1)
    return found[0] if found else None


def _units(name: str, description: str) -> str:
    for suffix, unit in _UNIT_SUFFIXES.items():
        if name.endswith(suffix):
            return unit
    found = _UNIT_IN_TEXT.search(description)
    return found.group(1) if found else ""


def _resolve(node: dict[str, Any], defs: dict[str, Any]) -> dict[str, Any]:
    while "$ref" in node:
        node = defs.get(node["$ref"].rsplit("/", 1)[-1], {})
    return node


def _range(node: dict[str, Any]) -> str:
    """`[0, 1)` style bounds of a number's schema (pydantic writes gt/le inside anyOf)."""
    lo = next(((k, node[k]) for k in ("minimum", "exclusiveMinimum", "ge", "gt") if k in node),
              None)
    hi = next(((k, node[k]) for k in ("maximum", "exclusiveMaximum", "le", "lt") if k in node),
              None)
    if lo is None and hi is None:
        return ""
    left = "(" if lo is None or lo[0] in ("exclusiveMinimum", "gt") else "["
    right = ")" if hi is None or hi[0] in ("exclusiveMaximum", "lt") else "]"
    return f" {left}{'-inf' if lo is None else lo[1]}, {'inf' if hi is None else hi[1]}{right}"


def describe_type(node: dict[str, Any], defs: dict[str, Any]) -> str:
    """A short type text from a JSON Schema node: `number (0, 1]`, `3 numbers`, `box|cylinder`."""
    if "$ref" in node:
        return node["$ref"].rsplit("/", 1)[-1]
    if "const" in node:
        return json.dumps(node["const"])
    if "enum" in node:
        return "|".join(str(v) for v in node["enum"])
    options = node.get("anyOf") or node.get("oneOf")
    if options:
        return " or ".join(describe_type(o, defs) for o in options)
    kind = node.get("type", "any")
    if kind == "array":
        fixed = node.get("prefixItems")
        if fixed:
            each = {describe_type(i, defs) for i in fixed}
            return (f"{len(fixed)} {each.pop()}s" if len(each) == 1
                    else "[" + ", ".join(describe_type(i, defs) for i in fixed) + "]")
        return f"list of {describe_type(node.get('items', {}), defs)}"
    if kind in ("number", "integer"):
        return kind + _range(node)
    return str(kind)


@functools.cache
def _schema(target: Any) -> dict[str, Any] | None:
    """The JSON Schema of a model class or TypeAdapter (None where it has none)."""
    try:
        adapter = target if isinstance(target, TypeAdapter) else TypeAdapter(target)
        return adapter.json_schema()
    except (PydanticInvalidForJsonSchema, PydanticUserError, TypeError):
        return None


def _child(node: dict[str, Any], part: str | int, defs: dict[str, Any]) -> dict[str, Any] | None:
    """The schema one step down a validation error's location (a field, an index, a tag)."""
    node = _resolve(node, defs)
    mapping = node.get("discriminator", {}).get("mapping", {})
    if part in mapping:
        return {"$ref": mapping[part]}
    if isinstance(part, str) and part in node.get("properties", {}):
        return node["properties"][part]
    if isinstance(part, int):
        fixed = node.get("prefixItems", [])
        return fixed[part] if part < len(fixed) else node.get("items")
    for option in node.get("anyOf", []):
        found = _child(option, part, defs)
        if found is not None:
            return found
    extra = node.get("additionalProperties")
    return extra if isinstance(extra, dict) else None


def _fields(node: dict[str, Any], defs: dict[str, Any]) -> set[str]:
    """The field names an object schema allows (of every option of a union)."""
    node = _resolve(node, defs)
    out = set(node.get("properties", {}))
    for option in node.get("anyOf", []):
        out |= _fields(option, defs)
    return out


def suggest(target: Any, loc: tuple[str | int, ...]) -> str | None:
    """For an unknown field at `loc` of `target`, the valid sibling nearest its name, as a full
    dotted location (`es_primitive.goal.pos` -> `es_primitive.goal.pose`)."""
    schema = _schema(target)
    if schema is None or not loc:
        return None
    defs = schema.get("$defs", {})
    node: dict[str, Any] | None = schema
    for part in loc[:-1]:
        node = _child(node, part, defs) if node is not None else None
    if node is None:
        return None
    near = closest(str(loc[-1]), _fields(node, defs))
    return ".".join([*(str(p) for p in loc[:-1]), near]) if near else None
