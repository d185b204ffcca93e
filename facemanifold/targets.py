"""Every target a result is checked against, in one table, with where it comes from.

A :class:`Target` is ``measured <comparator> value`` (``value`` in ``unit``); ``source``
is ``"paper"`` (Liao & Medioni, CVPR 2008: ``reference`` names its table, figure or
section) or ``"project"`` (this project's own target: ``reference`` says what, if
anything, the paper reports on the same quantity). The evaluations decide pass or miss
with :meth:`Target.met`, the demo's checks and its report's prose read the same rows.

Pixel targets with ``per_640px`` are stated for a 640-pixel-wide video (the paper's
640 x 480 evaluation image) and scale with the video's width.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass

_COMPARE = {">=": operator.ge, "<=": operator.le, "==": operator.eq}
REFERENCE_WIDTH_PX = 640


@dataclass(frozen=True)
class Target:
    name: str                 # key, e.g. "landmarks_2d_mean_px"
    group: str                # the demo's check group: "Table 1", "Figure 7", ...
    label: str                # the check as the report words it ("{}": expression or eye)
    comparator: str           # ">=", "<=" or "=="
    value: float | bool
    unit: str                 # "%", "share" (0-1, shown as %), "px", "deg", "frames", ...
    source: str               # "paper" or "project"
    reference: str            # paper: its table/figure/section; project: what the paper says
    per_640px: bool = False   # a pixel target stated at 640 px wide
    digits: str = "g"         # format of the value in the target text

    def threshold(self, width_px: int | None = None) -> float | bool:
        """The value, scaled to a ``width_px``-wide video when ``per_640px``."""
        if self.per_640px and width_px is not None and width_px != REFERENCE_WIDTH_PX:
            return self.value * (width_px / REFERENCE_WIDTH_PX)
        return self.value

    def met(self, measured, width_px: int | None = None) -> bool:
        """``measured <comparator> threshold`` (NaN never meets a target)."""
        return bool(_COMPARE[self.comparator](measured, self.threshold(width_px)))

    def shown(self, width_px: int | None = None) -> str:
        """The threshold as text, e.g. ``"1.5"``, ``"25 %"``, ``"yes"``."""
        v = self.threshold(width_px)
        if isinstance(v, bool):
            return "yes" if v else "no"
        if self.unit == "share":
            return f"{100 * v:.0f} %"
        return format(v, self.digits) + (" %" if self.unit == "%" else "")

    def text(self, width_px: int | None = None) -> str:
        """The target as the checks list shows it, e.g. ``"<= 1.5"``, ``">= 25 %"``."""
        if isinstance(self.value, bool):
            return self.shown(width_px)
        return f"{self.comparator} {self.shown(width_px)}"

    def attribution(self) -> str:
        """Where the target comes from, in words."""
        if self.source == "paper":
            return f"paper, {self.reference}"
        return "project" + (f"; {self.reference}" if self.reference else "")


TARGETS: tuple[Target, ...] = (
    Target("percent_1d", "Table 1", "{}: % samples 1-D", ">=", 90.0, "%", "project",
           "the paper's Table 1 finds 85.3-95.3 %", digits=".0f"),
    Target("tv_best_from_second_level", "Figure 7",
           "Tensor Voting best on every metric from the 2nd noise level, against the paper's "
           "PCA variants", "==", True, "",
           "paper", "Figure 7, section 5.1"),
    Target("highest_level_reduction_vs_best_pca", "Figure 7",
           "mean error below the best of the paper's PCA variants at the highest noise", ">=",
           0.25, "share", "project", "the paper: the gain is largest at high noise, section 5.1"),
    Target("tv_best_vs_validated_linear", "Figure 7",
           "Tensor Voting best on every metric from the 2nd noise level, against the validated "
           "linear priors (SPCA, PCA per expression)", "==", True, "", "project",
           "the paper compares with PCA at fixed 75-90 % energy only"),
    Target("recognition_accuracy", "Recognition",
           "expression recognised from true held-out shapes", ">=", 0.95, "", "project", ""),
    Target("recognition_spearman", "Recognition",
           "Spearman rho, manifold coordinate vs true activation: {}", ">=", 0.98, "", "project",
           "the paper: L represents the activation level, Figures 9-10"),
    Target("landmarks_2d_mean_px", "Tracking", "2-D landmark error, mean (px)", "<=", 1.5, "px",
           "project", "", per_640px=True, digits=".2f"),
    Target("landmarks_2d_p95_px", "Tracking", "2-D landmark error, 95th percentile (px)", "<=",
           4.0, "px", "project", "", per_640px=True, digits=".2f"),
    Target("lost_frames", "Tracking", "lost frames", "<=", 0, "frames", "project", ""),
    Target("rotation_mean_deg", "Tracking", "head rotation error, mean (deg)", "<=", 1.5, "deg",
           "project", ""),
    Target("expression_accuracy", "Tracking",
           "expression recognised (frames with a clear expression)", ">=", 0.90, "", "project",
           "", digits=".2f"),
    Target("activation_pearson", "Tracking", "Pearson r, estimated vs true activation: {}", ">=",
           0.95, "", "project", "the paper: L represents the activation level, Figures 9-10",
           digits=".2f"),
    Target("expression_accuracy_all_frames", "Tracking",
           "expression per frame, all frames (nine classes with neutral; lost frames wrong)",
           ">=", 0.90, "", "project", "", digits=".2f"),
    Target("activation_pearson_graded", "Tracking",
           "Pearson r, estimated vs true activation where it is on (>= 0.2): {}", ">=", 0.90,
           "", "project", "graded activations: an on/off detector scores low here",
           digits=".2f"),
    Target("activation_mae_graded", "Tracking",
           "mean |estimated - true activation| where an expression is on (>= 0.2)", "<=", 0.10,
           "", "project", "", digits=".2f"),
    Target("blink_f1", "Tracking", "blink F1, {} eye", ">=", 0.95, "", "project", "",
           digits=".2f"),
    Target("tracking_fps", "Tracking", "speed (frames/s, this machine, shared CPU)", ">=", 30.0,
           "frames/s", "project", "real time: the paper's tracker runs near 1 fps and names "
           "real time as its aim, section 4"),
    Target("benchmark_nme_ratio", "Benchmark",
           "our landmark NME / the best peer's (dlib, MediaPipe; common points): {}", "<=",
           1 / 3, "", "project", "the paper compares with no other tracker", digits=".2f"),
    Target("peer_detection_dlib", "Faces", "dlib's HOG detector finds the face (frontal frames)",
           ">=", 0.95, "share", "project", ""),
    Target("peer_detection_mediapipe", "Faces",
           "MediaPipe FaceMesh finds the face (frontal frames)", ">=", 0.99, "share", "project", ""),
    Target("peer_nme_ratio", "Faces", "landmark NME on renders / on real annotated photos: {}",
           "<=", 1.3, "", "project", "", digits=".1f"),
    Target("identities_distinct", "Faces",
           "different identities: dlib descriptor distance > 0.6 (share of pairs)", ">=", 0.95,
           "share", "project", "0.6 is dlib's same-person threshold"),
    Target("identity_consistent", "Faces",
           "one identity across poses and expressions: distance < 0.6 (share of pairs)", ">=",
           0.95, "share", "project", "0.6 is dlib's same-person threshold"),
    Target("identities_measured", "Faces", "identities measured", ">=", 50, "identities",
           "project", ""),
)

#: dlib's same-person threshold: face descriptors closer than this are one person.
SAME_PERSON_DISTANCE = 0.6

_BY_NAME = {t.name: t for t in TARGETS}


def target(name: str) -> Target:
    """The row called ``name`` (KeyError names the known rows)."""
    try:
        return _BY_NAME[name]
    except KeyError:
        raise KeyError(f"no target {name!r}; known: {sorted(_BY_NAME)}") from None


def by_group(group: str) -> list[Target]:
    return [t for t in TARGETS if t.group == group]
