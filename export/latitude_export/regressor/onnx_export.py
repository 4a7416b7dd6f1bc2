"""Export a pose network to the onboard ONNX contract (:mod:`latitude_edge.prior`) and check it.

The network must map float32 (N, 3, H, W) RGB in [0, 1] to ``(position (N, 3) metric DRB
metres, quaternion (N, 4) unit (w, x, y, z) c2w)``, as :class:`~.network.PoseRegressor` and
:class:`~.dfnet.DFNetPrior` do. The batch dimension is dynamic; H x W is fixed by the contract.
The legacy TorchScript exporter is used (``dynamo=False``: the dynamo one needs onnxscript).
"""

from __future__ import annotations

import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import onnx
import torch
from torch import nn

from latitude_edge.prior import INPUT_NAME, POSITION_OUTPUT, QUATERNION_OUTPUT, PosePrior, PriorContract

PARITY_TOLERANCE = 1e-4
#: Relative part of the position bound (about 8 float32 ulps): positions are metres of a city map
#: (hundreds of metres), where float32 itself resolves ~3e-5 m at 256 m and torch's own fp32
#: result differs from its fp64 one by ~1e-4 m, so an absolute 1e-4 m alone rejects exact exports.
POSITION_RTOL = 1e-6


class ParityError(RuntimeError):
    """ONNX and torch outputs differ by more than the tolerance."""


def export_prior(model: nn.Module, out_path: str | Path, contract: PriorContract, opset: int = 17) -> Path:
    """Write ``model`` (put in eval mode) as ONNX with ``contract`` in its ``metadata_props``."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    model.eval()
    dummy = torch.rand(1, 3, contract.input_height, contract.input_width, generator=torch.Generator().manual_seed(0))
    batch = {0: "batch"}
    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # "legacy TorchScript-based ONNX export"
        torch.onnx.export(
            model, (dummy,), buffer, input_names=[INPUT_NAME], output_names=[POSITION_OUTPUT, QUATERNION_OUTPUT],
            dynamic_axes={INPUT_NAME: batch, POSITION_OUTPUT: batch, QUATERNION_OUTPUT: batch},
            opset_version=opset, dynamo=False,
        )
    proto = onnx.load_from_string(buffer.getvalue())
    for key, value in contract.to_metadata().items():
        proto.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))
    return out


@dataclass(frozen=True)
class Parity:
    """Largest |onnx - torch| over a random batch: position (metres) and quaternion (sign-free),
    and the largest |position| coordinate of the torch output (metres), which scales the bound."""

    position_max_abs_m: float
    quaternion_max_abs: float
    position_magnitude_m: float = 0.0

    @property
    def max_abs(self) -> float:
        """The larger of the two differences."""
        return max(self.position_max_abs_m, self.quaternion_max_abs)

    def position_bound_m(self, tolerance: float = PARITY_TOLERANCE, rtol: float = POSITION_RTOL) -> float:
        """Allowed position difference (metres): ``tolerance + rtol * position_magnitude_m``."""
        return tolerance + rtol * self.position_magnitude_m

    def within(self, tolerance: float = PARITY_TOLERANCE, rtol: float = POSITION_RTOL) -> bool:
        """Quaternion difference <= ``tolerance`` and position difference <= :meth:`position_bound_m`."""
        return self.quaternion_max_abs <= tolerance and self.position_max_abs_m <= self.position_bound_m(tolerance, rtol)

    def describe(self) -> str:
        """One line for the console."""
        return (f"parity: max |onnx - torch| = {self.max_abs:.3g} (position {self.position_max_abs_m:.3g} m of "
                f"{self.position_magnitude_m:.3g} m, bound {self.position_bound_m():.3g} m; quaternion {self.quaternion_max_abs:.3g}, "
                f"bound {PARITY_TOLERANCE:g})")


def check_parity(model: nn.Module, onnx_path: str | Path, batch: int = 2, seed: int = 0,
                 tolerance: float = PARITY_TOLERANCE, rtol: float = POSITION_RTOL) -> Parity:
    """Run torch and onnxruntime (through :class:`~latitude_edge.prior.PosePrior`, which also
    validates the contract) on ``batch`` seeded random images; raise :class:`ParityError` when
    not :meth:`Parity.within` ``tolerance`` / ``rtol``. Quaternions are compared up to sign
    (``q`` and ``-q`` are one rotation)."""
    prior = PosePrior(onnx_path)
    c = prior.contract
    x = torch.rand(batch, 3, c.input_height, c.input_width, generator=torch.Generator().manual_seed(seed))
    with torch.no_grad():
        p_torch, q_torch = model.eval()(x)
    p_onnx, q_onnx = prior.run_batch(x.numpy())
    p_diff = float((torch.from_numpy(p_onnx) - p_torch).abs().max())
    q_a, q_b = torch.from_numpy(q_onnx), q_torch
    q_diff = float(torch.minimum((q_a - q_b).abs().amax(-1), (q_a + q_b).abs().amax(-1)).max())
    parity = Parity(p_diff, q_diff, float(p_torch.abs().max()))
    if not parity.within(tolerance, rtol):
        raise ParityError(f"{onnx_path}: ONNX output differs from torch beyond the bound ({parity.describe()})")
    return parity
