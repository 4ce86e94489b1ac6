"""A recorder's files on the bus: `records/list` (the segments it holds of some jobs) and
`records/{recorder}/read` (one bounded chunk of one of them), for dashboards on other machines.

Only what the recorder writes is served: regular files in its `records/` directory named as it
names a job's segments (`services.segments`), never a link, never another path; a bad
name is refused with an `Error` naming the field. The handlers run on zenoh's threads; each reads
at most `schemas.records.CHUNK_BYTES` of one file.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

import zenoh

from bus import DexlabError, payload_of, serve
from schemas.codec import decode
from schemas.errors import Error, ErrorCode
from schemas.keys import Keys
from schemas.records import RecordChunk, RecordFile, RecordRead, RecordsList, RecordsQuery
from services.segments import segments


class RecordsApi:
    """Answers for the recordings in `records` of the recorder instance `recorder`."""

    def __init__(self, records: Path, recorder: str) -> None:
        self.records, self.recorder = records, recorder

    def serve(self, session: zenoh.Session, keys: Keys) -> list[zenoh.Queryable]:
        """Declare both queryables; undeclare them with the recorder's other declarations."""
        return [serve(session, keys.records_list, self.on_list),
                serve(session, keys.records_read(self.recorder), self.on_read)]

    def on_list(self, query: zenoh.Query) -> RecordsList:
        q = decode(RecordsQuery, payload_of(query))
        files = []
        for job_id in dict.fromkeys(q.job_ids):
            for path in segments(job_id, self.records):
                try:
                    st = path.lstat()
                except OSError:  # finished and removed meanwhile
                    continue
                if stat.S_ISREG(st.st_mode):
                    files.append(RecordFile(job_id=job_id, name=path.name, bytes=st.st_size))
        return RecordsList(recorder=self.recorder, files=files)

    def on_read(self, query: zenoh.Query) -> RecordChunk:
        q = decode(RecordRead, payload_of(query))
        names = [p.name for p in segments(q.job_id, self.records)]
        if not names:
            raise _refused(ErrorCode.NOT_FOUND, "job_id",
                           f"recorder {self.recorder} holds no recording of job {q.job_id!r}")
        if q.file not in names:
            raise _refused(ErrorCode.NOT_FOUND, "file", f"{q.file!r} is not one of job "
                           f"{q.job_id!r}'s files on recorder {self.recorder}: {names[:8]}")
        try:
            fd = os.open(self.records / q.file, os.O_RDONLY | os.O_NOFOLLOW)
        except OSError as exc:  # a link, or removed meanwhile
            raise _refused(ErrorCode.NOT_FOUND, "file", f"{q.file!r} cannot be read: "
                           f"{exc.strerror}") from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise _refused(ErrorCode.NOT_FOUND, "file", f"{q.file!r} is no recording")
            if q.offset > st.st_size:
                raise _refused(ErrorCode.INVALID, "offset", f"offset: {q.offset} is past the "
                               f"end of {q.file!r} ({st.st_size} bytes)")
            data = os.pread(fd, min(q.length, st.st_size - q.offset), q.offset)
        finally:
            os.close(fd)
        return RecordChunk(job_id=q.job_id, file=q.file, offset=q.offset, size=st.st_size,
                           data=data)


def _refused(code: ErrorCode, field: str, message: str) -> DexlabError:
    return DexlabError(Error(code=code, field=field, message=message))
