"""`dexlab schemas DIR`: write the JSON Schema of every wire model."""

from __future__ import annotations

import json
from pathlib import Path

from pydantic import BaseModel, TypeAdapter

from schemas import errors, jobs, records, store, trials


def models() -> dict[str, type[BaseModel] | TypeAdapter]:
    """Every message that crosses the bus, by name."""
    found: dict[str, type[BaseModel] | TypeAdapter] = {
        "JobSpec": jobs.JOB_SPEC,
        "TrialRequest": trials.TRIAL_REQUEST,
        "TrialResult": trials.TRIAL_RESULT,
        "PrimitiveData": store.PRIMITIVE_DATA,
        "LookupQuery": store.LOOKUP_QUERY,
        "LookupAnswer": store.LOOKUP_ANSWER,
    }
    for module in (errors, jobs, records, store, trials):
        for name, obj in vars(module).items():
            if (isinstance(obj, type) and issubclass(obj, BaseModel) and obj is not BaseModel
                    and obj.__module__ == module.__name__):
                found[name] = obj
    return found


def json_schema(model: type[BaseModel] | TypeAdapter) -> dict:
    """The JSON Schema of a model or adapter; always an object schema for Foxglove."""
    schema = model.json_schema() if isinstance(model, TypeAdapter) else model.model_json_schema()
    schema.setdefault("type", "object")
    return schema


def write_all(directory: Path) -> list[Path]:
    """Write `<Name>.json` for every model into `directory`."""
    directory.mkdir(parents=True, exist_ok=True)
    written = []
    for name, model in sorted(models().items()):
        path = directory / f"{name}.json"
        path.write_text(json.dumps(json_schema(model), indent=2))
        written.append(path)
    return written
