"""``index.jsonl`` (``facemanifold dataset``): one JSON object per line, one line per finished
attempt at an item; the reader, the appending writer and the typed :class:`ItemRecord`.

A line is appended (one ``write``, flushed and fsynced) only after the item's outputs are
complete, so a run killed at any moment leaves every line it wrote true. A line counts
only once its newline is on disk: the reader ignores a torn last line, and the writer cuts
it off before appending. An item may have several lines (a failure, then a retry); the
last one is its state (:func:`latest`).

Fields of a line:

==========  ==============================================================================
``k``        item number (int >= 0)
``name``     the item's scene name (``<dataset name>_<k:06d>``)
``seed``     the item's scene seed
``status``   ``"done"`` or ``"failed"``
``params``   the drawn parameters: the item's scene spec as a table (as in its spec.toml)
``draw``     what was drawn besides: ``trajectory``, ``expressions`` (events: kind, values,
             key frames), ``occluder`` (bool)
``outputs``  files written, relative to the dataset folder (empty when failed)
``gt_only``  rendered without video (``--gt-only``)
``seconds``  wall time of the attempt (s), null when it never ran
``error``    the failure's reason (its first line; a crashed render adds the renderer's
             last output lines), null when done
``worker``   where it ran (Dask worker address), null when it never ran
``render``   the renderer's figures when done: ``frames``, ``quality``, ``samples``,
             ``s_per_frame`` (path tracing), ``blender_s``, ``peak_rss_mb``
``finished`` ISO 8601 time the line was written
==========  ==============================================================================
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from facemanifold.errors import FileFormatError

STATUSES = ("done", "failed")
_REQUIRED = {"k": int, "name": str, "seed": int, "status": str, "params": dict}


@dataclass(frozen=True)
class ItemRecord:
    k: int
    name: str
    seed: int
    status: str
    params: dict
    draw: dict = field(default_factory=dict)
    outputs: tuple[str, ...] = ()
    gt_only: bool = False
    seconds: float | None = None
    error: str | None = None
    worker: str | None = None
    render: dict = field(default_factory=dict)
    finished: str = ""

    @property
    def done(self) -> bool:
        return self.status == "done"

    def to_dict(self) -> dict:
        d = asdict(self)
        d["outputs"] = list(self.outputs)
        return d

    @classmethod
    def from_dict(cls, d: dict, where: str = "record") -> ItemRecord:
        if not isinstance(d, dict):
            raise FileFormatError(f"{where}: not a JSON object")
        for key, typ in _REQUIRED.items():
            v = d.get(key)
            if not isinstance(v, typ) or (typ is int and isinstance(v, bool)):
                raise FileFormatError(f"{where}: {key!r} missing or not {typ.__name__}")
        if d["status"] not in STATUSES:
            raise FileFormatError(f"{where}: status must be one of {list(STATUSES)}, "
                                  f"got {d['status']!r}")
        outputs = d.get("outputs", [])
        if not isinstance(outputs, list) or not all(isinstance(o, str) for o in outputs):
            raise FileFormatError(f"{where}: 'outputs' must be a list of paths")
        known = {f for f in cls.__dataclass_fields__}
        kw = {k: v for k, v in d.items() if k in known}
        kw["outputs"] = tuple(outputs)
        return cls(**kw)


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def read_index(path: str | os.PathLike) -> list[ItemRecord]:
    """Every complete line of ``path`` in file order ([] when the file does not exist); a
    torn last line (no newline) is ignored. Raises FileFormatError naming the line."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        return []
    except OSError as exc:
        raise FileFormatError(f"{path}: cannot read ({exc})") from None
    complete = data[: data.rfind(b"\n") + 1]
    out = []
    for i, raw in enumerate(complete.splitlines(), 1):
        if not raw.strip():
            continue
        where = f"{path.name} line {i}"
        try:
            d = json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise FileFormatError(f"{where}: not JSON ({exc})") from None
        out.append(ItemRecord.from_dict(d, where))
    return out


def latest(records: list[ItemRecord]) -> dict[int, ItemRecord]:
    """{k: the item's last record}."""
    return {r.k: r for r in records}


class IndexWriter:
    """Appends records to ``index.jsonl``; each :meth:`append` is on disk when it returns.

    Opening cuts off a torn last line (left by a run killed mid-write)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        new = not self.path.exists()
        self._fh = open(self.path, "ab")
        try:
            self._repair()
            if new:
                _fsync_dir(self.path.parent)
        except BaseException:
            self._fh.close()
            raise

    def _repair(self) -> None:
        size = self._fh.seek(0, os.SEEK_END)
        if size == 0:
            return
        with open(self.path, "rb") as fh:
            data = fh.read()
        keep = data.rfind(b"\n") + 1
        if keep != size:
            self._fh.truncate(keep)
            os.fsync(self._fh.fileno())

    def append(self, record: ItemRecord) -> None:
        d = record.to_dict()
        if not d.get("finished"):
            d["finished"] = _now()
        line = json.dumps(d, allow_nan=False, separators=(",", ":")) + "\n"
        self._fh.write(line.encode("utf-8"))
        self._fh.flush()
        os.fsync(self._fh.fileno())

    def close(self) -> None:
        self._fh.close()

    def __enter__(self) -> IndexWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _fsync_dir(path: Path) -> None:
    with contextlib.suppress(OSError):
        fd = os.open(path, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)
