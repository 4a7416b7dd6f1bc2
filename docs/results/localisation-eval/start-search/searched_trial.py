"""What polish_states.py and repolish.py share: the `searched` trial runner on the demo map and
the seed-0 test flight, a trial's spec (Table IV's 8 m + 8 deg start, manifold + TDLF at alpha0
40 %), and the pixel generator's state as text. Imported from the scripts beside it."""
import base64
from pathlib import Path

import torch

from latitude_edge.dataset import load_dataset
from latitude_edge.evaluation.plan import TrialSpec
from latitude_edge.evaluation.runner import TrialRunner
from latitude_edge.maps.tile_pack import load_map
from latitude_edge.refine.config import preset

MAP = "latitude_edge/assets/demo/map"


def searched_runner() -> TrialRunner:
    """A trial runner with the `searched` preset, one torch thread (run from the repository root)."""
    torch.set_num_threads(1)
    _, renderer = load_map(MAP)
    return TrialRunner(load_dataset(Path("runs/testflight-seed0"), ("test",)), renderer, preset("searched"))


def trial_spec(image: str, seed: int) -> TrialSpec:
    """The 8 m + 8 deg manifold + TDLF trial of ``image`` with ``seed``, as trials.json ran it."""
    return TrialSpec(f"IV/8 m + 8 deg/latitude/{image}", "IV", "8 m + 8 deg", "latitude", image, seed,
                     direction="horizontal", translation_m=8.0, rotation_deg=8.0, alpha0=0.4)


def generator_text(generator: torch.Generator) -> str:
    """``generator``'s state as base64."""
    return base64.b64encode(generator.get_state().numpy().tobytes()).decode()


def generator_state(text: str) -> torch.Tensor:
    """The state (uint8 tensor) that :func:`generator_text` wrote."""
    return torch.frombuffer(bytearray(base64.b64decode(text)), dtype=torch.uint8)
