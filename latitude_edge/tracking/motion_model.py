"""Pose prediction for the next frame: constant velocity, refined by autopilot increments.

Frames and units: poses are metric DRB c2w (3, 4) (camera x right, y up, z back); times are
microseconds in the clock the frames are stamped in (the caller converts the autopilot's
``time_boot_ms`` with its TIMESYNC offset, or stamps samples on arrival, before handing them over).

- *Constant velocity* (decoupled, as a multirotor flies): from the last two accepted
  estimates ``(t1, T1)``, ``(t2, T2)``, the world-frame linear velocity
  ``(p2 - p1) / (t2 - t1)`` and angular velocity ``log(R2 R1^T) / (t2 - t1)``, extrapolated
  from ``T2``. With one estimate, or two further apart than ``max_gap_us``, the pose is held.
- *Autopilot*, when its samples cover both ``t2`` and the prediction time: ATTITUDE
  ``(roll, pitch, yaw)`` (body FRD -> NED) replaces the predicted rotation by ``R2`` times the
  *body-frame* increment ``R_nb(t2)^T R_nb(t)`` carried to the camera through the mount
  rotation ``r_body_camera``; LOCAL_POSITION_NED replaces the position increment (*delta
  odometry*: the relative motion between the two instants from the autopilot's own estimate,
  never its absolute position). The increment is that of the autopilot's *velocity* ``(vx, vy,
  vz)`` integrated over its samples (trapezoids; a sample without velocity contributes its
  position step instead): the autopilot fuses the poses we send, so over seconds its position
  follows a track that slides (by a third over 4 s in the demo's emulator), while its velocity,
  dominated by the flow sensor, follows it by about a tenth. Only increments are used, so the autopilot's local
  origin does not matter, nor does a constant error of its heading (e.g. a compass offset): the
  autopilot's LOCAL_POSITION_NED and ATTITUDE share its heading, so with attitude at ``t2`` the
  position increment is turned by the heading difference between ``T2`` (through the mount)
  and the autopilot's attitude at ``t2``, which puts it into the map's north. The lever arm
  between body and camera is ignored (a few centimetres of rotation-induced motion).
- *Coverage*: samples are interpolated (attitudes geodesically). Outside their span, samples
  with rates (LOCAL_POSITION_NED's ``vx, vy, vz``; ATTITUDE's ``yawspeed``, roll and pitch
  held) are extrapolated along the end's rate up to ``extrapolate_us``; without rates the
  nearest end counts within ``tolerance_us``.
- *Resets*: a position sample that disagrees with the one before it by more than
  ``jump_tolerance_m`` beyond what their velocities explain, or a heading step beyond
  ``heading_jump_tolerance_deg`` of what the yaw rates explain, is a *reset* of the autopilot's
  estimate (e.g. snapped to our first pose). The absolute samples before it are forgotten
  (the anchored height and :meth:`MotionModel.autopilot_c2w` never mix the two sides).
  Increments are bridged across it when the stream went on (the two samples at most
  ``bridge_gap_us`` apart): the odometry integrates the velocity, which a position reset does
  not move, and heading steps are taken out of the attitude the increments use (velocities
  are turned back by them too). Right after our first pose the emulated copter snaps to it;
  without the bridge the next frames fell back to constant velocity between the carried
  global fix and the first tracked pose, and a wrong first step compounded until the track was
  dropped. Across a longer silence (an autopilot reboot) nothing is bridged.
- *Gravity*: :meth:`MotionModel.gravity_camera` gives the down direction in the camera axes
  from the autopilot's roll and pitch at a time (the aligner's tilt prior).
- *Anchored height*: :meth:`MotionModel.anchored_down` is the camera's NED down coordinate at
  a time from the autopilot's ``z`` there plus the offset between our accepted estimates' height
  and the autopilot's, averaged with the time constant ``height_anchor_us`` (exponential
  weights; forgotten at a reset of the autopilot's estimate, kept across :meth:`reset`). A
  height chained frame to frame (last estimate plus the increment) lets a steady pull of
  0.1 m per frame through; the anchor moves only a few per cent of it per second. It is
  independent of our poses when the autopilot's height source is a barometer (ArduPilot's
  ``EK3_SRC1_POSZ = 1``), and still slow to follow them when it is vision.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import torch

from ..frames import R_NED_DRB_SOUTH_BACK
from ..geometry import euler321_to_matrix, so3_log

SOURCE_HOLD = "hold"
SOURCE_VELOCITY = "constant_velocity"
SOURCE_ATTITUDE = "autopilot_attitude"
SOURCE_POSITION = "autopilot_local_position"


@dataclass(frozen=True)
class Prediction:
    """Predicted metric DRB ``c2w`` (3, 4) at ``t_us`` and what it came from: ``rotation`` and
    ``translation`` are each one of the ``SOURCE_*`` names."""

    t_us: int
    c2w: np.ndarray
    rotation: str
    translation: str


# SO(3) exp / log of single float64 matrices, in numpy: a frame makes a few dozen attitude
# lookups (each a geodesic interpolation) and torch's per-call cost was 0.5 ms an exp + log.
# Rodrigues' formulas; series below _SMALL_RAD; the log defers to torch near pi, where the axis
# must come from the symmetric part.
_SMALL_RAD = 1e-4
_NEAR_PI_RAD = 1e-3


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def _exp(w: np.ndarray) -> np.ndarray:
    w = np.asarray(w, dtype=np.float64)
    theta = float(np.linalg.norm(w))
    k = _hat(w)
    if theta < _SMALL_RAD:
        return np.eye(3) + (1.0 - theta * theta / 6.0) * k + (0.5 - theta * theta / 24.0) * (k @ k)
    return np.eye(3) + (np.sin(theta) / theta) * k + ((1.0 - np.cos(theta)) / (theta * theta)) * (k @ k)


def _log(r: np.ndarray) -> np.ndarray:
    r = np.asarray(r, dtype=np.float64)
    axis_sin = 0.5 * np.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])  # sin(theta) * axis
    sin = float(np.linalg.norm(axis_sin))
    theta = float(np.arctan2(sin, 0.5 * (np.trace(r) - 1.0)))
    if theta > np.pi - _NEAR_PI_RAD:
        return so3_log(torch.from_numpy(r)).numpy()
    return axis_sin * ((1.0 + theta * theta / 6.0) if theta < _SMALL_RAD else theta / sin)


def _rz(angle: float) -> np.ndarray:
    """Rotation (3, 3) by ``angle`` radians about the NED down axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rotation(r: np.ndarray, where: str) -> np.ndarray:
    m = np.asarray(r, dtype=np.float64)
    if m.shape != (3, 3) or not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
        raise ValueError(f"{where}: expected a 3 x 3 rotation, got {r!r}")
    return m


def _check_time(t_us: int, where: str) -> int:
    if isinstance(t_us, bool) or not isinstance(t_us, (int, np.integer)) or t_us < 0:
        raise ValueError(f"{where}: expected a non-negative integer time in microseconds, got {t_us!r}")
    return int(t_us)


class _Samples:
    """Time-ordered autopilot samples (rotations (3, 3) or positions (3,), the latter with
    optional velocities (3,)); older-than-last arrivals are dropped."""

    def __init__(self, capacity: int, rotation: bool) -> None:
        self.t: deque[int] = deque(maxlen=capacity)
        self.v: deque[np.ndarray] = deque(maxlen=capacity)
        self.rate: deque[np.ndarray | None] = deque(maxlen=capacity)
        self.rotation = rotation
        self.floor_us: int | None = None  # no sample stands for a time before this (a reset)
        self._times: np.ndarray | None = None  # self.t as an array, rebuilt after a change (lookups outnumber adds)

    def add(self, t_us: int, value: np.ndarray, rate: np.ndarray | None = None) -> bool:
        """Append a sample; False (and dropped) when it is not newer than the last one."""
        if self.t and t_us <= self.t[-1]:
            return False
        self.t.append(t_us)
        self.v.append(value)
        self.rate.append(rate)
        self._times = None
        return True

    def clear_before_last(self) -> None:
        """Keep only the newest sample, the first after a discontinuity: it stands for no earlier time."""
        for q in (self.t, self.v, self.rate):
            last = q[-1]
            q.clear()
            q.append(last)
        self.floor_us = self.t[-1]
        self._times = None

    def at(self, t_us: int, tolerance_us: int, extrapolate_us: int = 0) -> np.ndarray | None:
        """The interpolated sample at ``t_us``; outside the buffered span, the end sample moved
        along its rate (positions with velocities) within ``extrapolate_us``, else the end sample
        itself within ``tolerance_us``; ``None`` beyond, and before a discontinuity's first sample."""
        if not self.t or (self.floor_us is not None and t_us < self.floor_us):
            return None
        if self._times is None:
            self._times = np.fromiter(self.t, dtype=np.int64, count=len(self.t))
        ts = self._times
        if t_us <= ts[0] or t_us >= ts[-1]:
            end = 0 if t_us <= ts[0] else -1
            dt_us = t_us - int(ts[end])
            rate = self.rate[end]
            if rate is not None and abs(dt_us) <= extrapolate_us:
                if self.rotation:  # turned about NED down at the yaw rate; roll and pitch held
                    return _rz(float(rate[0]) * dt_us * 1e-6) @ self.v[end]
                return self.v[end] + rate * (dt_us * 1e-6)
            return self.v[end] if abs(dt_us) <= tolerance_us else None
        i = int(np.searchsorted(ts, t_us, side="right"))
        s = (t_us - ts[i - 1]) / (ts[i] - ts[i - 1])
        a, b = self.v[i - 1], self.v[i]
        if self.rotation:
            return a @ _exp(s * _log(a.T @ b))
        return a + s * (b - a)


class MotionModel:
    """Predicts the camera pose at a frame's time (see the module docstring).

    ``r_ned_drb`` (3, 3): DRB -> NED (:class:`~latitude_edge.frames.GeoReference`);
    ``r_body_camera`` (3, 3): camera axes (x right, y up, z back) -> body FRD axes, the mount
    rotation from the daemon's config, needed for attitude samples; ``max_gap_us``: the largest
    spacing of two estimates a velocity is taken from; ``tolerance_us``: how far outside its
    buffered span an autopilot sample still counts; ``extrapolate_us``: how far a position
    sample with a velocity is extrapolated; ``jump_tolerance_m``: the position discontinuity
    that counts as a reset of the autopilot's estimate; ``bridge_gap_us``: the longest sample
    spacing across which increments bridge a reset; ``capacity``: autopilot samples kept per
    kind (enough to bridge a global fix: ATTITUDE at 50 Hz, 8192 samples are 164 s);
    ``height_anchor_us``: the time constant of the anchored height's offset.
    """

    def __init__(self, r_ned_drb: np.ndarray = R_NED_DRB_SOUTH_BACK, r_body_camera: np.ndarray | None = None,
                 max_gap_us: int = 1_000_000, tolerance_us: int = 50_000, capacity: int = 8192,
                 extrapolate_us: int = 300_000, jump_tolerance_m: float = 0.5, heading_jump_tolerance_deg: float = 1.0,
                 height_anchor_us: int = 20_000_000, bridge_gap_us: int = 250_000) -> None:
        self.r_ned_drb = _rotation(r_ned_drb, "r_ned_drb")
        self.r_body_camera = None if r_body_camera is None else _rotation(r_body_camera, "r_body_camera")
        self.max_gap_us = _check_time(max_gap_us, "max_gap_us")
        self.tolerance_us = _check_time(tolerance_us, "tolerance_us")
        self.extrapolate_us = _check_time(extrapolate_us, "extrapolate_us")
        if isinstance(jump_tolerance_m, bool) or not (isinstance(jump_tolerance_m, (int, float)) and jump_tolerance_m > 0):
            raise ValueError(f"jump_tolerance_m: expected a positive number of metres, got {jump_tolerance_m!r}")
        self.jump_tolerance_m = float(jump_tolerance_m)
        if isinstance(heading_jump_tolerance_deg, bool) or not (isinstance(heading_jump_tolerance_deg, (int, float))
                                                                 and heading_jump_tolerance_deg > 0):
            raise ValueError(f"heading_jump_tolerance_deg: expected a positive number of degrees, got {heading_jump_tolerance_deg!r}")
        self.heading_jump_tolerance_rad = float(np.radians(heading_jump_tolerance_deg))
        self.height_anchor_us = _check_time(height_anchor_us, "height_anchor_us")
        self.bridge_gap_us = _check_time(bridge_gap_us, "bridge_gap_us")
        if self.height_anchor_us == 0:
            raise ValueError("height_anchor_us: expected a positive time constant, got 0")
        self.autopilot_resets = 0
        self._height_offset: tuple[int, float] | None = None  # (t_us of the last update, our down - autopilot z)
        self._estimates: deque[tuple[int, np.ndarray]] = deque(maxlen=2)
        self._attitude = _Samples(capacity, rotation=True)  # absolute, as the autopilot says
        self._position = _Samples(capacity, rotation=False)
        # For increments: the attitude with bridged heading resets taken out, and the velocity
        # integrated (NED m) in that same heading frame.
        self._gyro = _Samples(capacity, rotation=True)
        self._odometry = _Samples(capacity, rotation=False)
        self._heading_steps_rad = 0.0  # bridged heading resets so far, taken out of _gyro / _odometry

    def reset(self) -> None:
        """Forget the estimates (after a relocalisation); autopilot samples are kept."""
        self._estimates.clear()

    @property
    def last(self) -> tuple[int, np.ndarray] | None:
        """The latest accepted ``(t_us, c2w)``, or ``None``."""
        return self._estimates[-1] if self._estimates else None

    def add_estimate(self, t_us: int, c2w: np.ndarray) -> None:
        """An accepted pose ``c2w`` (3, 4) metric DRB at ``t_us`` (strictly after the last one)."""
        t = _check_time(t_us, "estimate t_us")
        pose = np.asarray(c2w, dtype=np.float64)
        if pose.shape != (3, 4) or not np.isfinite(pose).all():
            raise ValueError(f"estimate c2w: expected a finite (3, 4) pose, got shape {pose.shape}")
        if self._estimates and t <= self._estimates[-1][0]:
            raise ValueError(f"estimate t_us: expected a time after {self._estimates[-1][0]}, got {t}")
        self._estimates.append((t, pose.copy()))
        self._update_height_offset(t, pose)

    def _update_height_offset(self, t: int, pose: np.ndarray) -> None:
        pos = self._position.at(t, self.tolerance_us, self.extrapolate_us)
        if pos is None:
            return
        sample = float(self.r_ned_drb[2] @ pose[:, 3]) - float(pos[2])
        if self._height_offset is None:
            self._height_offset = (t, sample)
            return
        t0, offset = self._height_offset
        w = 1.0 - np.exp(-max(t - t0, 0) / self.height_anchor_us)  # an older estimate (a rewind's) weighs nothing
        self._height_offset = (max(t, t0), offset + w * (sample - offset))

    def anchored_down(self, t_us: int) -> float | None:
        """The camera's NED down coordinate (metres) at ``t_us`` from the autopilot's ``z`` and the
        averaged height offset (see the module docstring), or ``None`` without both."""
        if self._height_offset is None:
            return None
        pos = self._position.at(_check_time(t_us, "anchored height t_us"), self.tolerance_us, self.extrapolate_us)
        return None if pos is None else float(pos[2]) + self._height_offset[1]

    def add_attitude(self, t_us: int, roll: float, pitch: float, yaw: float, yaw_rate: float | None = None) -> None:
        """MAVLink ATTITUDE at ``t_us``: body FRD -> NED 3-2-1 Euler angles, radians, and
        optionally its ``yawspeed`` (rad/s; reset detection, see the module docstring)."""
        if self.r_body_camera is None:
            raise ValueError("attitude: the motion model needs r_body_camera (the camera mount) to use attitude samples")
        rpy = np.array([roll, pitch, yaw], dtype=np.float64)
        if not np.isfinite(rpy).all() or (yaw_rate is not None and not np.isfinite(yaw_rate)):
            raise ValueError(f"attitude: expected finite roll, pitch, yaw (and yaw rate), got {rpy.tolist()}, {yaw_rate!r}")
        samples = self._attitude
        before = (samples.t[-1], samples.v[-1], samples.rate[-1]) if samples.t else None
        rate = None if yaw_rate is None else np.array([float(yaw_rate)])
        t = _check_time(t_us, "attitude t_us")
        r_nb = euler321_to_matrix(torch.from_numpy(rpy)).numpy()
        if not samples.add(t, r_nb, rate):
            return
        bridged = True
        if before is not None and rate is not None and before[2] is not None:
            t0, r0, w0 = before
            turned = np.arctan2(r_nb[1, 0], r_nb[0, 0]) - np.arctan2(r0[1, 0], r0[0, 0])
            unexplained = (turned - 0.5 * (w0[0] + rate[0]) * (t - t0) * 1e-6 + np.pi) % (2 * np.pi) - np.pi
            if abs(unexplained) > self.heading_jump_tolerance_rad:
                samples.clear_before_last()
                self.autopilot_resets += 1
                bridged = t - t0 <= self.bridge_gap_us
                if bridged:
                    self._heading_steps_rad += unexplained
        self._gyro.add(t, _rz(-self._heading_steps_rad) @ r_nb, rate)
        if not bridged:
            self._gyro.clear_before_last()

    def add_local_position(self, t_us: int, x: float, y: float, z: float,
                           velocity: tuple[float, float, float] | None = None) -> None:
        """MAVLink LOCAL_POSITION_NED at ``t_us``: north, east, down metres, and optionally its
        ``(vx, vy, vz)`` m/s (extrapolation and reset detection, see the module docstring)."""
        ned = np.array([x, y, z], dtype=np.float64)
        if not np.isfinite(ned).all():
            raise ValueError(f"local position: expected finite x, y, z, got {ned.tolist()}")
        rate = None
        if velocity is not None:
            rate = np.array(velocity, dtype=np.float64)
            if rate.shape != (3,) or not np.isfinite(rate).all():
                raise ValueError(f"local position velocity: expected finite vx, vy, vz, got {velocity!r}")
        samples, odometry = self._position, self._odometry
        before = (samples.t[-1], samples.v[-1], samples.rate[-1]) if samples.t else None
        if not samples.add(_check_time(t_us, "local position t_us"), ned, rate):
            return
        unturn = _rz(-self._heading_steps_rad)  # into the heading frame of the increments
        if before is None:
            odometry.add(t_us, unturn @ ned, None if rate is None else unturn @ rate)
            return
        t0, p0, v0 = before
        dt_s = (t_us - t0) * 1e-6
        rate_u, rate0_u = None if rate is None else unturn @ rate, odometry.rate[-1]  # each turned as it came
        step_u = unturn @ (ned - p0) if rate_u is None or rate0_u is None else 0.5 * (rate0_u + rate_u) * dt_s
        odometry.add(t_us, odometry.v[-1] + step_u, rate_u)
        if rate is not None and v0 is not None and np.linalg.norm(ned - p0 - 0.5 * (v0 + rate) * dt_s) > self.jump_tolerance_m:
            samples.clear_before_last()
            if t_us - t0 > self.bridge_gap_us:
                odometry.clear_before_last()
            self._height_offset = None
            self.autopilot_resets += 1

    def gravity_camera(self, t_us: int) -> np.ndarray | None:
        """The down direction (3,) in the camera axes at ``t_us`` from the autopilot's roll and
        pitch (the mount's ``r_body_camera``), or ``None`` without an attitude sample there."""
        att = self._gyro.at(_check_time(t_us, "gravity t_us"), self.tolerance_us)  # heading steps leave row 2 alone
        if att is None:
            return None
        return self.r_body_camera.T @ att[2]  # R_bc^T R_nb^T e_down; row 2 of R_nb is R_nb^T e_down

    def _heading_correction(self, t2: int, r2: np.ndarray) -> np.ndarray:
        """Rotation (3, 3, NED) from the increments' heading frame (the autopilot's, bridged
        heading resets taken out) to the map's at ``t2``: about down by (heading of ``r2``
        through the mount) - (that frame's heading); identity without attitude at ``t2``."""
        att = self._gyro.at(t2, self.tolerance_us, self.extrapolate_us) if self.r_body_camera is not None else None
        if att is None:
            return np.eye(3)
        ours = self.r_ned_drb @ r2 @ self.r_body_camera.T
        return _rz(np.arctan2(ours[1, 0], ours[0, 0]) - np.arctan2(att[1, 0], att[0, 0]))

    def predict(self, t_us: int) -> Prediction:
        """The pose at ``t_us``; raises ``ValueError`` before the first estimate."""
        t = _check_time(t_us, "prediction t_us")
        if not self._estimates:
            raise ValueError("motion model: no estimate yet (add_estimate after a global fix)")
        t2, pose2 = self._estimates[-1]
        r2, p2 = pose2[:, :3], pose2[:, 3]
        rot, trans = r2, p2
        rot_src = trans_src = SOURCE_HOLD
        if len(self._estimates) == 2 and 0 < t2 - self._estimates[0][0] <= self.max_gap_us:
            t1, pose1 = self._estimates[0]
            s = (t - t2) / (t2 - t1)
            rot = _exp(s * _log(r2 @ pose1[:, :3].T)) @ r2
            trans = p2 + s * (p2 - pose1[:, 3])
            rot_src = trans_src = SOURCE_VELOCITY
        rot_ap, trans_ap = self._increments(t2, pose2, t)
        if rot_ap is not None:
            rot, rot_src = rot_ap, SOURCE_ATTITUDE
        if trans_ap is not None:
            trans, trans_src = trans_ap, SOURCE_POSITION
        return Prediction(t, np.concatenate([rot, trans[:, None]], 1), rot_src, trans_src)

    def autopilot_c2w(self, t_us: int) -> np.ndarray | None:
        """The camera pose (3, 4) metric DRB at ``t_us`` from the autopilot's *absolute* ATTITUDE
        and LOCAL_POSITION_NED (through the mount; the lever arm ignored), or ``None`` without
        both there. Only meaningful once the autopilot's frame is the map's (it fuses our poses
        with the map's geo-reference as its origin); the motion model itself uses increments only."""
        t = _check_time(t_us, "autopilot pose t_us")
        att = self._attitude.at(t, self.tolerance_us, self.extrapolate_us) if self.r_body_camera is not None else None
        pos = self._position.at(t, self.tolerance_us, self.extrapolate_us)
        if att is None or pos is None:
            return None
        return np.concatenate([self.r_ned_drb.T @ att @ self.r_body_camera, (self.r_ned_drb.T @ pos)[:, None]], 1)

    def carry(self, t_from: int, c2w: np.ndarray, t_to: int, extrapolate_us: int | None = None) -> np.ndarray | None:
        """``c2w`` (3, 4) metric DRB at ``t_from`` carried to ``t_to`` by the autopilot's attitude
        and position increments alone (e.g. the last tracked pose to a relocalisation's frame),
        or ``None`` when the samples do not cover both times. ``extrapolate_us`` (default the
        model's) is how far past the newest samples their rates are followed, e.g. to carry a
        pose to where the vehicle will be when a keyframe render finishes."""
        pose = np.asarray(c2w, dtype=np.float64)
        reach = self.extrapolate_us if extrapolate_us is None else _check_time(extrapolate_us, "carry extrapolate_us")
        rot, trans = self._increments(_check_time(t_from, "carry t_from"), pose, _check_time(t_to, "carry t_to"), reach)
        return None if rot is None or trans is None else np.concatenate([rot, trans[:, None]], 1)

    def _increments(self, t2: int, pose2: np.ndarray, t: int,
                    extrapolate_us: int | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """The rotation and camera position at ``t`` from ``pose2`` at ``t2`` and the autopilot's
        increments between them (see the module docstring; ``t``'s samples extrapolated within
        ``extrapolate_us``, default the model's); ``None`` for a kind not covered."""
        r2, p2 = pose2[:, :3], pose2[:, 3]
        rot = trans = None
        reach = self.extrapolate_us if extrapolate_us is None else extrapolate_us
        att_then = self._gyro.at(t2, self.tolerance_us, self.extrapolate_us)
        att_now = self._gyro.at(t, self.tolerance_us, reach)
        if att_then is not None and att_now is not None:
            c = self.r_body_camera
            rot = r2 @ c.T @ att_then.T @ att_now @ c
        pos_then = self._odometry.at(t2, self.tolerance_us, self.extrapolate_us)
        pos_now = self._odometry.at(t, self.tolerance_us, reach)
        if pos_then is not None and pos_now is not None:
            trans = p2 + self.r_ned_drb.T @ self._heading_correction(t2, r2) @ (pos_now - pos_then)
        return rot, trans
