"""``index.jsonl``: records round-trip, a torn last line is ignored and cut off before the
next append, a bad line elsewhere names its line, the last record of an item wins."""

from __future__ import annotations

import json

import pytest

from facemanifold.errors import FileFormatError
from facemanifold.io.dataset_index import IndexWriter, ItemRecord, latest, read_index


def _rec(k: int, status: str = "done", **kw) -> ItemRecord:
    return ItemRecord(k=k, name=f"d_{k:06d}", seed=100 + k, status=status,
                      params={"frames": 3, "pose": [{"frame": 0, "yaw": 1.5}]},
                      draw={"trajectory": "stops"}, outputs=(f"items/{k:06d}/groundtruth.json",),
                      seconds=1.25, error=None if status == "done" else "boom", **kw)


def test_records_round_trip_and_the_last_one_wins(tmp_path):
    path = tmp_path / "index.jsonl"
    assert read_index(path) == []
    with IndexWriter(path) as w:
        w.append(_rec(0, "failed"))
        w.append(_rec(1))
        w.append(_rec(0))
    recs = read_index(path)
    assert [(r.k, r.status) for r in recs] == [(0, "failed"), (1, "done"), (0, "done")]
    assert recs[1].params == _rec(1).params and recs[1].outputs == _rec(1).outputs
    assert recs[1].finished  # stamped when written
    last = latest(recs)
    assert last[0].done and last[1].done and last[0].error is None
    # each line is one JSON object a plain reader can take
    lines = path.read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[0])["status"] == "failed"


def test_a_torn_last_line_is_ignored_and_cut_before_the_next_append(tmp_path):
    path = tmp_path / "index.jsonl"
    with IndexWriter(path) as w:
        w.append(_rec(0))
    whole = path.read_bytes()
    line = json.dumps(_rec(1).to_dict()).encode()
    for cut in (1, len(line) // 2, len(line)):  # any prefix of a line, even all but "\n"
        path.write_bytes(whole + line[:cut])
        assert [r.k for r in read_index(path)] == [0]
    with IndexWriter(path) as w:
        w.append(_rec(2))
    assert [r.k for r in read_index(path)] == [0, 2]
    assert path.read_bytes().endswith(b"\n") and path.read_bytes().count(b"\n") == 2


@pytest.mark.parametrize("bad, message", [
    (b"not json\n", "line 2: not JSON"),
    (b'{"k": 1}\n', "line 2: 'name' missing"),
    (b'{"k": true, "name": "a", "seed": 1, "status": "done", "params": {}}\n', "line 2: 'k'"),
    (b'{"k": 1, "name": "a", "seed": 1, "status": "half", "params": {}}\n', "line 2: status"),
])
def test_a_bad_complete_line_names_its_line(tmp_path, bad, message):
    path = tmp_path / "index.jsonl"
    with IndexWriter(path) as w:
        w.append(_rec(0))
    path.write_bytes(path.read_bytes() + bad + path.read_bytes())
    with pytest.raises(FileFormatError, match=message):
        read_index(path)
