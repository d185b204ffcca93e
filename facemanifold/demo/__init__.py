"""The end-to-end demo (``facemanifold demo``).

Renders the training, head-motion and test sequences (``scenes/test.toml`` and
``scenes/test_alt.toml``), learns the model (Table 1), runs the denoising (Figure 7) and
recognition evaluations, trains the detectors, tracks both test videos and scores them,
synthesises a blink (Figure 11), and writes ``report.html`` and ``metrics.json``. Modules:

- ``config``: :class:`DemoConfig`, the full run's and ``--quick``'s settings;
- ``scenes``: the demo's scene specs, authored from the shipped ones in ``scenes/``;
- ``stages``: the stage table ``STAGES`` (each stage's work, outputs and dependencies;
  its docstring says how to add one);
- ``stage_cache``: reuse of finished stages (resume, ``--force``, invalidation);
- ``job``: :class:`Demo`, which runs the table, and :func:`run_demo`;
- ``metrics``: ``metrics.json`` and the checks against ``facemanifold.targets``;
- ``report``: ``report.html``, its sections declared per stage;
- ``tracked_sheet``: the tracked-frames contact sheet.

``--quick`` renders smaller (320x240) and shorter: the eight training specs
time-compressed into one frontal sequence (one Blender start instead of eight; the
blocks are split back into the eight expressions' samples), the head-motion sequence
and both test clips retimed to fewer frames, no separate held-out renders (the test
clip's ground truth is the held-out set) and a lighter denoising protocol. Videos
render at ``preview`` quality by default (``--quality eval`` follows the specs).
"""

from facemanifold.demo.config import DemoConfig
from facemanifold.demo.job import Demo, run_demo
from facemanifold.demo.stages import STAGES

__all__ = ["STAGES", "Demo", "DemoConfig", "run_demo"]
