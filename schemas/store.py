"""Primitive store messages: records with provenance, and one query model per store operation."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field, TypeAdapter, field_validator
from pydantic_core import PydanticCustomError

from schemas.base import Wire
from schemas.codec import MAX_PAYLOAD_BYTES
from schemas.dmp import DmpPrimitiveData, DmpRolloutAnswer, DmpRolloutQuery
from schemas.errors import NEWER_DATA, Error
from schemas.es import EsPrimitiveData
from schemas.es_lookup import EsCombineAnswer, EsCombineQuery, EsLookupAnswer, EsLookupQuery
from schemas.novelty import (
    PushPrimitiveData,
    PushPrimitivesAnswer,
    PushPrimitivesQuery,
    ShapeData,
    ShapeMatchAnswer,
    ShapeMatchQuery,
    SomData,
)
from schemas.versions import PRIMITIVE_VERSION, NewerDataError

PrimitiveData = Annotated[EsPrimitiveData | SomData | ShapeData | PushPrimitiveData
                          | DmpPrimitiveData,
                          Field(discriminator="kind")]
LookupQuery = Annotated[EsLookupQuery | EsCombineQuery | ShapeMatchQuery | PushPrimitivesQuery
                        | DmpRolloutQuery,
                        Field(discriminator="method")]
LookupAnswer = Annotated[EsLookupAnswer | EsCombineAnswer | ShapeMatchAnswer
                         | PushPrimitivesAnswer | DmpRolloutAnswer,
                         Field(discriminator="method")]

PRIMITIVE_DATA = TypeAdapter(PrimitiveData)
LOOKUP_QUERY = TypeAdapter(LookupQuery)
LOOKUP_ANSWER = TypeAdapter(LookupAnswer)

MAX_BATCH = 1000
"""The most primitives one `store/put_many`, or queries one `store/lookup_many`, may carry."""
MAX_BATCH_BYTES = 16 * MAX_PAYLOAD_BYTES
"""A batch's payload limit: a full batch of ES primitives is about 1 MiB, so it gets 16."""


class Provenance(Wire):
    """Where a primitive came from: the job, its learner's settings, and when."""

    job_id: str
    job_kind: str
    settings: dict[str, Any] = Field(default_factory=dict)
    created_at: float


class Primitive(Wire):
    """A learned primitive of any kind; `id` is chosen by the writer so a re-put is idempotent."""

    id: str = Field(min_length=1, max_length=200, pattern=r"^[A-Za-z0-9_.:-]+$")
    table: str = Field("default", min_length=1, max_length=100)
    quality: float | None = None
    provenance: Provenance
    data: PrimitiveData
    schema_version: int = Field(PRIMITIVE_VERSION, ge=1, description=(
        "The data version the primitive was written with (schemas.versions); the store "
        "migrates older ones and refuses newer ones."))

    @field_validator("schema_version")
    @classmethod
    def _not_newer(cls, v: int) -> int:
        """Refuse a newer primitive naming both versions (and before any field its layout
        added is called unknown: `Error.from_validation` names this one alone)."""
        if v > PRIMITIVE_VERSION:
            message = str(NewerDataError("this primitive", v, PRIMITIVE_VERSION))
            raise PydanticCustomError(NEWER_DATA, "{message}", {"message": message})
        return v

    @property
    def kind(self) -> str:
        return self.data.kind


class PutReply(Wire):
    id: str
    created: bool


class GetQuery(Wire):
    id: str = Field(min_length=1, max_length=200)


class ListQuery(Wire):
    kind: str | None = None
    table: str | None = None
    job_id: str | None = None
    limit: int = Field(1000, ge=1, le=100_000)


class PrimitiveList(Wire):
    primitives: list[Primitive]


class DeleteQuery(Wire):
    id: str = Field(min_length=1, max_length=200)


class DeleteReply(Wire):
    id: str
    deleted: bool


class PutManyQuery(Wire):
    """Store many primitives in one request and one transaction: all of them, or none."""

    primitives: list[Primitive] = Field(min_length=1, max_length=MAX_BATCH)


class PutManyReply(Wire):
    """The ids stored, in the query's order, and whether each was new."""

    ids: list[str]
    created: list[bool]


class LookupManyQuery(Wire):
    """Many lookups in one round trip; each is answered (or refused) on its own."""

    queries: list[LookupQuery] = Field(min_length=1, max_length=MAX_BATCH)


class LookupManyReply(Wire):
    """One answer per query, in order: its `LookupAnswer`, or the `Error` that query got."""

    answers: list[LookupAnswer | Error]
