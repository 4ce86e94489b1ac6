"""Primitive store messages: records with provenance, and one query model per store operation."""

from __future__ import annotations

from typing import Annotated, Any

from pydantic import Field, TypeAdapter

from schemas.base import Wire
from schemas.dmp import DmpPrimitiveData, DmpRolloutAnswer, DmpRolloutQuery
from schemas.es import (
    EsCombineAnswer,
    EsCombineQuery,
    EsLookupAnswer,
    EsLookupQuery,
    EsPrimitiveData,
)
from schemas.novelty import (
    PushPrimitiveData,
    PushPrimitivesAnswer,
    PushPrimitivesQuery,
    ShapeData,
    ShapeMatchAnswer,
    ShapeMatchQuery,
    SomData,
)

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
