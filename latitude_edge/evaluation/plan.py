"""Which trials each of the paper's tables needs (latitude-paper.tex §V, Tables I-IV).

- Table I (global localisation on a test flight): per image, the regressor's prior, then iNeRF
  and LATITUDE refining from that prior.
- Table II: initial translation error 4, 8, 12, 16 m (rotation 0); Table III: initial rotation
  error 4, 8, 12, 16 degrees (translation 0); rows iNeRF-style (no manifold, no TDLF),
  manifold only, manifold + TDLF.
- Table IV: LATITUDE with alpha0 = 0, 10, 30, 40, 50, 70 % of L at 8 m and 8 degrees.

Every method of one (table, condition, image) starts from the same pose: the perturbation seed
depends on those three only (and Table IV uses one start per image for every alpha0), so the
rows of a table are paired comparisons.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass

import numpy as np

from .perturbation import DIRECTIONS

TABLES = ("I", "II", "III", "IV")
#: Initial errors of Tables II (metres) and III (degrees).
ABLATION_LEVELS = (4.0, 8.0, 12.0, 16.0)
#: Rows of Tables II and III: method -> (manifold optimisation, TDLF), as the paper's columns.
ABLATION_METHODS: dict[str, tuple[bool, bool]] = {"inerf": (False, False), "manifold": (True, False), "latitude": (True, True)}
#: Rows of Table I; "regressor" is the prior alone.
TABLE_ONE_METHODS = ("regressor", "inerf", "latitude")
#: Table IV's alpha0 values (fractions of L) and its initial error (metres, degrees).
ALPHA0S = (0.0, 0.1, 0.3, 0.4, 0.5, 0.7)
ALPHA_TABLE_ERROR = (8.0, 8.0)
#: The method that is "ours".
OURS = "latitude"


@dataclass(frozen=True)
class TrialSpec:
    """One refinement (or prior) to run.

    ``key``: unique ``table/condition/method/image``; ``condition``: a label of the table row
    group (``"8 m"``, ``"8 deg"``, ``"alpha0 40%"``, ``"prior"``). ``translation_m`` /
    ``rotation_deg``: the requested initial error from the truth (``None`` for Table I, which
    starts from the regressor's prior); ``alpha0``: TDLF start (fraction of L) or ``None`` for
    the method's default; ``direction``: how the translation is drawn
    (:func:`~latitude_edge.evaluation.perturbation.perturb_pose`); ``seed``: perturbation and
    pixel-sampling seed.
    """

    key: str
    table: str
    condition: str
    method: str
    image: str
    seed: int
    translation_m: float | None = None
    rotation_deg: float | None = None
    alpha0: float | None = None
    direction: str = "horizontal"

    def to_dict(self) -> dict:
        """JSON-ready form."""
        return asdict(self)


def evenly_spaced(names: Sequence[str], count: int | None) -> list[str]:
    """At most ``count`` of ``names`` spread evenly along the sequence (all when ``None``)."""
    if count is None or count >= len(names):
        return list(names)
    if count < 1:
        raise ValueError(f"count: expected a positive number of images, got {count}")
    picks = np.unique(np.round(np.linspace(0, len(names) - 1, count)).astype(int))
    return [names[i] for i in picks]


def trial_seed(seed: int, table: str, condition: int, image: int) -> int:
    """The seed of every method's trial on ``image`` (position in the table's image list) under
    ``condition`` (index in the table) of ``table``: a 31-bit integer derived from ``seed``."""
    state = np.random.SeedSequence([seed, TABLES.index(table), condition, image]).generate_state(1)[0]
    return int(state) & 0x7FFFFFFF


def plan_trials(tables: Sequence[str], table_one_images: Sequence[str], ablation_images: Sequence[str], seed: int,
                direction: str = "horizontal", table_one_methods: Sequence[str] = TABLE_ONE_METHODS) -> list[TrialSpec]:
    """The trials of ``tables`` (names from :data:`TABLES`), table by table, then by condition,
    image and method. Table I uses ``table_one_images`` and its rows ``table_one_methods`` (a
    subset of :data:`TABLE_ONE_METHODS`, e.g. ``("regressor",)`` for the prior's accuracy alone),
    Tables II-IV ``ablation_images``."""
    unknown = [t for t in tables if t not in TABLES]
    if unknown or len(set(tables)) != len(tables):
        raise ValueError(f"tables: expected distinct names from {list(TABLES)}, got {list(tables)}")
    if not table_one_methods or any(m not in TABLE_ONE_METHODS for m in table_one_methods):
        raise ValueError(f"table_one_methods: expected names from {list(TABLE_ONE_METHODS)}, got {list(table_one_methods)}")
    if direction not in DIRECTIONS:
        raise ValueError(f"direction: expected one of {list(DIRECTIONS)}, got {direction!r}")
    out: list[TrialSpec] = []

    def add(table: str, c: int, condition: str, methods: Sequence[str], images: Sequence[str], **initial) -> None:
        for i, image in enumerate(images):
            s = trial_seed(seed, table, c, i)
            for method in methods:
                alpha = initial.get("alpha0")
                label = method if alpha is None else f"{method}@{alpha:g}"
                out.append(TrialSpec(f"{table}/{condition}/{label}/{image}", table, condition, method, image, s,
                                     direction=direction, **initial))

    for table in TABLES:
        if table not in tables:
            continue
        if table == "I":
            add("I", 0, "prior", [m for m in TABLE_ONE_METHODS if m in table_one_methods], table_one_images)
        elif table in ("II", "III"):
            for c, level in enumerate(ABLATION_LEVELS):
                t, r = (level, 0.0) if table == "II" else (0.0, level)
                add(table, c, f"{level:g} {'m' if table == 'II' else 'deg'}", list(ABLATION_METHODS), ablation_images,
                    translation_m=t, rotation_deg=r)
        else:
            for a in ALPHA0S:  # one start per image for every alpha0 (seed condition 0)
                add("IV", 0, f"alpha0 {100 * a:g}%", [OURS], ablation_images, translation_m=ALPHA_TABLE_ERROR[0],
                    rotation_deg=ALPHA_TABLE_ERROR[1], alpha0=a)
    return out
