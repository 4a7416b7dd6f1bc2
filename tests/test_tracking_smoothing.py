"""The causal position smoother: what it averages, and every case where it must not."""

import math

import numpy as np
import pytest

from latitude_edge.tracking.smoothing import PositionSmoother, SmoothingConfig

DT_US = 66_667  # 15 Hz


def _pose(position) -> np.ndarray:
    return np.concatenate([np.eye(3), np.asarray(position, dtype=np.float64)[:, None]], 1)


def _odometry(velocity):
    """carry() of a vehicle flying at ``velocity`` (m/s, DRB), known exactly."""
    v = np.asarray(velocity, dtype=np.float64)

    def carry(t_from, c2w, t_to):
        out = np.array(c2w, dtype=np.float64)
        out[:, 3] += v * (t_to - t_from) * 1e-6
        return out
    return carry


def _fly(smoother, errors, velocity=(0.0, 5.0, 0.0), carry=None):
    """Sent-position errors for frames whose tracked positions are the truth plus ``errors``."""
    carry = carry or _odometry(velocity)
    sent = []
    for k, e in enumerate(errors):
        truth = np.asarray(velocity) * k * DT_US * 1e-6
        c2w, _ = smoother.update(k * DT_US, _pose(truth + e), carry)
        sent.append(c2w[:, 3] - truth)
    return np.array(sent)


def test_averages_frame_noise_with_exact_odometry():
    rng = np.random.default_rng(0)
    errors = rng.normal(0, 0.1, (600, 3))
    sent = _fly(PositionSmoother(SmoothingConfig(time_constant_s=1.0)), errors)
    raw = np.linalg.norm(errors, axis=1).mean()
    smoothed = np.linalg.norm(sent[30:], axis=1).mean()
    # An exponential filter of white noise keeps a variance fraction gain / (2 - gain).
    gain = 1 - math.exp(-DT_US * 1e-6 / 1.0)
    assert smoothed == pytest.approx(raw * math.sqrt(gain / (2 - gain)), rel=0.25)
    assert smoothed < 0.3 * raw


def test_first_step_weight_is_the_time_constant_gain():
    smoother = PositionSmoother(SmoothingConfig(time_constant_s=2.0))
    carry = _odometry((0.0, 0.0, 0.0))
    smoother.update(0, _pose([0.0, 0.0, 0.0]), carry)
    c2w, smoothed = smoother.update(100_000, _pose([0.0, 0.3, 0.0]), carry)
    assert smoothed
    assert c2w[1, 3] == pytest.approx(0.3 * (1 - math.exp(-0.05)))
    np.testing.assert_array_equal(c2w[:, :3], np.eye(3))  # the rotation is always the frame's


def test_off_by_default_sends_the_frame():
    errors = np.random.default_rng(1).normal(0, 0.1, (20, 3))
    np.testing.assert_allclose(_fly(PositionSmoother(), errors), errors, atol=1e-12)


@pytest.mark.parametrize("case", ["gap", "no_odometry", "innovation", "reset"])
def test_restarts_from_the_frame(case):
    cfg = SmoothingConfig(time_constant_s=1.0, max_gap_s=0.5, max_innovation_m=0.5)
    smoother = PositionSmoother(cfg)
    carry = _odometry((0.0, 0.0, 0.0))
    smoother.update(0, _pose([0.0, 0.0, 0.0]), carry)
    t, frame = DT_US, _pose([0.0, 0.2, 0.0])
    if case == "gap":
        t = 600_000
    elif case == "no_odometry":
        carry = lambda *_: None  # noqa: E731
    elif case == "innovation":
        frame = _pose([0.0, 0.6, 0.0])
    else:
        smoother.reset()
    c2w, smoothed = smoother.update(t, frame, carry)
    assert not smoothed
    np.testing.assert_array_equal(c2w, frame)
    # ... and the next frame smooths from there.
    c2w, smoothed = smoother.update(t + DT_US, frame, _odometry((0.0, 0.0, 0.0)))
    assert smoothed and c2w[1, 3] == pytest.approx(frame[1, 3])


def test_follows_the_odometry_between_frames():
    # A biased odometry drags the filter by at most its bias times the time constant.
    cfg = SmoothingConfig(time_constant_s=1.0)
    drift = 0.02  # m/s of odometry error
    carry = _odometry((0.0, 5.0 + drift, 0.0))
    sent = _fly(PositionSmoother(cfg), np.zeros((300, 3)), carry=carry)
    assert sent[-1, 1] == pytest.approx(drift * 1.0, rel=0.1)


@pytest.mark.parametrize("field, value", [("time_constant_s", -1.0), ("time_constant_s", float("nan")), ("max_gap_s", 0.0),
                                          ("max_innovation_m", -0.1), ("time_constant_s", True)])
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"smoothing.{field}"):
        SmoothingConfig(**{field: value})
