"""The demo's stage cache: a stage's outputs are reused by a later run unless they are
missing, its settings changed or a stage it depends on was redone.

A stage is complete when its marker ``DIR/.stages/<name>.json`` exists; the
marker is written atomically *after* every output of the stage, so an
interrupted run never leaves a half-finished stage that a later stage trusts.
The old marker is removed *before* a stage (re)runs, so a stage interrupted
while it overwrites its outputs is redone next time, never trusted.

A stage is reused when its marker exists, every listed output still exists, the
marker's ``key`` (the stage's settings, e.g. quick or full) equals the current
one, and none of its ``deps`` has been redone since (each marker carries a
unique ``stamp``; a dependent stage records the stamps of its dependencies).
``force=True`` redoes every stage.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
import uuid
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from facemanifold.io.atomic import write_json


def _log(msg: str) -> None:
    """Print above any progress bars (tqdm.write keeps them intact)."""
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        print(msg, flush=True)
    else:
        tqdm.write(msg)


@dataclass
class StageRunner:
    """Runs named stages in ``out_dir`` (markers in ``out_dir/.stages``); records each
    stage's seconds, result, whether it was reused, its stamp and the load average."""

    out_dir: Path
    force: bool = False
    log: Callable[[str], None] = _log
    timings: dict[str, float] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)
    reused: dict[str, bool] = field(default_factory=dict)
    stamps: dict[str, str] = field(default_factory=dict)
    loads: dict[str, float] = field(default_factory=dict)  # 1-min load average at each stage's end

    def _marker(self, name: str) -> Path:
        return Path(self.out_dir) / ".stages" / f"{name}.json"

    def _read(self, name: str) -> dict | None:
        try:
            doc = json.loads(self._marker(name).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return None
        return doc if isinstance(doc, dict) else None

    def stamp(self, name: str) -> str | None:
        """The current stamp of stage ``name`` (from this run or its marker)."""
        if name in self.stamps:
            return self.stamps[name]
        doc = self._read(name)
        return None if doc is None else doc.get("stamp")

    def why_rerun(self, name: str, *, outputs: Iterable[Path] = (), deps: Iterable[str] = (),
                  key: Any = None) -> str | None:
        """None when stage ``name`` can be reused, else the reason it must run."""
        if self.force:
            return "--force"
        doc = self._read(name)
        if doc is None:
            return "not run yet"
        missing = [str(p) for p in outputs if not Path(p).exists()]
        if missing:
            return f"output missing: {missing[0]}"
        if key is not None and doc.get("key") != json.loads(json.dumps(key)):
            return "settings changed"
        recorded = doc.get("deps") or {}
        for d in deps:
            if self.stamp(d) is None or recorded.get(d) != self.stamp(d):
                return f"{d} was redone"
        return None

    def run(self, name: str, fn: Callable[[], Any], *, outputs: Iterable[Path] = (),
            deps: Iterable[str] = (), key: Any = None) -> Any:
        """Run ``fn`` unless stage ``name`` completed before (see the module docstring).

        ``fn`` returns a JSON-serialisable summary; it is stored in the marker and
        returned again when the stage is reused.
        """
        outputs, deps = list(outputs), list(deps)
        marker = self._marker(name)
        reason = self.why_rerun(name, outputs=outputs, deps=deps, key=key)
        if reason is None:
            doc = self._read(name) or {}
            self.timings[name] = float(doc.get("seconds", 0.0))
            self.results[name] = doc.get("result")
            self.stamps[name] = doc.get("stamp")
            self.loads[name] = doc.get("load_1min")
            self.reused[name] = True
            self.log(f"[demo] {name}: done before, reusing")
            return self.results[name]
        with contextlib.suppress(FileNotFoundError):
            marker.unlink()  # an interrupted re-run must not leave the old marker trusted
        self.log(f"[demo] {name} ({reason}) ...")
        t0 = time.perf_counter()
        result = fn()
        seconds = time.perf_counter() - t0
        stamp = uuid.uuid4().hex
        write_json(marker, {"stage": name, "seconds": seconds, "result": result,
                            "stamp": stamp, "key": key,
                            "deps": {d: self.stamp(d) for d in deps},
                            "load_1min": round(os.getloadavg()[0], 2),
                            "finished": time.strftime("%Y-%m-%dT%H:%M:%S")})
        self.timings[name] = seconds
        self.results[name] = result
        self.stamps[name] = stamp
        self.loads[name] = round(os.getloadavg()[0], 2)
        self.reused[name] = False
        self.log(f"[demo] {name}: {seconds:.1f} s")
        return result
