"""The tracking loop of the paper's Algorithm 3.

Per frame::

    theta   <- rigid head tracker (LK-propagated landmarks + robust eq. 10)
    u~      <- Lucas-Kanade positions (FB-checked), reprojections where LK failed
    repeat
        u^      <- landmark detectors searched around u~ (upper lids: the eyelid regressor)
        X~      <- back-project u^ onto the neutral mesh posed by theta, minus S0
        X^, P(c|X~, L), L <- prior.infer(X~)          (Algorithm 2, eqs. 9 and 11)
        (ray-aware: X~'s component along each camera ray <- X^'s, infer again; a few times)
        theta   <- eq. 10 with P_i = S0 + X^ and p_i = u^ (robust LM, visibility weights)
        u~      <- projection of S0 + X^ under theta
    until the landmarks move less than ``converge_px``

Why the ray-aware step: a detection fixes its landmark only up to a slide along the camera
ray; the back-projection takes the depth from the NEUTRAL mesh, so a deformation's motion
along the ray (lips pushed out, lids closing over the eyeball, brows at a yawed view) is
turned into an offset of several mm along the ray, and Algorithm 2's Euclidean residual
then prefers the neutral end of every manifold (measured on scenes/test.toml: expression
accuracy 8% without it). Replacing only the unobservable component by the model's own
estimate and projecting again is alternating projection between the observation lines
and the manifolds: the residual is measured only along the directions the camera sees.
The prior also gets the observation noise (``noise_mm``, from the detectors' calibrated
error at the head's depth) when it accepts one.

Why the eyelid regressor: the upper-lid detectors stay confidently at the open-lid
position (the crease above looks like an open lid), so the prior never saw a blink. If the
detectors carry one (:func:`facemanifold.tracking.detectors.fit_lids`), a ridge regressor
on the normalised eye patch places each upper lid across the eye axis; those points feed
the inference but get ``lid_pose_weight`` in eq. 10 (scenes/test.toml preview: blink F1
0.30/0.34 -> 0.56/0.68, expression accuracy 92% -> 99%, rotation 2.22 -> 2.25 deg with
anchor 0.1; 2.42 deg with the former 0.3).

Loss of track: when few detections agree with the fitted shape (``agreement`` below
``min_agreement``) or the face leaves the image, the frame is flagged (success = 0) and
the next frame re-initialises from pixels (:mod:`facemanifold.tracking.initialise`).

References
----------
Liao & Medioni, CVPR 2008, section 4, eqs. 10-11, Algorithm 3.
"""

from __future__ import annotations

import inspect
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from facemanifold.errors import InputError
from facemanifold.geometry import project_head, rotation_to_euler, rotation_to_rodrigues
from facemanifold.landmarks import EXPRESSIONS
from facemanifold.tracking.backproject import FaceSurface
from facemanifold.tracking.detectors import LandmarkDetectors, lid_indices, predict_lids
from facemanifold.tracking.initialise import agreement, initialise
from facemanifold.tracking.optical_flow import to_gray, track_points
from facemanifold.tracking.pose import estimate_pose, visibility_weights


@runtime_checkable
class Prior(Protocol):
    """What the tracker needs from an expression model (``ExpressionModel``, SPCA, none)."""

    def infer(self, X_tilde: np.ndarray):  # -> object with X_hat, posterior, L, L_scaled
        ...


@dataclass
class Inference:
    """X_hat (126,); posterior (8,); L (8,); L_scaled (8,)."""

    X_hat: np.ndarray
    posterior: np.ndarray
    L: np.ndarray
    L_scaled: np.ndarray


class NoPrior:
    """The 'no prior' baseline: ``X_hat = X_tilde``; posteriors and L are NaN."""

    expressions: tuple[str, ...] = EXPRESSIONS

    def infer(self, X_tilde: np.ndarray) -> Inference:
        X = np.asarray(X_tilde, dtype=float).ravel().copy()
        nan = np.full(len(self.expressions), np.nan)
        return Inference(X_hat=X, posterior=nan, L=nan.copy(), L_scaled=nan.copy())


class SubspacePrior:
    """The shrinkage-PCA baseline as a prior (eq. 13, Gu & Kanade 2006): ``X_hat`` is the
    SPCA estimate of X~ from PCA of ``samples`` (n, 126) at ``energy``; no posteriors or
    L (NaN). What issue 5 compares the manifold prior with."""

    def __init__(self, samples: np.ndarray, *, energy: float = 0.9,
                 expressions: tuple[str, ...] = EXPRESSIONS) -> None:
        from facemanifold.manifold.baselines import PCABaseline

        self.pca = PCABaseline(energy=energy, shrinkage=True).fit(samples)
        self.expressions = tuple(expressions)

    def infer(self, X_tilde: np.ndarray) -> Inference:
        X = np.asarray(X_tilde, dtype=float).ravel()
        nan = np.full(len(self.expressions), np.nan)
        return Inference(X_hat=self.pca.project(X), posterior=nan, L=nan.copy(),
                         L_scaled=nan.copy())


@dataclass
class TrackerConfig:
    """Tuning of :class:`Tracker` (pixels unless noted)."""

    fb_threshold: float = 1.0
    lk_win: int = 21
    lk_levels: int = 3
    #: Algorithm-3 iterations per frame; scenes/test.toml (preview demo): 2 vs 3 gives 18.5
    #: vs 16.3 fps (CPU, load ~3), rotation 1.32 vs 1.28 deg, 2-D 0.56 vs 0.55 px,
    #: expression accuracy 100 vs 99.4%, blink F1 unchanged
    max_iter: int = 2
    #: Algorithm 3 stops when no landmark moved more than this (px); scenes/test.toml
    #: (preview), with ray_iter=1 and pose_iter=6: 0.5 vs 0.25 gives 24.9 vs 22.6 fps (CPU),
    #: rotation 1.47 deg both, 2-D mean 0.60 px both
    converge_px: float = 0.5
    search_radius: int | None = None  # canonical px; default: search_scale x train radius
    #: search window over the detectors' train radius when ``search_radius`` is None: a
    #: closing lid or opening mouth moves further in one frame than the train radius (the
    #: detectors also saw a sparse ring of offsets up to 2.5 train radii); measured on
    #: scenes/test.toml (preview): 1.5 vs 1.0 gives 0 vs 3 lost frames, same 2-D error
    search_scale: float = 1.5
    prior_sigma: float | None = 4.0
    min_agreement: float = 0.5
    #: median peak-to-sidelobe ratio of the detectors below which the frame is lost
    #: (None: the detectors' own calibrated ``psr_threshold_``, else 3.5)
    min_psr: float | None = None
    #: factor on the calibrated threshold when ``min_psr`` is None (see ``min_psr``)
    psr_margin: float = 0.9
    agreement_px: float = 3.0  # canonical (detector-frame) pixels
    min_visible: int = 10
    loss: str = "tukey"
    min_scale_px: float = 0.7
    pose_iter: int = 6  # LM iterations of eq. 10 (warm-started from the last estimate)
    #: move each landmark only by ``reliability_i`` of its detector's step (the detectors'
    #: calibrated per-landmark reliability; a Kalman-like gain), and weight eq. 10 by it.
    #: Off by default since the prior is ray-aware: the gain made the lids and lips lag
    #: behind fast expressions (scenes/test.toml, preview: expression accuracy 76% on,
    #: 92% off, 2-D error 1.05 vs 0.95 px)
    use_reliability: bool = False
    #: 3-D points of eq. 10: 'model' (P_i = S0 + X^_i, the paper), 'neutral' (the rigid
    #: neutral shape S0, robustly: deformed landmarks become outliers) or 'auto' ('neutral'
    #: for NoPrior, whose X^ = X~ carries no information about the pose, else 'model')
    pose_points: str = "auto"
    #: weight of the neutral-shape anchor added to eq. 10 in 'model' mode; 0 disables it.
    #: scenes/test.toml (preview, lid regressor on): 0.3 / 0.2 / 0.1 / 0.05 / 0 give rotation
    #: 2.42 / 2.39 / 2.25 / 2.25 / 2.32 deg, 2-D mean 1.02 / 1.00 / 0.95 / 0.94 / 0.95 px
    anchor: float = 0.1
    #: observation noise (mm per coordinate) passed to ``prior.infer(..., noise_mm=)`` when
    #: the prior takes it: a number, or 'auto' (the detectors' calibrated median landmark
    #: error, in image pixels, scaled to mm at the head's depth), or None (the prior's own)
    noise_mm: float | str | None = "auto"
    #: alternations of the ray-aware inference: a back-projected point only fixes its
    #: landmark up to a slide along the camera ray (the depth comes from the NEUTRAL mesh),
    #: so the component of X~ along each ray is replaced by the model's estimate and the
    #: prior is asked again (alternating projections between the observation lines and the
    #: manifolds); 0: the plain X~ of the paper. Seeded with the previous Algorithm-3
    #: iteration's shape, one alternation does as well as four (scenes/test.toml preview:
    #: rotation 1.47 vs 1.45 deg, blink F1 0.98/0.93 both, 22.6 vs 18.8 fps CPU)
    ray_iter: int = 1
    #: place the upper-lid landmarks by the detectors' eyelid regressor (if they have one)
    use_lids: bool = True
    #: weight in eq. 10 of the regressor-placed upper lids (relative to a detection)
    lid_pose_weight: float = 0.0
    #: eye corners that span the lid regressor's eye patch: "estimate" (the current u, from
    #: the pose and the shape of all 42 landmarks) or "detections". A closing far eye hides
    #: its outer corner and pulls the corner detections 2 px off, which reads the lid half
    #: open (scenes/test.toml eval: blink_right r 0.940 -> 0.968, blink_left 0.952 -> 0.956)
    lid_corners: str = "estimate"
    #: subtract the detectors' learnt pose-dependent offsets (if they have them; see
    #: detectors.fit_pose_bias), given the current yaw and pitch estimate
    pose_bias: bool = True
    #: weight each landmark in eq. 10 by (median sigma / sigma_i)^2, sigma_i its detector's
    #: residual on the training frames (if the detectors have it; detectors.fit_pose_bias)
    noise_weights: bool = True
    #: explain each frame by one face expression plus one eye action (closing, blinks)
    #: instead of one manifold (facemanifold.manifold.groups; an ExpressionModel prior only)
    expression_groups: bool = True

    def detector_search_radius(self, train_radius: int) -> int:
        """Detector search half-window (canonical px): ``search_radius``, else
        ``search_scale`` x the detectors' ``train_radius``."""
        if self.search_radius is not None:
            return int(self.search_radius)
        return max(1, int(round(self.search_scale * train_radius)))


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
    #: activation estimate per expression in [0, 1]: the grouped prior's within-group
    #: posterior x L_scaled (facemanifold.manifold.groups), else posterior x L_scaled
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
    prior : Prior, optional
        Expression model with ``infer``; default :class:`NoPrior`.
    config : TrackerConfig, optional
    """

    def __init__(self, detectors: LandmarkDetectors, surface: FaceSurface, K: np.ndarray,
                 prior: Prior | None = None, *, config: TrackerConfig | None = None):
        self.detectors = detectors
        self.surface = surface
        self.K = np.asarray(K, dtype=float)
        if self.K.shape != (3, 3):
            raise InputError(f"K must be (3, 3), got {self.K.shape}")
        self.prior = prior if prior is not None else NoPrior()
        if not callable(getattr(self.prior, "infer", None)):
            raise InputError("prior must have an infer(X_tilde) method")
        if detectors.n_landmarks != surface.n_landmarks:
            raise InputError(f"detectors have {detectors.n_landmarks} landmarks, the model "
                             f"{surface.n_landmarks}")
        self.config = config or TrackerConfig()
        if self.config.expression_groups and callable(getattr(self.prior, "_infer", None)):
            from facemanifold.manifold.groups import GroupedPrior

            self.prior = GroupedPrior(self.prior)
        mode = self.config.pose_points
        if mode not in ("auto", "model", "neutral"):
            raise InputError(f"pose_points must be 'auto', 'model' or 'neutral', got {mode!r}")
        if mode == "auto":
            mode = "neutral" if isinstance(self.prior, NoPrior) else "model"
        self._pose_points = mode
        if self.config.lid_corners not in ("estimate", "detections"):
            raise InputError("lid_corners must be 'estimate' or 'detections', got "
                             f"{self.config.lid_corners!r}")
        #: the detectors' calibrated PSR threshold (else 3.5): the confidence's reference
        self.psr_ref = float(getattr(detectors, "psr_threshold_", 3.5))
        self.min_psr = self.config.min_psr
        if self.min_psr is None:
            self.min_psr = self.config.psr_margin * self.psr_ref
        self.n_expr = len(getattr(self.prior, "expressions", EXPRESSIONS))
        try:
            params = inspect.signature(self.prior.infer).parameters
        except (TypeError, ValueError):
            params = {}
        self._prior_takes_noise = "noise_mm" in params
        rel = np.asarray(getattr(detectors, "reliability_", np.ones(surface.n_landmarks)), float)
        # calibrated median detection error (canonical px) per landmark: rel = 1 / (1 + e^2)
        self._det_err_canon = float(np.median(np.sqrt(np.maximum(1.0 / np.clip(rel, 1e-6, 1.0)
                                                                 - 1.0, 0.0))))
        sigma = getattr(detectors, "landmark_sigma_", None)
        self._noise_w = np.ones(surface.n_landmarks)
        if self.config.noise_weights and sigma is not None:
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
        """Track one BGR (h, w, 3) or gray (h, w) uint8 frame."""
        import time

        cfg = self.config
        S0 = self.surface.neutral_shape
        n = len(S0)
        frame = np.asarray(frame)
        gray = to_gray(frame)
        H, W = gray.shape
        idx = self._index
        self._index += 1
        tic = time.perf_counter()
        mode = "track"
        if self._tracking and self._prev_gray is not None and self._prev_gray.shape == gray.shape:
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
        else:
            init = initialise(frame, self.detectors, self.surface, self.K,
                              prior_pose=self._last_pose, min_psr=self.min_psr)
            self._add_time("initialise", time.perf_counter() - tic)
            if init is None:
                self._tracking = False
                self._prev_gray = gray
                return FrameResult(index=idx, success=False, confidence=0.0, mode="lost")
            R, t, u, S = init.R, init.t, init.points, S0.copy()
            mode = "init"
        inf = None
        det = None
        vis = np.ones(n)
        rel = (np.asarray(getattr(self.detectors, "reliability_", np.ones(n)), float)
               if cfg.use_reliability else np.ones(n))
        n_iter = 0
        yaw, pitch = rotation_to_euler(R)[:2]
        search_radius = cfg.detector_search_radius(self.detectors.train_radius)
        for it in range(1, cfg.max_iter + 1):
            n_iter = it
            tic = time.perf_counter()
            vis = visibility_weights(self.surface.normals, S, R, t)
            det = self.detectors.detect(gray, u, search_radius=search_radius, yaw_deg=yaw,
                                        pitch_deg=pitch if cfg.pose_bias else None,
                                        prior_sigma=cfg.prior_sigma, weights=vis * rel + 1e-3)
            if cfg.use_reliability:
                det.points = u + rel[:, None] * (det.points - u)
            lids = None
            if cfg.use_lids and getattr(self.detectors, "lid_weights_", None) is not None:
                lids = lid_indices()
                det.points = predict_lids(self.detectors, gray, u, det.points,
                                          weights=vis + 1e-3, yaw_deg=yaw, pitch_deg=pitch,
                                          canonical=None if cfg.use_reliability
                                          else (det.canonical, det.warp),
                                          corners=u if cfg.lid_corners == "estimate" else None)
            self._add_time("detect", time.perf_counter() - tic)
            tic = time.perf_counter()
            bp = self.surface.backproject(det.points, R, t, self.K, reference=S)
            X_tilde = bp.points - S0
            hidden = vis == 0  # an occluded landmark's detection says nothing: keep its shape
            X_tilde[hidden] = (S - S0)[hidden]
            self._add_time("backproject", time.perf_counter() - tic)
            tic = time.perf_counter()
            inf, X_hat = self._infer(X_tilde, bp.points, hidden, R, t, det.canonical_scale,
                                     X_prev=(S - S0) if it > 1 else None)
            S = S0 + X_hat
            self._add_time("prior", time.perf_counter() - tic)
            tic = time.perf_counter()
            w = vis * rel * np.maximum(det.confidence, 0.05) * self._noise_w
            if lids is not None:
                w[lids] *= cfg.lid_pose_weight
            # Eq. 10 with P_i = S0 + X^_i. Because X~ is the back-projection under the current
            # theta, P_i reproduces u^ exactly wherever the prior leaves X~ unchanged, so with
            # a weak (or no) prior the pose would only random-walk. A down-weighted copy of
            # the correspondences with the neutral shape (S0, robustly: deformed landmarks
            # become outliers) anchors the rigid motion.
            # anchor: own robust scale (group 1), so it keeps pulling while the pose lags
            P, pp, ww, grp = S, det.points, w, None
            if self._pose_points == "neutral":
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
        vis = visibility_weights(self.surface.normals, S, R, t)
        score = (agreement(det.points, u, vis, cfg.agreement_px / max(det.canonical_scale, 1e-6))
                 if det is not None else 0.0)
        inside = (u[:, 0] >= 0) & (u[:, 0] <= W - 1) & (u[:, 1] >= 0) & (u[:, 1] <= H - 1)
        psr = float(np.median(det.psr[vis > 0])) if det is not None and vis.any() else 0.0
        self.last_psr = psr
        self.last_agreement = score
        success = (score >= cfg.min_agreement and psr >= self.min_psr
                   and vis.sum() >= cfg.min_visible and inside.mean() >= 0.9 and t[2] > 0)
        conf = float(score * np.sum(det.confidence * vis) / max(vis.sum(), 1.0)) ** 0.5
        conf *= min(psr / (2.0 * max(self.psr_ref, 1e-6)), 1.0)
        self._prev_gray = gray
        if success:
            self._tracking = True
            self._R, self._t, self._S, self._u = R, t, S, u
            self._last_pose = (R, t)
        else:
            self._tracking = False
            return FrameResult(index=idx, success=False, confidence=conf, mode="lost")
        ne = self.n_expr
        vec = lambda a: np.asarray(a, float).ravel() if a is not None else np.full(ne, np.nan)  # noqa: E731
        return FrameResult(
            index=idx, success=True, confidence=conf, R=R, t=t, landmarks_2d=u,
            landmarks_3d_camera=S @ R.T + t, shape_head=S, posterior=vec(inf.posterior),
            L=vec(inf.L), L_scaled=vec(inf.L_scaled),
            activation=vec(getattr(inf, "activation", None)
                           if hasattr(inf, "activation") else vec(inf.posterior) * vec(inf.L_scaled)),
            visible=vis > 0, n_iter=n_iter, mode=mode,
        )

    def noise_for(self, t: np.ndarray, canonical_scale: float) -> float | None:
        """Observation noise (mm) for ``prior.infer``: see ``TrackerConfig.noise_mm``."""
        cfg = self.config.noise_mm
        if cfg is None or isinstance(cfg, (int, float)):
            return None if cfg is None else float(cfg)
        if cfg != "auto":
            raise InputError(f"noise_mm must be a number, 'auto' or None, got {cfg!r}")
        err_px = self._det_err_canon / max(canonical_scale, 1e-6)
        fx = 0.5 * (self.K[0, 0] + self.K[1, 1])
        return float(max(err_px, 0.5) * float(np.linalg.norm(t)) / fx)

    def _infer(self, X_tilde, points, hidden, R, t, canonical_scale, X_prev=None):
        """Ray-aware inference (``TrackerConfig.ray_iter``): returns (inference, X_hat (n, 3)).

        Each visible landmark is known to lie on the line ``S~_i + s d_i`` (``d_i`` its
        camera ray in the head frame); its along-ray coordinate is taken from the model's
        last estimate, a hidden landmark is taken from the model entirely, and the prior
        is asked again. This is the least-squares fit of the manifolds to the lines, i.e.
        the residual is measured only along the directions the camera observes. ``X_prev``
        (this frame's estimate from the previous Algorithm-3 iteration) seeds the along-ray
        coordinates of the first call, which saves about a third of the calls.
        """
        n = len(X_tilde)
        kw = {}
        if self._prior_takes_noise:
            noise = self.noise_for(t, canonical_scale)
            if noise is not None:
                kw["noise_mm"] = noise
        ray_aware = not isinstance(self.prior, NoPrior) and self.config.ray_iter > 0
        o = -R.T @ t  # camera centre, head frame
        d = points - o
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        X_cur = X_tilde.copy()
        if ray_aware and X_prev is not None:
            X_cur = X_tilde + d * np.sum((X_prev - X_tilde) * d, axis=1, keepdims=True)
            X_cur[hidden] = X_prev[hidden]
        inf = self.prior.infer(X_cur.ravel(), **kw)
        X_hat = np.asarray(inf.X_hat, dtype=float).reshape(n, 3)
        if not ray_aware:
            return inf, X_hat
        for _ in range(self.config.ray_iter):
            X_new = X_tilde + d * np.sum((X_hat - X_tilde) * d, axis=1, keepdims=True)
            X_new[hidden] = X_hat[hidden]
            if np.max(np.abs(X_new - X_cur)) < 0.05:
                break
            X_cur = X_new
            inf = self.prior.infer(X_cur.ravel(), **kw)
            X_hat = np.asarray(inf.X_hat, dtype=float).reshape(n, 3)
        return inf, X_hat

    def _add_time(self, stage: str, dt: float) -> None:
        self.timings[stage] = self.timings.get(stage, 0.0) + dt

    def track(self, frames) -> list[FrameResult]:
        """Track an iterable of frames; returns one result per frame."""
        return [self.step(f) for f in frames]
