"""Every recorder shard's files through the bus and the dashboard, wherever they are written.

A real stack (router, orchestrator, store, a worker; no recorder of its own) and two recorder
shards in this process, each writing to a data directory of its own; a dashboard (its feed and
web app on uvicorn, in this process too) whose own data directory holds no recording. What the
shards wrote shows up on the dashboard and downloads byte for byte, in chunks; each recorder
serves only the files it wrote and names the field of a bad question.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
import uvicorn
import zenoh

from bus import DexlabError, open_session, request, request_all
from bus.shards import Shard
from client import Client
from dexlab.stack import Stack
from schemas.errors import ErrorCode
from schemas.jobs import JobState
from schemas.null import NullJob
from schemas.records import CHUNK_BYTES, RecordChunk, RecordRead, RecordsList, RecordsQuery
from services.dashboard.app import create_app
from services.dashboard.board import Board
from services.dashboard.feed import Feed
from services.recorder import Recorder
from services.recorder_files import wait_recorded
from services.segments import segments
from tests.conftest import free_port
from tests.test_dashboard import get, wait_until

PREFIX = "dexlab/records"
CHUNK = 1000
"""The dashboard's chunk here: every recording takes several reads."""


@dataclass
class Deployment:
    stack: Stack
    session: zenoh.Session
    """The recorders' session (another machine's, as far as the dashboard can tell)."""
    shard_dirs: list[Path]
    """Each recorder shard's `records/` directory, by shard index."""
    url: str
    jobs: dict[str, int]
    """Finished jobs, each with the shard that recorded it."""


@pytest.fixture(scope="module")
def deployment(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Deployment]:
    root = tmp_path_factory.mktemp("records")
    stack = Stack(data_dir=root / "stack", endpoint=f"tcp/127.0.0.1:{free_port()}", workers=1,
                  services_in_process=True, recorders=0, prefix=PREFIX).start()
    session = open_session(stack.endpoint)
    recorders = [Recorder(session, root / f"shard-{i}", stack.keys, shard=Shard(i, 2)).start()
                 for i in range(2)]
    board_session = open_session(stack.endpoint)
    board = Board()
    feed = Feed(board_session, stack.keys, board, root / "stack" / "records",
                chunk_bytes=CHUNK).start()
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(create_app(board, feed, root / "stack" / "records"),
                                           host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, name="dashboard", daemon=True)
    thread.start()
    try:
        wait_until(lambda: server.started, "the dashboard serves")
        wait_until(lambda: len(request_all(board_session, stack.keys.records_list,
                                           RecordsQuery(job_ids=["j-none"]), RecordsList)) == 2,
                   "both recorder shards answer records/list")
        jobs: dict[str, int] = {}
        with Client(connect=stack.endpoint, prefix=PREFIX) as dx:
            while len(set(jobs.values())) < 2:  # a job on each shard, as their ids hash
                assert len(jobs) < 20, "twenty job ids hashed to one shard of two"
                job = dx.submit(NullJob(trials=5))
                assert job.wait(timeout=30).state == JobState.DONE
                jobs[job.id] = Shard.of(job.id, 2)
        dirs = [r.dir for r in recorders]
        for shard, records in enumerate(dirs):
            assert wait_recorded([j for j, s in jobs.items() if s == shard], records)
        yield Deployment(stack, session, dirs, f"http://127.0.0.1:{port}/", jobs)
    finally:
        server.should_exit = True
        thread.join(timeout=10)
        feed.stop()
        for r in recorders:
            r.stop()
        board_session.close()
        session.close()
        stack.stop()


def test_every_shards_recordings_are_listed_and_downloaded_through_the_dashboard(deployment):
    d = deployment
    assert not list((d.stack.data_dir / "records").glob("*.mcap"))  # none of them is local
    for job_id, shard in d.jobs.items():
        (path,) = segments(job_id, d.shard_dirs[shard])
        written = path.read_bytes()

        def listed(job_id: str = job_id, size: int = len(written)) -> list | None:
            files = json.loads(get(f"{d.url}api/state")[2])["records"].get(job_id, [])
            return files if files and files[0]["bytes"] == size else None
        (entry,) = wait_until(listed, f"{job_id}'s finished recording on /api/state")
        assert entry["name"] == path.name and entry["recorder"].startswith(f"{shard}of2-")

        status, headers, body = get(f"{d.url}records/{path.name}")
        assert status == 200 and len(body) > 3 * CHUNK
        assert body == written
        assert headers["content-length"] == str(len(written))
        assert path.name in headers["content-disposition"]
    status, _, body = get(f"{d.url}records/j-nosuchjob00.mcap")
    assert status == 404 and json.loads(body)["error"]["field"] == "name"


def _recorder_of(d: Deployment, shard: int) -> str:
    """The instance id of the recorder shard `shard`, as its `records/list` answer names it."""
    lists = request_all(d.session, d.stack.keys.records_list,
                        RecordsQuery(job_ids=list(d.jobs)), RecordsList)
    (lst,) = [x for x in lists if x.recorder.startswith(f"{shard}of2-")]
    assert {f.job_id for f in lst.files} == {j for j, s in d.jobs.items() if s == shard}
    return lst.recorder


def test_a_recorder_serves_only_files_it_wrote_in_bounded_chunks(deployment):
    d = deployment
    job_id, shard = next(iter(d.jobs.items()))
    other = next(j for j, s in d.jobs.items() if s != shard)
    recorder = _recorder_of(d, shard)
    key = d.stack.keys.records_read(recorder)
    (path,) = segments(job_id, d.shard_dirs[shard])
    written = path.read_bytes()

    parts, offset = [], 0
    while offset < len(written):
        chunk = request(d.session, key, RecordRead(job_id=job_id, file=path.name, offset=offset,
                                                   length=700), RecordChunk)
        assert chunk.size == len(written) and len(chunk.data) == min(700, len(written) - offset)
        parts.append(chunk.data)
        offset += len(chunk.data)
    assert b"".join(parts) == written
    end = request(d.session, key, RecordRead(job_id=job_id, file=path.name,
                                             offset=len(written)), RecordChunk)
    assert end.data == b"" and end.size == len(written)

    outside = d.shard_dirs[shard].parent / "secret.txt"
    outside.write_text("not a recording")
    (d.shard_dirs[shard] / "j-planted.mcap").symlink_to(outside)
    listed = request_all(d.session, d.stack.keys.records_list,
                         RecordsQuery(job_ids=["j-planted", "j-nosuchjob00"]), RecordsList)
    assert [lst.files for lst in listed] == [[], []]

    bad = [({"file": "../secret.txt"}, ErrorCode.INVALID, "file"),
           ({"file": "../../etc/passwd.mcap"}, ErrorCode.INVALID, "file"),
           ({"job_id": "../x"}, ErrorCode.INVALID, "job_id"),
           ({"job_id": "j-nosuchjob00", "file": "j-nosuchjob00.mcap"}, ErrorCode.NOT_FOUND,
            "job_id"),
           ({"file": f"{other}.mcap"}, ErrorCode.NOT_FOUND, "file"),
           ({"job_id": "j-planted", "file": "j-planted.mcap"}, ErrorCode.NOT_FOUND, "file"),
           ({"offset": len(written) + 1}, ErrorCode.INVALID, "offset"),
           ({"length": CHUNK_BYTES + 1}, ErrorCode.INVALID, "length")]
    for change, code, field in bad:
        ask = {"job_id": job_id, "file": path.name, **change}
        with pytest.raises(DexlabError) as err:
            request(d.session, key, ask, RecordChunk)
        assert (err.value.code, err.value.error.field) == (code, field), (change, err.value)
    assert request(d.session, key, RecordRead(job_id=job_id, file=path.name),
                   RecordChunk).data == written  # and it still answers
