"""Hypothesis strategies and reference formulas shared by the geometry, frames and camera tests.

The reference helpers here are written independently of ``latitude_edge`` (numpy, textbook
formulas) so that the tests compare the package against something it does not compute itself.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import settings
from hypothesis import strategies as st

#: Fixed, bounded profile: every run draws the same examples and the files stay fast.
PROFILE = settings(derandomize=True, max_examples=40, deadline=None, database=None)

_unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def unit_vectors(draw) -> np.ndarray:
    """A unit 3-vector (float64), drawn away from the degenerate zero vector."""
    v = np.array([draw(_unit), draw(_unit), draw(_unit)])
    n = np.linalg.norm(v)
    if n < 1e-3:
        v, n = np.array([0.0, 0.0, 1.0]), 1.0
    return v / n


#: Rotation angles in [0, pi] that include the delicate regions near 0 and near pi.
angles = st.one_of(
    st.floats(0.0, 1e-6),
    st.floats(1e-6, 1e-2),
    st.floats(0.0, math.pi),
    st.floats(math.pi - 1e-3, math.pi - 1e-9),
    st.sampled_from([0.0, 1e-12, 1e-8, 1e-4, 0.1, math.pi / 2, math.pi - 1e-6]),
)


@st.composite
def rotation_vectors(draw, max_angle_exclusive_pi: bool = True) -> np.ndarray:
    """Axis * angle (float64, 3) with angle in [0, pi) (or [0, pi] if the flag is False)."""
    angle = draw(angles)
    if max_angle_exclusive_pi:
        angle = min(angle, math.pi - 1e-9)
    return draw(unit_vectors()) * angle


@st.composite
def quaternions(draw) -> np.ndarray:
    """A unit quaternion ``(w, x, y, z)`` (float64), any sign."""
    q = np.array([draw(_unit) for _ in range(4)])
    n = np.linalg.norm(q)
    if n < 1e-3:
        q, n = np.array([1.0, 0.0, 0.0, 0.0]), 1.0
    return q / n


def ref_quat_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation of a unit quaternion by ``(w^2 - |u|^2) I + 2 u u^T + 2 w [u]x`` (textbook)."""
    w, u = q[0], q[1:]
    return (w * w - u @ u) * np.eye(3) + 2 * np.outer(u, u) + 2 * w * ref_hat(u)


def ref_hat(u: np.ndarray) -> np.ndarray:
    """Cross-product matrix of a 3-vector."""
    return np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])


@st.composite
def rotations(draw) -> np.ndarray:
    """A rotation matrix (float64, 3x3) from a uniformly drawn quaternion."""
    return ref_quat_matrix(draw(quaternions()))


@st.composite
def poses(draw, scale: float = 100.0) -> np.ndarray:
    """A 3x4 ``[R | t]`` (float64) with translation entries in [-scale, scale] metres."""
    t = np.array([draw(st.floats(-scale, scale)) for _ in range(3)])
    return np.concatenate([draw(rotations()), t[:, None]], 1)
