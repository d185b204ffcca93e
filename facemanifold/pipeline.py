"""Resumable stages for long jobs (``facemanifold demo``).

A stage is complete when its marker ``DIR/.stages/<name>.json`` exists; the
marker is written atomically *after* every output of the stage, so an
interrupted run never leaves a half-finished stage that a later stage trusts.
``force=True`` redoes every stage.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from facemanifold.io.atomic import write_json


@dataclass
class StageRunner:
    out_dir: Path
    force: bool = False
    timings: dict[str, float] = field(default_factory=dict)
    results: dict[str, Any] = field(default_factory=dict)

    def _marker(self, name: str) -> Path:
        return Path(self.out_dir) / ".stages" / f"{name}.json"

    def is_done(self, name: str) -> bool:
        return not self.force and self._marker(name).is_file()

    def run(self, name: str, fn: Callable[[], Any], *, outputs: list[Path] = ()) -> Any:
        """Run ``fn`` unless stage ``name`` completed before (and its outputs still exist).

        ``fn`` returns a JSON-serialisable summary; it is stored in the marker and
        returned again when the stage is reused.
        """
        marker = self._marker(name)
        if self.is_done(name) and all(Path(p).exists() for p in outputs):
            doc = json.loads(marker.read_text(encoding="utf-8"))
            self.timings[name] = float(doc.get("seconds", 0.0))
            self.results[name] = doc.get("result")
            print(f"[demo] {name}: done before, reusing ({marker.parent.parent})")
            return self.results[name]
        print(f"[demo] {name} ...", flush=True)
        t0 = time.perf_counter()
        result = fn()
        seconds = time.perf_counter() - t0
        write_json(marker, {"stage": name, "seconds": seconds, "result": result})
        self.timings[name] = seconds
        self.results[name] = result
        print(f"[demo] {name}: {seconds:.1f} s", flush=True)
        return result
