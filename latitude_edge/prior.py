"""The onboard pose prior: the regressor's ONNX contract and an onnxruntime runner.

The regressor (trained by ``latitude-export train-regressor`` or imported from DFNet) is
exported to ONNX with this contract, version :data:`CONTRACT_VERSION`:

- one input :data:`INPUT_NAME`: float32 (N, 3, H, W) RGB in [0, 1], H x W fixed and written to
  the metadata (any input normalisation happens inside the graph and is recorded there);
- outputs :data:`POSITION_OUTPUT` (N, 3): camera centre in the **metric DRB map frame**
  (x down, y right, z back), metres; :data:`QUATERNION_OUTPUT` (N, 4): unit quaternion
  ``(w, x, y, z)`` with ``w >= 0`` of the camera-to-world rotation, camera axes x right, y up,
  z back (as every c2w in this project);
- ``metadata_props`` holding :meth:`PriorContract.to_metadata`.

This module imports neither torch nor the training code: only numpy, OpenCV and onnxruntime.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import onnxruntime as ort

CONTRACT_NAME = "latitude-edge/pose-prior"
CONTRACT_VERSION = "1"
INPUT_NAME = "image"
POSITION_OUTPUT = "position"
QUATERNION_OUTPUT = "quaternion"
#: Identifier of the frame of :data:`POSITION_OUTPUT` written to the metadata.
POSITION_FRAME = "map_drb_metric_m"
#: Identifier of the meaning of :data:`QUATERNION_OUTPUT` written to the metadata.
ROTATION_CONVENTION = "c2w_quat_wxyz_camera_right_up_back"
INPUT_FORMAT = "float32 NCHW RGB in [0, 1]"


class PriorContractError(ValueError):
    """An ONNX file does not follow the pose-prior contract (the message names file and key)."""


@dataclass(frozen=True)
class PriorContract:
    """What an exported regressor promises: input size (pixels), the per-channel RGB
    normalisation ``(x - mean) / std`` applied *inside* the graph, and a free-text source."""

    input_height: int
    input_width: int
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    source: str

    def to_metadata(self) -> dict[str, str]:
        """The ONNX ``metadata_props`` entries (all strings)."""
        return {
            "contract": CONTRACT_NAME,
            "contract_version": CONTRACT_VERSION,
            "input_name": INPUT_NAME,
            "input_height": str(self.input_height),
            "input_width": str(self.input_width),
            "input_format": INPUT_FORMAT,
            "normalisation": json.dumps({"mean": list(self.mean), "std": list(self.std), "applied": "inside the graph"}),
            "position_frame": POSITION_FRAME,
            "rotation": ROTATION_CONVENTION,
            "source": self.source,
        }

    @classmethod
    def from_metadata(cls, meta: dict[str, str], where: str) -> "PriorContract":
        """Validate ``metadata_props``; errors name ``where`` (the file) and the key."""
        expected = {"contract": CONTRACT_NAME, "contract_version": CONTRACT_VERSION, "input_name": INPUT_NAME,
                    "input_format": INPUT_FORMAT, "position_frame": POSITION_FRAME, "rotation": ROTATION_CONVENTION}
        for key, value in expected.items():
            if key not in meta:
                raise PriorContractError(f"{where}: metadata key {key!r} is missing (expected {value!r})")
            if meta[key] != value:
                raise PriorContractError(f"{where}: metadata key {key!r}: expected {value!r}, got {meta[key]!r}")
        size = [_positive_int(meta, key, where) for key in ("input_height", "input_width")]
        norm = _normalisation(meta, where)
        return cls(size[0], size[1], norm["mean"], norm["std"], meta.get("source", ""))


def _positive_int(meta: dict[str, str], key: str, where: str) -> int:
    if key not in meta:
        raise PriorContractError(f"{where}: metadata key {key!r} is missing (expected a positive integer)")
    try:
        value = int(meta[key])
    except ValueError:
        value = 0
    if value <= 0:
        raise PriorContractError(f"{where}: metadata key {key!r}: expected a positive integer, got {meta[key]!r}")
    return value


def _normalisation(meta: dict[str, str], where: str) -> dict[str, tuple[float, float, float]]:
    if "normalisation" not in meta:
        raise PriorContractError(f"{where}: metadata key 'normalisation' is missing (expected JSON with mean and std)")
    try:
        d = json.loads(meta["normalisation"])
        out = {k: tuple(float(x) for x in d[k]) for k in ("mean", "std")}
        ok = all(len(v) == 3 for v in out.values()) and all(s > 0 for s in out["std"])
    except (ValueError, TypeError, KeyError):
        ok = False
    if not ok:
        raise PriorContractError(f"{where}: metadata key 'normalisation': expected JSON with 3 'mean' and 3 positive 'std' "
                                 f"values, got {meta['normalisation']!r}")
    return out


@dataclass(frozen=True)
class PriorEstimate:
    """A prior pose: ``position_m`` (3,) metric DRB metres, ``quaternion_wxyz`` (4,) unit, and
    ``c2w_metric`` (3, 4) ``[R | t]`` (camera x right, y up, z back); all float64."""

    position_m: np.ndarray
    quaternion_wxyz: np.ndarray
    c2w_metric: np.ndarray


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Quaternion (4,) ``(w, x, y, z)`` (normalised here) -> rotation (3, 3), numpy float64.

    The numpy twin of :func:`latitude_edge.geometry.quat_to_matrix` (which needs torch).
    """
    w, x, y, z = np.asarray(q, dtype=np.float64) / max(float(np.linalg.norm(q)), 1e-12)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def prepare_image(rgb: np.ndarray, height: int, width: int) -> np.ndarray:
    """An RGB image (H0, W0, 3), uint8 or float in [0, 1] -> float32 (height, width, 3) in [0, 1].

    Resizes with ``cv2.INTER_AREA`` (no crop) when the size differs; training uses this too, so
    real and onboard images are preprocessed identically.
    """
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"image: expected an (H, W, 3) RGB array, got shape {a.shape}")
    if a.dtype == np.uint8:
        a = a.astype(np.float32) * np.float32(1 / 255)
    elif np.issubdtype(a.dtype, np.floating):
        a = a.astype(np.float32, copy=False)
        lo, hi = float(a.min()), float(a.max())
        if not (0.0 <= lo and hi <= 1.0):
            raise ValueError(f"image: expected float values in [0, 1], got range [{lo}, {hi}]")
    else:
        raise ValueError(f"image: expected uint8 or float in [0, 1], got dtype {a.dtype}")
    if a.shape[:2] != (height, width):
        a = cv2.resize(a, (width, height), interpolation=cv2.INTER_AREA)
    return a


class PosePrior:
    """Runs an exported regressor with onnxruntime on the CPU (``threads`` intra-op threads).

    The constructor validates the metadata contract and the graph's input/output signature and
    raises :class:`PriorContractError` naming the file and the offending key.
    """

    def __init__(self, onnx_path: str | Path, threads: int = 1) -> None:
        path = Path(onnx_path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such ONNX file")
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        try:
            self._session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        except Exception as e:  # onnxruntime raises several unrelated types for bad files
            raise PriorContractError(f"{path}: not a loadable ONNX model ({e})") from None
        self.path = path
        self.contract = PriorContract.from_metadata(self._session.get_modelmeta().custom_metadata_map, str(path))
        self._check_signature()

    def _check_signature(self) -> None:
        c, where = self.contract, str(self.path)
        inputs = self._session.get_inputs()
        if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
            raise PriorContractError(f"{where}: expected one graph input named {INPUT_NAME!r}, got {[i.name for i in inputs]}")
        if list(inputs[0].shape[1:]) != [3, c.input_height, c.input_width]:
            raise PriorContractError(f"{where}: input {INPUT_NAME!r}: expected shape [N, 3, {c.input_height}, {c.input_width}] "
                                     f"(metadata input_height/input_width), got {inputs[0].shape}")
        outputs = {o.name: o.shape for o in self._session.get_outputs()}
        for name, dim in ((POSITION_OUTPUT, 3), (QUATERNION_OUTPUT, 4)):
            if name not in outputs or len(outputs[name]) != 2 or outputs[name][1] != dim:
                raise PriorContractError(f"{where}: expected an output {name!r} of shape [N, {dim}], got outputs {outputs}")

    def run_batch(self, batch: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Raw contract call: float32 (N, 3, H, W) in [0, 1] -> position (N, 3) m, quaternion (N, 4)."""
        position, quaternion = self._session.run([POSITION_OUTPUT, QUATERNION_OUTPUT], {INPUT_NAME: batch})
        return position, quaternion

    def predict(self, rgb: np.ndarray) -> PriorEstimate:
        """Pose prior for one RGB frame (H, W, 3), uint8 or float32 in [0, 1], any size."""
        image = prepare_image(rgb, self.contract.input_height, self.contract.input_width)
        position, quaternion = self.run_batch(np.ascontiguousarray(image.transpose(2, 0, 1)[None]))
        p = position[0].astype(np.float64)
        q = quaternion[0].astype(np.float64)
        q = q / max(float(np.linalg.norm(q)), 1e-12)
        return PriorEstimate(p, q, np.concatenate([quaternion_to_rotation(q), p[:, None]], 1))
