"""Helpers of the SITL tests: a hand-driven VPE sender and the truth of the simulated vehicle.

:class:`VpeSender` plays the companion computer byte by byte (pymavlink's v2.0 dialect), so a
test can send exactly the good or bad stream it wants to the autopilot emulator.
"""

from __future__ import annotations

import math
import select
import socket
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from latitude_edge.sim.sim_clock import SimClock
from latitude_edge.sim.vehicle import Trajectory
from latitude_edge.sim.vpe_rules import Truth

ORIGIN_E7_MM = (473769000, 85417000, 408000)
GOOD_COVARIANCE = np.diag([0.3**2, 0.3**2, 0.4**2, 0.02**2, 0.02**2, 0.03**2])


def urt(cov: np.ndarray) -> list[float]:
    """6x6 -> the 21-float upper-right triangle, row-major."""
    return [float(cov[i, j]) for i in range(6) for j in range(i, 6)]


def vehicle_truth(trajectory: Trajectory, clock: SimClock):
    """``truth(usec)`` of the vehicle point for capture times on ``clock``'s daemon time."""
    def truth(usec: int) -> Truth:
        s = trajectory.state(clock.sim_us(usec))
        return Truth(s.position_ned_m, s.r_ned_body)
    return truth


class VpeSender:
    """A UDP companion (sysid 1, compid 197) talking to the emulator on ``port``."""

    def __init__(self, port: int, compid: int = 197) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._sock.bind(("127.0.0.1", 0))
        self._dest = ("127.0.0.1", port)
        self.mav = mavlink2.MAVLink(None, srcSystem=1, srcComponent=compid)
        self._parser = mavlink2.MAVLink(None)
        self._parser.robust_parsing = True
        self.received: list[mavlink2.MAVLink_message] = []

    def send(self, msg: mavlink2.MAVLink_message) -> None:
        self._sock.sendto(msg.pack(self.mav), self._dest)
        self.mav.seq = (self.mav.seq + 1) % 256

    def heartbeat(self) -> None:
        self.send(self.mav.heartbeat_encode(mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 4))

    def origin(self, origin: tuple[int, int, int] = ORIGIN_E7_MM) -> None:
        self.send(self.mav.set_gps_global_origin_encode(1, *origin, 0))

    def pose(self, usec: int, position: np.ndarray, rpy: np.ndarray, cov: list[float], reset_counter: int = 0) -> None:
        self.send(self.mav.vision_position_estimate_encode(usec, *(float(v) for v in position), *(float(v) for v in rpy),
                                                           cov, reset_counter))

    def true_pose(self, truth, usec: int, cov: list[float], reset_counter: int = 0, offset_m: float = 0.0) -> None:
        t = truth(usec)
        yaw = math.atan2(t.r_ned_body[1, 0], t.r_ned_body[0, 0])
        pitch = math.atan2(-t.r_ned_body[2, 0], math.hypot(t.r_ned_body[0, 0], t.r_ned_body[1, 0]))
        roll = math.atan2(t.r_ned_body[2, 1], t.r_ned_body[2, 2])
        self.pose(usec, t.position_ned_m + np.array([offset_m, 0.0, 0.0]), np.array([roll, pitch, yaw]), cov, reset_counter)

    def drain(self, seconds: float = 0.0) -> list[mavlink2.MAVLink_message]:
        """Read what the emulator sent (waiting up to ``seconds``)."""
        deadline = time.monotonic() + seconds
        while True:
            left = max(0.0, deadline - time.monotonic())
            if not select.select([self._sock], [], [], left)[0]:
                return self.received
            data, _ = self._sock.recvfrom(65535)
            self.received += [m for m in self._parser.parse_buffer(data) or () if m.get_type() != "BAD_DATA"]

    def close(self) -> None:
        self._sock.close()


class TruthLocaliser:
    """TEST DOUBLE: returns the true camera pose of the frame's capture time, read from the
    simulated vehicle (a side channel; it never looks at the image). It drives the link, state
    machine and emulator in SITL tests without the demo assets; the real pipeline implements
    the same protocol."""

    def __init__(self, trajectory: Trajectory, clock: SimClock, cfg, noise_m: float = 0.02, seed: int = 0) -> None:
        self._trajectory, self._clock, self._cfg = trajectory, clock, cfg
        self._geo = cfg.geo_reference.to_geo_reference()
        self._noise_m = noise_m  # like a real estimate, never bit-identical twice (rule 18)
        self._rng = np.random.default_rng(seed)
        self._tracking = False
        self.resets = 0
        self.seen_usec: list[int] = []

    def process(self, frame, control):
        from latitude_edge.daemon.localiser import FixKind, LocalisationResult
        from latitude_edge.sim.camera_publisher import camera_c2w

        self.seen_usec.append(frame.capture_usec)
        s = self._trajectory.state(self._clock.sim_us(frame.capture_usec))
        kind = FixKind.TRACK if self._tracking else FixKind.GLOBAL
        self._tracking = True
        cov = np.diag([0.3**2] * 3 + [0.02**2] * 3)
        c2w = camera_c2w(s.position_ned_m, s.r_ned_body, self._cfg.mount, self._geo)
        c2w[:, 3] += self._rng.normal(0.0, self._noise_m, 3)
        return LocalisationResult(c2w, cov, 0.001, kind)

    def reset(self) -> None:
        self.resets += 1
        self._tracking = False
