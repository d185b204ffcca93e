"""The demo's settings (``DemoConfig``): the full run's, and ``--quick``'s."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class DemoConfig:
    """Settings of one demo run (stored in the stage markers: a change redoes the stage)."""

    quick: bool = False
    quality: str = "preview"  # video renders; "eval" follows the specs (5 spp, slower)
    resolution: tuple[int, int] | None = None  # None: the specs' own (640x480)
    train_frames: int = 40  # per training sequence
    test_frames: int = 330
    test_alt_frames: int | None = None  # scenes/test_alt.toml's frames; None: its own length
    views_frames: int = 544  # scenes/views.toml's own length; fewer: retimed
    heldout: bool = True
    detector_frames: int = 1000  # at most this many training and views frames, evenly spaced
    noise_px: tuple[float, ...] = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0)
    repeats: int = 10
    per_expression: int = 20
    sigma_factors: tuple[float, ...] = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
    synth_frames: int = 20
    render_workers: int = 2
    dataset_items: int = 6  # items of the small dataset (scenes/datasets/demo.toml)

    @classmethod
    def make(cls, quick: bool, quality: str | None = None) -> DemoConfig:
        if not quick:
            return cls(quality=quality or "preview")
        return cls(quick=True, quality=quality or "preview", resolution=(320, 240),
                   train_frames=12, test_frames=90, test_alt_frames=90, views_frames=80, heldout=False,
                   detector_frames=150, noise_px=(1.0, 3.0, 5.0), repeats=3, per_expression=6,
                   sigma_factors=(), synth_frames=10, dataset_items=4)

    @property
    def width_px(self) -> int | None:
        """The videos' width when not the specs' own (``None``: 640)."""
        return None if self.resolution is None else self.resolution[0]

    def key(self) -> dict:
        return json.loads(json.dumps(asdict(self)))
