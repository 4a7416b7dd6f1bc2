"""Direct photometric alignment of a frame to a keyframe (Levenberg-Marquardt on SE(3)).

Unknowns: the current camera pose and an affine exposure ``(a, b)``. The residual of keyframe
point ``X_k`` (keyframe camera frame) with reference intensity ``I_ref`` is

    r = I_l(pi_l(T_ck X_k)) - (a I_ref + b)

with ``T_ck`` the keyframe-to-current-camera transform, ``pi_l`` the pinhole projection
(:class:`~latitude_edge.camera.PinholeCamera` conventions) scaled to pyramid level ``l`` and
``I_l`` the frame's box pyramid level (:mod:`.pyramid`), sampled bilinearly.

Method: *forward compositional* (Baker & Matthews), i.e. the Jacobian uses the gradients of the
*current* frame at the warped points and is re-linearised every iteration. The keyframe is
sparse (only its pixels were rendered), so its own image gradients are not available, while the
frame's are free. The pose increment ``delta = (v, w)`` (metres, radians) is a *right*
perturbation of the current c2w, i.e. expressed in the current camera frame (well
conditioned: the camera, not the map origin, is the pivot): ``c2w <- c2w exp(delta)`` to
first order, applied as the retraction ``c2w <- c2w [exp_so3(w) | v]`` (``cv2.Rodrigues``,
a few microseconds; the optimum and the first-order covariance are those of the twist);
:mod:`.covariance` maps it to the map frame. Levenberg-Marquardt (Marquardt's diagonal scaling)
with a Huber loss through IRLS weights, coarse to fine over the pyramid (the classical
counterpart of the TDLF's low-pass). Parameters are ordered ``(v, w, a, b)``.

Cost comparisons between iterations count a keyframe point that leaves the image (or the
space in front of the camera) as ``huber(3 delta)``, so the cost does not drop merely because
points fall out of view.

Gravity prior (optional, :class:`GravityPrior`): the autopilot's roll and pitch give the
direction of gravity in the camera frame, ``g_c``. A nadir camera over a city cannot tell a
small tilt from a sideways shift of about ``altitude x tilt`` (the images are nearly the
same), and a blurry map render biases the photometric optimum along that ambiguity by metres;
the prior term ``r_g = R^T d - g_c`` (``d`` the map's down axis, ``R`` of the current c2w)
with standard deviation ``sigma_rad`` removes it. Its Jacobian under the right perturbation is
``[R^T d]_x`` (rotation about gravity is left free). It is weighted against the photometric
terms by ``residual_inflation`` times the level's initial residual variance over
``sigma_rad^2`` (the IRLS weights are unit-free; neighbouring pixels share their render
errors, so the plain residual variance overstates what the image knows), so the Gauss-Newton
matrix, and the covariance ``residual_inflation x residual variance x its inverse``, include it.

Rotation prior (optional, :class:`RotationPrior`): the motion model's predicted rotation when
it comes from the autopilot's gyro-driven attitude increments: ``r_R = log(R_pred^T R)`` (camera
axes), Jacobian the identity to first order, weighed as the gravity prior. Over ground with
little texture the photometric fit barely constrains the heading and drifts by degrees within
a second while its residual stays small; the prior holds it to the gyro's increment.

Height prior (optional, :class:`HeightPrior`): the predicted camera height along the map's down
axis when the prediction's position comes from the autopilot's increments (its vertical is
barometer / rangefinder aided): ``r_h = d . p - h_pred`` (``p`` the camera centre), Jacobian
``(R^T d)^T`` on ``v``, weighed as the gravity prior (its ``sigma_m`` in metres). A nadir view
sees height only through image scale, which a blurry render constrains least: without it the
fit slid metres along the optical axis within a second in the simulated flights.

Horizontal prior (optional, :class:`HorizontalPrior`): a predicted camera centre across the map's
down axis, ``r_i = b_i . p - b_i . p_pred`` for two unit axes ``b_i`` orthogonal to it, Jacobian
``(R^T b_i)^T`` on ``v``, weighed as the gravity prior. It bounds the fit near a trusted
prediction (the tracker's bounded alignment): a blurry map can offer a better-fitting minimum
a metre or two away.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import PinholeCamera
from .keyframe import Keyframe, KeyframeLevel
from .pyramid import Pyramid, PyramidLevel, sample

#: Points closer than this to the camera plane (metres along the optical axis) are not used.
MIN_DEPTH_M = 0.1
#: Cost of a point out of view, in units of huber_delta^2: that of a residual of 3 huber_delta,
#: so that pushing badly matching points out of the image does not pay.
OUT_OF_VIEW_COST = 2.5


@dataclass(frozen=True)
class AlignConfig:
    """Aligner settings.

    ``iterations``: most LM iterations per pyramid level, finest level first (its length is
    the number of levels). ``huber_delta``: Huber threshold (intensity units). ``lm_lambda``:
    initial damping. Step sizes are measured as the image motion they cause in level pixels,
    roughly ``f (|dv| / z_median + |dw|) / 2^l``: a step is shortened to ``max_step_px`` (the
    linearisation holds for about a pixel); a level stops when an accepted step moves less
    than ``step_tolerance_px``, a rejected one less than ten times that, or after
    ``max_rejections`` rejections in a row.
    ``min_points``: a level with fewer valid points is skipped (the finest one then fails).
    ``estimate_exposure``: solve for ``(a, b)``, else keep the initial values; the gain ``a``
    is solved on the finest ``gain_levels`` levels only (on a coarse level with few points a
    free gain trades contrast for alignment and stalls the pose), the offset ``b`` on all.
    """

    iterations: tuple[int, ...] = (6, 6, 8, 10)
    huber_delta: float = 0.04
    lm_lambda: float = 1e-4
    max_step_px: float = 2.0
    step_tolerance_px: float = 0.01
    max_rejections: int = 2
    min_points: int = 12
    estimate_exposure: bool = True
    gain_levels: int = 1

    def __post_init__(self) -> None:
        its = tuple(self.iterations)
        if not its or any(isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0 for i in its):
            raise ValueError(f"align.iterations: expected non-negative integers per level, got {self.iterations!r}")
        object.__setattr__(self, "iterations", tuple(int(i) for i in its))
        for name in ("huber_delta", "lm_lambda", "max_step_px", "step_tolerance_px"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
                raise ValueError(f"align.{name}: expected a positive number, got {v!r}")
        for name, low in (("max_rejections", 1), ("min_points", 1), ("gain_levels", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"align.{name}: expected an integer >= {low}, got {v!r}")

    def columns(self, level: int) -> np.ndarray:
        """Indices into ``(v, w, a, b)`` of the unknowns solved for on ``level``."""
        cols = list(range(6))
        if self.estimate_exposure:
            cols += [6, 7] if level < self.gain_levels else [7]
        return np.array(cols)


@dataclass(frozen=True)
class GravityPrior:
    """Gravity measured by the autopilot: ``down_camera`` (3,) the unit down direction in the
    camera axes (x right, y up, z back) at the frame's time, ``down_map`` (3,) the map frame's
    unit down axis (metric DRB: ``(1, 0, 0)``), ``sigma_rad`` the tilt's standard deviation;
    ``residual_inflation`` the variance factor of the photometric residuals it is weighed
    against (the tracker's ``covariance_inflation``)."""

    down_camera: np.ndarray
    down_map: np.ndarray
    sigma_rad: float
    residual_inflation: float = 1.0

    def __post_init__(self) -> None:
        _check_unit_vectors(self, ("down_camera", "down_map"), "gravity prior")
        _check_prior_weights(self, "gravity prior")


def _check_unit_vectors(prior: object, names: tuple[str, ...], what: str) -> None:
    """``prior``'s fields ``names`` are unit 3-vectors; stores them as float64 arrays."""
    for name in names:
        v = np.asarray(getattr(prior, name), dtype=np.float64)
        if v.shape != (3,) or not np.isfinite(v).all() or abs(np.linalg.norm(v) - 1.0) > 1e-6:
            raise ValueError(f"{what} {name}: expected a unit 3-vector, got {getattr(prior, name)!r}")
        object.__setattr__(prior, name, v)


def _check_prior_weights(prior: object, what: str, sigma: str = "sigma_rad") -> None:
    """``prior``'s standard deviation field ``sigma`` and ``residual_inflation`` are positive finite numbers."""
    for name in (sigma, "residual_inflation"):
        v = getattr(prior, name)
        if isinstance(v, bool) or not (isinstance(v, (int, float)) and np.isfinite(v) and v > 0):
            raise ValueError(f"{what} {name}: expected a positive number, got {v!r}")


@dataclass(frozen=True)
class RotationPrior:
    """A predicted camera rotation ``c2w_rotation`` (3, 3, metric DRB c2w) with standard
    deviation ``sigma_rad`` (each axis), weighed with ``residual_inflation`` as :class:`GravityPrior`."""

    c2w_rotation: np.ndarray
    sigma_rad: float
    residual_inflation: float = 1.0

    def __post_init__(self) -> None:
        r = np.asarray(self.c2w_rotation, dtype=np.float64)
        if r.shape != (3, 3) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6):
            raise ValueError(f"rotation prior c2w_rotation: expected a 3 x 3 rotation, got {self.c2w_rotation!r}")
        object.__setattr__(self, "c2w_rotation", r)
        _check_prior_weights(self, "rotation prior")


@dataclass(frozen=True)
class HeightPrior:
    """A predicted camera height: ``down_map`` (3,) the map's unit down axis (metric DRB
    ``(1, 0, 0)``), ``height_m`` the predicted camera centre's coordinate along it (metres),
    ``sigma_m`` its standard deviation, weighed with ``residual_inflation`` as :class:`GravityPrior`."""

    down_map: np.ndarray
    height_m: float
    sigma_m: float
    residual_inflation: float = 1.0

    def __post_init__(self) -> None:
        _check_unit_vectors(self, ("down_map",), "height prior")
        if not np.isfinite(self.height_m):
            raise ValueError(f"height prior height_m: expected a finite number of metres, got {self.height_m!r}")
        _check_prior_weights(self, "height prior", "sigma_m")


@dataclass(frozen=True)
class HorizontalPrior:
    """A predicted camera centre ``position_m`` (3,) metric DRB, of which only the components
    across ``down_map`` (the map's unit down axis) count, each of standard deviation ``sigma_m``,
    weighed with ``residual_inflation`` as :class:`GravityPrior`."""

    down_map: np.ndarray
    position_m: np.ndarray
    sigma_m: float
    residual_inflation: float = 1.0

    def __post_init__(self) -> None:
        _check_unit_vectors(self, ("down_map",), "horizontal prior")
        p = np.asarray(self.position_m, dtype=np.float64)
        if p.shape != (3,) or not np.isfinite(p).all():
            raise ValueError(f"horizontal prior position_m: expected a finite 3-vector of metres, got {self.position_m!r}")
        object.__setattr__(self, "position_m", p)
        _check_prior_weights(self, "horizontal prior", "sigma_m")

    def axes(self) -> np.ndarray:
        """(2, 3) unit axes orthogonal to ``down_map`` and to each other."""
        d = self.down_map
        helper = np.eye(3)[int(np.argmin(np.abs(d)))]
        b1 = np.cross(d, helper)
        b1 /= np.linalg.norm(b1)
        return np.stack([b1, np.cross(d, b1)])


@dataclass(frozen=True)
class AlignResult:
    """Outcome of :func:`align` (statistics of the finest level at the final estimate).

    ``c2w`` (3, 4) metric DRB; ``exposure`` ``(a, b)``; ``hessian`` (P, P) the IRLS-weighted
    Gauss-Newton matrix ``J^T W J`` over the finest level's unknowns, ``(v, w)`` then those of
    ``(a, b)`` solved for (camera-frame right perturbation; metres, radians, intensity);
    ``residual_variance`` ``sum w r^2 / (n - P)``; ``rms`` of the plain residuals over the
    ``points`` valid points; ``valid_fraction``: of the keyframe's finest points, those valid;
    ``inlier_fraction``: of the valid ones, those with ``|r| <= huber_delta``; ``iterations``
    per level (finest first); ``converged``: the finest level stopped on a tolerance, not on
    its iteration cap.
    """

    c2w: np.ndarray
    exposure: tuple[float, float]
    hessian: np.ndarray
    residual_variance: float
    rms: float
    points: int
    valid_fraction: float
    inlier_fraction: float
    iterations: tuple[int, ...]
    converged: bool


@dataclass
class _Linearisation:
    cost: float
    hessian: np.ndarray
    gradient: np.ndarray
    residual: np.ndarray
    weight: np.ndarray
    valid: np.ndarray


class _Problem:
    """One pyramid level's residuals and normal equations over the unknowns ``columns``
    (``(v, w)`` always first), with the priors that are given; ``t_wk`` (4, 4) the keyframe's
    c2w (the priors are in the map frame)."""

    def __init__(self, ref: KeyframeLevel, frame: PyramidLevel, level: int, camera: PinholeCamera,
                 config: AlignConfig, t_wk: np.ndarray, gravity: GravityPrior | None = None,
                 rotation: RotationPrior | None = None, height: HeightPrior | None = None,
                 horizontal: HorizontalPrior | None = None) -> None:
        self.ref, self.frame, self.camera, self.config = ref, frame, camera, config
        self.t_wk, self.gravity, self.rotation, self.height, self.horizontal = t_wk, gravity, rotation, height, horizontal
        self.prior_weight = 0.0
        self.rotation_weight = 0.0
        self.height_weight = 0.0
        self.horizontal_weight = 0.0
        self.scale = float(1 << level)
        self.columns = config.columns(level)
        depth = -ref.points[:, 2]
        # Image motion (level pixels) of a unit step: f / 2^l per radian, that over depth per metre.
        self.px_per_rad = max(camera.fx, camera.fy) / self.scale
        self.px_per_m = self.px_per_rad / max(float(np.median(depth)) if depth.size else 1.0, MIN_DEPTH_M)

    def linearise(self, t_ck: np.ndarray, exposure: np.ndarray) -> _Linearisation:
        cam, delta = self.camera, self.config.huber_delta
        x = self.ref.points @ t_ck[:3, :3].T + t_ck[:3, 3]
        depth = -x[:, 2]
        front = depth > MIN_DEPTH_M
        zi = 1.0 / np.where(front, depth, 1.0)
        u = cam.cx + cam.fx * x[:, 0] * zi
        v = cam.cy - cam.fy * x[:, 1] * zi
        values, valid = sample(self.frame, np.stack([u, v], -1) / self.scale)
        valid &= front
        r = np.where(valid, values[:, 0] - exposure[0] * self.ref.intensity - exposure[1], 0.0)
        abs_r = np.abs(r)
        inlier = abs_r <= delta
        weight = np.where(inlier, 1.0, delta / np.maximum(abs_r, delta)) * valid
        rho = np.where(inlier, 0.5 * r * r, delta * (abs_r - 0.5 * delta))
        cost = float(rho[valid].sum() + (~valid).sum() * OUT_OF_VIEW_COST * delta * delta)
        gu = values[:, 1] * (cam.fx / self.scale) * zi
        gv = values[:, 2] * (cam.fy / self.scale) * zi
        jg = np.stack([gu, -gv, (gu * x[:, 0] - gv * x[:, 1]) * zi], -1)  # dr / dX_c
        jac = np.empty((len(r), 8))
        jac[:, :3] = -jg
        jac[:, 3] = jg[:, 1] * x[:, 2] - jg[:, 2] * x[:, 1]  # dr / dw = jg x X_c
        jac[:, 4] = jg[:, 2] * x[:, 0] - jg[:, 0] * x[:, 2]
        jac[:, 5] = jg[:, 0] * x[:, 1] - jg[:, 1] * x[:, 0]
        jac[:, 6] = -self.ref.intensity
        jac[:, 7] = -1.0
        jac = jac[:, self.columns]
        jw = jac * weight[:, None]
        lin = _Linearisation(cost, jw.T @ jac, jw.T @ r, r, weight, valid)
        self._add_priors(lin, t_ck)
        return lin

    def weigh_prior(self, lin: _Linearisation, t_ck: np.ndarray) -> None:
        """Fix the priors' weights for this level from the residual variance of ``lin`` (the
        level's first linearisation at ``t_ck``, without priors) and add the priors to it."""
        n = int(lin.valid.sum())
        variance = max(float((lin.weight[lin.valid] * lin.residual[lin.valid] ** 2).sum() / max(n, 1)), 1e-12)
        if self.gravity is not None:
            self.prior_weight = self.gravity.residual_inflation * variance / self.gravity.sigma_rad ** 2
        if self.rotation is not None:
            self.rotation_weight = self.rotation.residual_inflation * variance / self.rotation.sigma_rad ** 2
        if self.height is not None:
            self.height_weight = self.height.residual_inflation * variance / self.height.sigma_m ** 2
        if self.horizontal is not None:
            self.horizontal_weight = self.horizontal.residual_inflation * variance / self.horizontal.sigma_m ** 2
        self._add_priors(lin, t_ck)

    def _add_priors(self, lin: _Linearisation, t_ck: np.ndarray) -> None:
        if self.prior_weight > 0:
            self._add_gravity(lin, t_ck)
        if self.height_weight > 0:
            self._add_axis(lin, t_ck, self.height.down_map, self.height.height_m, self.height_weight)
        if self.horizontal_weight > 0:
            for axis in self.horizontal.axes():
                self._add_axis(lin, t_ck, axis, float(axis @ self.horizontal.position_m), self.horizontal_weight)
        if self.rotation_weight > 0:
            r_wc = self.t_wk[:3, :3] @ t_ck[:3, :3].T
            e = cv2.Rodrigues(self.rotation.c2w_rotation.T @ r_wc)[0].ravel()  # log(R_pred^T R), camera axes
            lam = self.rotation_weight
            lin.cost += 0.5 * lam * float(e @ e)
            lin.hessian[3:6, 3:6] += lam * np.eye(3)
            lin.gradient[3:6] += lam * e

    def _camera_axis(self, t_ck: np.ndarray, axis_map: np.ndarray) -> np.ndarray:
        """``R^T d``: the map-frame axis ``axis_map`` in the current camera frame."""
        return t_ck[:3, :3] @ (self.t_wk[:3, :3].T @ axis_map)

    def _add_axis(self, lin: _Linearisation, t_ck: np.ndarray, axis: np.ndarray, target_m: float, lam: float) -> None:
        """A prior ``axis . p = target_m`` on the camera centre ``p`` (map frame) of weight ``lam``."""
        centre = self.t_wk[:3, :3] @ (-t_ck[:3, :3].T @ t_ck[:3, 3]) + self.t_wk[:3, 3]
        r = float(axis @ centre) - target_m
        a = self._camera_axis(t_ck, axis)  # d r / d v (right perturbation: p <- p + R v)
        lin.cost += 0.5 * lam * r * r
        lin.hessian[:3, :3] += lam * np.outer(a, a)
        lin.gradient[:3] += lam * a * r

    def _add_gravity(self, lin: _Linearisation, t_ck: np.ndarray) -> None:
        a = self._camera_axis(t_ck, self.gravity.down_map)
        r = a - self.gravity.down_camera
        j = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])  # [a]_x
        lam = self.prior_weight
        lin.cost += 0.5 * lam * float(r @ r)
        lin.hessian[3:6, 3:6] += lam * j.T @ j
        lin.gradient[3:6] += lam * j.T @ r

    def step(self, lin: _Linearisation, lam: float) -> np.ndarray:
        """The damped step as a full ``(v, w, a, b)`` 8-vector (zeros for fixed unknowns)."""
        h = lin.hessian
        damped = h + lam * np.diag(np.diag(h)) + 1e-12 * max(np.trace(h), 1e-12) * np.eye(len(h))
        d = np.zeros(8)
        d[self.columns] = np.linalg.solve(damped, -lin.gradient)
        return d

    def step_pixels(self, d: np.ndarray) -> float:
        """Rough image motion (level pixels) of step ``d``."""
        return self.px_per_m * float(np.linalg.norm(d[:3])) + self.px_per_rad * float(np.linalg.norm(d[3:6]))


def _homogeneous(c2w: np.ndarray) -> np.ndarray:
    out = np.eye(4)
    out[:3] = c2w
    return out


def _apply(t_ck: np.ndarray, exposure: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``c2w <- c2w [exp(w) | v]``, i.e. ``T_ck <- [exp(-w) | -exp(-w) v] T_ck``; exposure additive."""
    inc = np.eye(4)
    inc[:3, :3] = cv2.Rodrigues(-d[3:6])[0]
    inc[:3, 3] = -inc[:3, :3] @ d[:3]
    return inc @ t_ck, exposure + d[6:]


def align(keyframe: Keyframe, frame: Pyramid, camera: PinholeCamera, c2w_init: np.ndarray,
          exposure_init: tuple[float, float] = (1.0, 0.0), config: AlignConfig = AlignConfig(),
          gravity: GravityPrior | None = None, rotation: RotationPrior | None = None,
          height: HeightPrior | None = None, horizontal: HorizontalPrior | None = None) -> AlignResult:
    """Align ``frame`` (the pyramid of the observed, undistorted image of ``camera``) to
    ``keyframe`` starting from ``c2w_init`` (3, 4) metric DRB and ``exposure_init`` ``(a, b)``,
    with the autopilot's ``gravity`` as a tilt prior, a predicted ``rotation``, ``height`` and
    ``horizontal`` position as priors when given (see the module docstring).

    The pyramid needs at least as many levels as the keyframe, and ``config.iterations`` one
    entry per keyframe level. Never raises on bad image content: look at the result's
    statistics (the tracker's quality gate does).
    """
    n_levels = len(keyframe.levels)
    if len(config.iterations) != n_levels:
        raise ValueError(f"align.iterations: expected {n_levels} entries (one per keyframe level), got {len(config.iterations)}")
    if len(frame.levels) < n_levels:
        raise ValueError(f"frame pyramid: expected at least {n_levels} levels, got {len(frame.levels)}")
    init = np.asarray(c2w_init, dtype=np.float64)
    if init.shape != (3, 4) or not np.isfinite(init).all():
        raise ValueError(f"c2w_init: expected a finite (3, 4) pose, got shape {init.shape}")
    t_wk = _homogeneous(keyframe.c2w)
    t_ck = np.linalg.inv(_homogeneous(init)) @ t_wk
    exposure = np.array([float(x) for x in exposure_init])
    iterations = [0] * n_levels
    converged = False
    for level in reversed(range(n_levels)):  # ends on level 0: ``lin`` is the finest level's
        problem = _Problem(keyframe.levels[level], frame.levels[level], level, camera, config, t_wk, gravity, rotation, height,
                           horizontal)
        lin = problem.linearise(t_ck, exposure)
        converged = False
        if lin.valid.sum() < config.min_points:
            continue
        problem.weigh_prior(lin, t_ck)
        t_ck, exposure, lin, iterations[level], converged = _solve_level(problem, lin, t_ck, exposure, config.iterations[level])
    return _result(keyframe, lin, t_wk @ np.linalg.inv(t_ck), exposure, tuple(iterations), converged, config)


def _solve_level(problem: _Problem, lin: _Linearisation, t_ck: np.ndarray, exposure: np.ndarray, max_iterations: int):
    """LM iterations on one level; returns the new state, its linearisation, iterations, converged."""
    cfg = problem.config
    lam = cfg.lm_lambda
    rejections = 0
    for it in range(1, max_iterations + 1):
        d = problem.step(lin, lam)
        moved = problem.step_pixels(d)
        if moved > cfg.max_step_px:
            d *= cfg.max_step_px / moved
            moved = cfg.max_step_px
        t_new, exp_new = _apply(t_ck, exposure, d)
        trial = problem.linearise(t_new, exp_new)
        if trial.cost < lin.cost:
            t_ck, exposure, lin = t_new, exp_new, trial
            lam = max(lam / 10.0, 1e-9)
            rejections = 0
            if moved < cfg.step_tolerance_px:
                return t_ck, exposure, lin, it, True
        else:
            lam *= 10.0
            rejections += 1
            if moved < 10.0 * cfg.step_tolerance_px or rejections >= cfg.max_rejections:
                return t_ck, exposure, lin, it, True
    return t_ck, exposure, lin, max_iterations, False


def _result(keyframe: Keyframe, lin: _Linearisation, t_wc: np.ndarray, exposure: np.ndarray,
            iterations: tuple[int, ...], converged: bool, config: AlignConfig) -> AlignResult:
    n_total = max(1, len(keyframe.levels[0].intensity))
    valid = lin.valid
    n = int(valid.sum())
    r = lin.residual[valid]
    dof = max(1, n - len(lin.hessian))
    return AlignResult(
        c2w=t_wc[:3].copy(),
        exposure=(float(exposure[0]), float(exposure[1])),
        hessian=lin.hessian,
        residual_variance=float((lin.weight[valid] * r * r).sum() / dof),
        rms=float(np.sqrt((r * r).mean())) if n else float("inf"),
        points=n,
        valid_fraction=n / n_total,
        inlier_fraction=float((np.abs(r) <= config.huber_delta).sum() / n) if n else 0.0,
        iterations=iterations,
        converged=converged,
    )
