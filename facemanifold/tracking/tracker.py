"""The tracking loop of the paper's Algorithm 3.

Per frame (:meth:`Tracker.step`)::

    propagate:  theta <- rigid head tracker (LK-propagated landmarks + robust eq. 10)
                u~    <- Lucas-Kanade positions (FB-checked), reprojections where LK failed
                (first frame, or after a loss: initialise from pixels instead)
    refine:     repeat
                    u^  <- landmark detectors searched around u~ (upper lids: the eyelid
                           regressor)
                    X~  <- back-project u^ onto the neutral mesh posed by theta, minus S0
                    X^, P(c|X~, L), L <- prior.infer(X~)          (Algorithm 2, eqs. 9, 11)
                    (ray-aware: X~'s component along each camera ray <- X^'s, infer again)
                    theta <- eq. 10 with P_i = S0 + X^ and p_i = u^ (robust LM, visibility
                             weights)
                    u~  <- projection of S0 + X^ under theta
                until the landmarks move less than ``converge_px``
    judge:      loss of track when few detections agree with the fitted shape, the
                detectors' responses are flat, or the face leaves the image
    result:     pose, 2-D and 3-D landmarks, posteriors, L and activations (FrameResult)

Ray-aware inference: a detection fixes its landmark only up to a slide along the camera
ray; the back-projection takes the depth from the NEUTRAL mesh, so a deformation's motion
along the ray (lips pushed out, lids closing over the eyeball, brows at a yawed view)
becomes an offset of several mm along the ray, and Algorithm 2's Euclidean residual then
prefers the neutral end of every manifold. Replacing only the unobservable component by
the model's own estimate and projecting again is alternating projection between the
observation lines and the manifolds: the residual is measured only along the directions
the camera sees. The prior also gets the observation noise (``noise_mm``, from the
detectors' calibrated error at the head's depth).

Eyelids: the upper-lid detectors stay at the open-lid position (the crease above looks
like an open lid); when the detectors carry an eyelid regressor
(:meth:`facemanifold.tracking.detectors.LandmarkDetectors.fit`), it places each upper lid
across the eye axis. Those points feed the inference but get ``lid_pose_weight`` in
eq. 10.

Loss of track: when few detections agree with the fitted shape (``agreement`` below
``min_agreement``) or the face leaves the image, the frame is flagged (success = 0) and
the next frame re-initialises from pixels (:mod:`facemanifold.tracking.initialise`).

The prior is any :class:`facemanifold.manifold.prior.Prior` (default :class:`NoPrior`).

References
----------
Liao & Medioni, CVPR 2008, section 4, eqs. 10-11, Algorithm 3.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import project_head, rotation_to_euler, rotation_to_rodrigues
from facemanifold.manifold.baselines import PerExpressionPCA
from facemanifold.manifold.groups import GroupedPrior
from facemanifold.manifold.model import ExpressionModel
from facemanifold.manifold.prior import Inference, NoPrior, Prior
from facemanifold.tracking.backproject import FaceSurface
from facemanifold.tracking.detectors import (
    DEFAULT_PRIOR_SIGMA,
    DEFAULT_SEARCH_SCALE,
    Detections,
    LandmarkDetectors,
    default_search_radius,
    lid_indices,
    predict_lids,
)
from facemanifold.tracking.initialise import agreement, initialise
from facemanifold.tracking.optical_flow import to_gray, track_points
from facemanifold.tracking.pose import estimate_pose, visibility_weights


@dataclass
class TrackerConfig:
    """Settings of :class:`Tracker` (image pixels unless noted; canonical px are the
    detectors' normalised frame)."""

    #: Lucas-Kanade: forward-backward error (px) above which a point is rejected
    fb_threshold: float = 1.0
    #: Lucas-Kanade window side (px) and pyramid levels
    lk_win: int = 21
    lk_levels: int = 3
    #: Algorithm-3 iterations per frame (at least 1)
    max_iter: int = 2
    #: Algorithm 3 stops when no landmark moved more than this (px)
    converge_px: float = 0.5
    #: detector search half-window over the detectors' train radius
    search_scale: float = DEFAULT_SEARCH_SCALE
    #: Gaussian preference (canonical px) of the detectors for positions near the prediction
    prior_sigma: float | None = DEFAULT_PRIOR_SIGMA
    #: loss of track below this share of visible detections within ``agreement_px``
    #: (canonical px) of the fitted shape's projection
    min_agreement: float = 0.5
    agreement_px: float = 3.0
    #: loss of track when the detectors' median peak-to-sidelobe ratio falls below this
    #: factor times their calibrated threshold (``LandmarkDetectors.psr_threshold_``)
    psr_margin: float = 0.9
    #: loss of track with fewer visible landmarks
    min_visible: int = 10
    #: robust loss of eq. 10 ('tukey' or 'huber') and the least robust scale (px)
    loss: str = "tukey"
    min_scale_px: float = 0.7
    #: LM iterations of eq. 10 (warm-started from the last estimate)
    pose_iter: int = 6
    #: weight of the neutral-shape anchor of eq. 10 (0: none): a copy of the correspondences
    #: with the neutral shape S0, down-weighted by this, keeps the rigid motion from
    #: following the deformation
    anchor: float = 0.1
    #: observation noise (mm per coordinate) passed to ``prior.infer(..., noise_mm=)``: a
    #: number, 'auto' (the detectors' calibrated median landmark error, in image pixels,
    #: scaled to mm at the head's depth) or None (the prior's own)
    noise_mm: float | str | None = "auto"
    #: alternations of the ray-aware inference (module docstring); 0: the plain X~ of the
    #: paper. The first inference of each Algorithm-3 iteration after the first is seeded
    #: with the previous iteration's shape along the rays
    ray_iter: int = 1
    #: weight in eq. 10 of the regressor-placed upper lids (relative to a detection)
    lid_pose_weight: float = 0.0
    #: explain each frame by one face expression plus one eye action (closing, blinks):
    #: an :class:`~facemanifold.manifold.model.ExpressionModel` or
    #: :class:`~facemanifold.manifold.baselines.PerExpressionPCA` prior is wrapped in
    #: :class:`~facemanifold.manifold.groups.GroupedPrior`; other priors are used as given
    expression_groups: bool = True

    def detector_search_radius(self, train_radius: int) -> int:
        """Detector search half-window (canonical px): ``search_scale`` x the detectors'
        ``train_radius``."""
        return default_search_radius(train_radius, self.search_scale)


@dataclass
class FrameResult:
    """One frame's output. Poses map head to camera (mm, radians/degrees)."""

    index: int
    success: bool
    confidence: float
    R: np.ndarray = field(default_factory=lambda: np.full((3, 3), np.nan))
    t: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    landmarks_2d: np.ndarray = field(default_factory=lambda: np.full((42, 2), np.nan))
    landmarks_3d_camera: np.ndarray = field(default_factory=lambda: np.full((42, 3), np.nan))
    shape_head: np.ndarray = field(default_factory=lambda: np.full((42, 3), np.nan))
    posterior: np.ndarray = field(default_factory=lambda: np.full(8, np.nan))
    L: np.ndarray = field(default_factory=lambda: np.full(8, np.nan))
    L_scaled: np.ndarray = field(default_factory=lambda: np.full(8, np.nan))
    #: activation estimate per expression in [0, 1] (the prior's ``Inference.activation``:
    #: the grouped prior's within-group posterior x L_scaled, else posterior x L_scaled)
    activation: np.ndarray = field(default_factory=lambda: np.full(8, np.nan))
    visible: np.ndarray = field(default_factory=lambda: np.zeros(42, bool))
    n_iter: int = 0
    mode: str = "lost"  # 'init', 'track' or 'lost'

    @property
    def rvec(self) -> np.ndarray:
        return rotation_to_rodrigues(self.R) if self.success else np.full(3, np.nan)

    @property
    def euler_deg(self) -> np.ndarray:
        return rotation_to_euler(self.R) if self.success else np.full(3, np.nan)


@dataclass
class _Estimate:
    """A frame's running estimate: pose ``R`` (3, 3), ``t`` (3,) mm; landmark pixels ``u``
    (n, 2); shape ``S`` (n, 3) head frame mm; ``mode`` 'init' or 'track'; after
    :meth:`Tracker._refine` also the last inference, detections and iteration count."""

    R: np.ndarray
    t: np.ndarray
    u: np.ndarray
    S: np.ndarray
    mode: str
    inference: Inference | None = None
    detections: Detections | None = None
    n_iter: int = 0


class Tracker:
    """Algorithm 3 over a frame stream.

    Parameters
    ----------
    detectors : LandmarkDetectors
        Fitted detectors (same landmark count as the surface).
    surface : FaceSurface
        Neutral face mesh with ``S0`` (the model's neutral shape).
    K : (3, 3) float
        Camera intrinsics.
    prior : facemanifold.manifold.prior.Prior, optional
        Expression prior; default :class:`~facemanifold.manifold.prior.NoPrior`. With
        ``config.expression_groups`` an ``ExpressionModel`` is wrapped in ``GroupedPrior``.
    config : TrackerConfig, optional
    """

    def __init__(self, detectors: LandmarkDetectors, surface: FaceSurface, K: np.ndarray,
                 prior: Prior | None = None, *, config: TrackerConfig | None = None):
        self.detectors = detectors
        self.surface = surface
        self.K = np.asarray(K, dtype=float)
        if self.K.shape != (3, 3):
            raise InputError(f"K must be (3, 3), got {self.K.shape}")
        prior = NoPrior() if prior is None else prior
        if not isinstance(prior, Prior):
            raise InputError("prior must implement facemanifold.manifold.prior.Prior: an "
                             "'expressions' attribute and infer(X_tilde, *, noise_mm=None)")
        if detectors.n_landmarks != surface.n_landmarks:
            raise InputError(f"detectors have {detectors.n_landmarks} landmarks, the model "
                             f"{surface.n_landmarks}")
        self.config = config or TrackerConfig()
        _check_config(self.config)
        if self.config.expression_groups and isinstance(prior, (ExpressionModel,
                                                                 PerExpressionPCA)):
            prior = GroupedPrior(prior)
        self.prior = prior
        self.n_expr = len(prior.expressions)
        # NoPrior's X^ = X~ carries no information about the pose (eq. 10 then uses the
        # rigid neutral shape, robustly) nor about the depth along the rays
        self._no_prior = isinstance(prior, NoPrior)
        #: the detectors' calibrated PSR threshold: the confidence's reference
        self.psr_ref = float(detectors.psr_threshold_)
        self.min_psr = self.config.psr_margin * self.psr_ref
        rel = np.asarray(detectors.reliability_, float)
        # calibrated median detection error (canonical px) per landmark: rel = 1 / (1 + e^2)
        self._det_err_canon = float(np.median(np.sqrt(np.maximum(1.0 / np.clip(rel, 1e-6, 1.0)
                                                                 - 1.0, 0.0))))
        # eq. 10 weights (median sigma / sigma_i)^2 from the detectors' per-landmark residual
        sigma = detectors.landmark_sigma_
        self._noise_w = np.ones(surface.n_landmarks)
        if sigma is not None:
            sigma = np.asarray(sigma, float)
            self._noise_w = (np.median(sigma) / sigma) ** 2
        self.reset()

    def reset(self) -> None:
        self._tracking = False
        self._prev_gray: np.ndarray | None = None
        self._u = None
        self._S = None
        self._R = None
        self._t = None
        self._last_pose = None
        self._index = 0
        self.timings: dict[str, float] = {}
        self.last_psr = 0.0  # median detector PSR of the last frame (loss-of-track test)
        self.last_agreement = 0.0  # detections agreeing with the fitted shape, last frame

    # ------------------------------------------------------------------
    def step(self, frame: np.ndarray) -> FrameResult:
        """Track one BGR (h, w, 3) or gray (h, w) uint8 frame: propagate (or initialise),
        refine (Algorithm 3), judge, result."""
        frame = np.asarray(frame)
        gray = to_gray(frame)
        index = self._index
        self._index += 1
        if self._tracking and self._prev_gray is not None and self._prev_gray.shape == gray.shape:
            est = self._propagate(gray)
        else:
            est = self._initialise(frame)
            if est is None:
                self._tracking = False
                self._prev_gray = gray
                return self._lost(index, 0.0)
        est = self._refine(gray, est)
        success, confidence, visible = self._judge(est, gray.shape)
        self._prev_gray = gray
        if not success:
            self._tracking = False
            return self._lost(index, confidence)
        self._tracking = True
        self._R, self._t, self._S, self._u = est.R, est.t, est.S, est.u
        self._last_pose = (est.R, est.t)
        return self._result(index, est, confidence, visible)

    def _propagate(self, gray: np.ndarray) -> _Estimate:
        """The rigid head tracker: LK from the last frame's landmarks (forward-backward
        checked, visible ones only), eq. 10 on them with the last shape; LK positions where
        LK held, the reprojection elsewhere."""
        cfg = self.config
        tic = time.perf_counter()
        R, t, S = self._R, self._t, self._S
        vis_prev = visibility_weights(self.surface.normals, S, R, t) > 0
        flow = track_points(self._prev_gray, gray, self._u, win_size=cfg.lk_win,
                            max_level=cfg.lk_levels, fb_threshold=cfg.fb_threshold)
        ok = flow.ok & vis_prev
        self._add_time("lk", time.perf_counter() - tic)
        tic = time.perf_counter()
        if ok.sum() >= 6:
            try:
                pose = estimate_pose(S, flow.points, self.K, R0=R, t0=t,
                                     weights=ok.astype(float), loss=cfg.loss,
                                     min_scale=cfg.min_scale_px, max_iter=cfg.pose_iter)
                R, t = pose.R, pose.t
            except InputError:
                pass
        u = project_head(S, R, t, self.K)
        u[ok] = flow.points[ok]
        self._add_time("rigid_pose", time.perf_counter() - tic)
        return _Estimate(R, t, u, S, "track")

    def _initialise(self, frame: np.ndarray) -> _Estimate | None:
        """Pose and landmarks from pixels alone (:func:`initialise`), neutral shape; None
        when no face is found."""
        tic = time.perf_counter()
        init = initialise(frame, self.detectors, self.surface, self.K,
                          prior_pose=self._last_pose, min_psr=self.min_psr)
        self._add_time("initialise", time.perf_counter() - tic)
        if init is None:
            return None
        return _Estimate(init.R, init.t, init.points, self.surface.neutral_shape.copy(), "init")

    def _refine(self, gray: np.ndarray, est: _Estimate) -> _Estimate:
        """The Algorithm-3 loop from ``est``: detect, back-project, infer, eq. 10, reproject,
        until the landmarks move less than ``converge_px`` (at most ``max_iter`` times)."""
        cfg = self.config
        S0 = self.surface.neutral_shape
        n = len(S0)
        R, t, u, S = est.R, est.t, est.u, est.S
        inf = det = None
        n_iter = 0
        yaw, pitch = rotation_to_euler(R)[:2]
        search_radius = cfg.detector_search_radius(self.detectors.train_radius)
        lids = lid_indices() if self.detectors.lid_weights_ is not None else None
        for it in range(1, cfg.max_iter + 1):
            n_iter = it
            tic = time.perf_counter()
            vis = visibility_weights(self.surface.normals, S, R, t)
            det = self.detectors.detect(gray, u, search_radius=search_radius, yaw_deg=yaw,
                                        pitch_deg=pitch, prior_sigma=cfg.prior_sigma,
                                        weights=vis + 1e-3)
            if lids is not None:
                det.points = predict_lids(self.detectors, gray, u, det.points,
                                          weights=vis + 1e-3, yaw_deg=yaw, pitch_deg=pitch,
                                          canonical=(det.canonical, det.warp), corners=u)
            self._add_time("detect", time.perf_counter() - tic)
            tic = time.perf_counter()
            bp = self.surface.backproject(det.points, R, t, self.K, reference=S)
            X_tilde = bp.points - S0
            hidden = vis == 0  # an occluded landmark's detection says nothing: keep its shape
            X_tilde[hidden] = (S - S0)[hidden]
            self._add_time("backproject", time.perf_counter() - tic)
            tic = time.perf_counter()
            inf, X_hat = self._infer(X_tilde, bp.rays, hidden, t, det.canonical_scale,
                                     X_prev=(S - S0) if it > 1 else None)
            S = S0 + X_hat
            self._add_time("prior", time.perf_counter() - tic)
            tic = time.perf_counter()
            w = vis * np.maximum(det.confidence, 0.05) * self._noise_w
            if lids is not None:
                w[lids] *= cfg.lid_pose_weight
            # Eq. 10 with P_i = S0 + X^_i. Because X~ is the back-projection under the current
            # theta, P_i reproduces u^ exactly wherever the prior leaves X~ unchanged, so with
            # a weak (or no) prior the pose would only random-walk. A down-weighted copy of
            # the correspondences with the neutral shape (S0, robustly: deformed landmarks
            # become outliers) anchors the rigid motion, with its own robust scale (group 1)
            # so it keeps pulling while the pose lags. Without a prior: S0 alone.
            P, pp, ww, grp = S, det.points, w, None
            if self._no_prior:
                P = S0
            elif cfg.anchor > 0:
                P = np.concatenate([S, S0])
                pp = np.concatenate([det.points, det.points])
                ww = np.concatenate([w, cfg.anchor * w])
                grp = np.repeat([0, 1], n)
            try:
                pose = estimate_pose(P, pp, self.K, R0=R, t0=t, weights=ww, groups=grp,
                                     loss=cfg.loss, min_scale=cfg.min_scale_px,
                                     max_iter=cfg.pose_iter)
                R, t = pose.R, pose.t
            except InputError:
                break
            u_new = project_head(S, R, t, self.K)
            self._add_time("pose", time.perf_counter() - tic)
            moved = float(np.max(np.linalg.norm(u_new - u, axis=1)))
            u = u_new
            yaw, pitch = rotation_to_euler(R)[:2]
            if moved < cfg.converge_px:
                break
        return _Estimate(R, t, u, S, est.mode, inference=inf, detections=det, n_iter=n_iter)

    def _judge(self, est: _Estimate, image_shape: tuple[int, int]
               ) -> tuple[bool, float, np.ndarray]:
        """Loss-of-track test and confidence of a refined estimate: (success, confidence in
        [0, 1], visibility (n,)). Lost when fewer than ``min_agreement`` of the visible
        detections lie within ``agreement_px`` of the shape's projection, when the median
        PSR of the visible detections is below ``min_psr``, with fewer than
        ``min_visible`` visible landmarks, with a tenth of the landmarks outside the image,
        or with the head behind the camera."""
        cfg = self.config
        H, W = image_shape[:2]
        R, t, u, S, det = est.R, est.t, est.u, est.S, est.detections
        vis = visibility_weights(self.surface.normals, S, R, t)
        score = agreement(det.points, u, vis, cfg.agreement_px / max(det.canonical_scale, 1e-6))
        inside = (u[:, 0] >= 0) & (u[:, 0] <= W - 1) & (u[:, 1] >= 0) & (u[:, 1] <= H - 1)
        psr = float(np.median(det.psr[vis > 0])) if vis.any() else 0.0
        self.last_psr = psr
        self.last_agreement = score
        success = bool(score >= cfg.min_agreement and psr >= self.min_psr
                       and vis.sum() >= cfg.min_visible and inside.mean() >= 0.9 and t[2] > 0)
        conf = float(score * np.sum(det.confidence * vis) / max(vis.sum(), 1.0)) ** 0.5
        conf *= min(psr / (2.0 * max(self.psr_ref, 1e-6)), 1.0)
        return success, conf, vis

    def _lost(self, index: int, confidence: float) -> FrameResult:
        """A lost frame's :class:`FrameResult`: no pose or shape, NaN per expression."""
        nan = np.full(self.n_expr, np.nan)
        return FrameResult(index=index, success=False, confidence=confidence, posterior=nan,
                           L=nan.copy(), L_scaled=nan.copy(), activation=nan.copy(), mode="lost")

    def _result(self, index: int, est: _Estimate, confidence: float,
                visible: np.ndarray) -> FrameResult:
        """A tracked frame's :class:`FrameResult` from its refined estimate."""
        inf, R, t, S = est.inference, est.R, est.t, est.S

        def vec(a) -> np.ndarray:
            return np.asarray(a, float).ravel()

        return FrameResult(
            index=index, success=True, confidence=confidence, R=R, t=t, landmarks_2d=est.u,
            landmarks_3d_camera=S @ R.T + t, shape_head=S, posterior=vec(inf.posterior),
            L=vec(inf.L), L_scaled=vec(inf.L_scaled), activation=vec(inf.activation),
            visible=visible > 0, n_iter=est.n_iter, mode=est.mode,
        )

    def noise_for(self, t: np.ndarray, canonical_scale: float) -> float | None:
        """Observation noise (mm) for ``prior.infer``: see ``TrackerConfig.noise_mm``."""
        cfg = self.config.noise_mm
        if cfg is None or isinstance(cfg, (int, float)):
            return None if cfg is None else float(cfg)
        err_px = self._det_err_canon / max(canonical_scale, 1e-6)
        fx = 0.5 * (self.K[0, 0] + self.K[1, 1])
        return float(max(err_px, 0.5) * float(np.linalg.norm(t)) / fx)

    def _infer(self, X_tilde, rays, hidden, t, canonical_scale, X_prev=None):
        """Ray-aware inference (``TrackerConfig.ray_iter``): returns (inference, X_hat (n, 3)).

        Each visible landmark is known to lie on the line ``S~_i + s d_i`` (``d_i`` its
        camera ray in the head frame, ``rays`` (n, 3) unit rows); its along-ray coordinate
        is taken from the model's last estimate, a hidden landmark is taken from the model
        entirely, and the prior is asked again. This is the least-squares fit of the
        manifolds to the lines, i.e. the residual is measured only along the directions
        the camera observes. ``X_prev`` (this frame's estimate from the previous
        Algorithm-3 iteration) seeds the along-ray coordinates of the first call.
        ``t`` (3,) and ``canonical_scale`` give the observation noise (:meth:`noise_for`).
        """
        n = len(X_tilde)
        noise = self.noise_for(t, canonical_scale)
        ray_aware = not self._no_prior and self.config.ray_iter > 0
        d = rays
        X_cur = X_tilde.copy()
        if ray_aware and X_prev is not None:
            X_cur = X_tilde + d * np.sum((X_prev - X_tilde) * d, axis=1, keepdims=True)
            X_cur[hidden] = X_prev[hidden]
        inf = self.prior.infer(X_cur.ravel(), noise_mm=noise)
        X_hat = np.asarray(inf.X_hat, dtype=float).reshape(n, 3)
        if not ray_aware:
            return inf, X_hat
        for _ in range(self.config.ray_iter):
            X_new = X_tilde + d * np.sum((X_hat - X_tilde) * d, axis=1, keepdims=True)
            X_new[hidden] = X_hat[hidden]
            if np.max(np.abs(X_new - X_cur)) < 0.05:
                break
            X_cur = X_new
            inf = self.prior.infer(X_cur.ravel(), noise_mm=noise)
            X_hat = np.asarray(inf.X_hat, dtype=float).reshape(n, 3)
        return inf, X_hat

    def _add_time(self, stage: str, dt: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + dt

    def track(self, frames) -> list[FrameResult]:
        """Track an iterable of frames; returns one result per frame."""
        return [self.step(f) for f in frames]


def _check_config(cfg: TrackerConfig) -> None:
    if cfg.max_iter < 1:
        raise InputError(f"max_iter must be >= 1, got {cfg.max_iter}")
    if not (cfg.noise_mm is None or isinstance(cfg.noise_mm, (int, float))
            or cfg.noise_mm == "auto"):
        raise InputError(f"noise_mm must be a number, 'auto' or None, got {cfg.noise_mm!r}")
