"""The published numbers of LATITUDE (latitude-paper.tex §V), printed beside ours in the report.

They were measured on other data (UMAD, an AirSim city, and Mill 19) with the authors' GPU
setup, and upstream's code reports rotation as a sum of Euler-angle differences
(upstream.md §4.6), so they are context, not a target our numbers can be checked against.
Table I's Mill 19 iNeRF row is as printed (its min 19.42 m exceeds its mean 17.52 m).
"""

from __future__ import annotations

#: Table I keys, in the paper's column order (translation error, metres).
TABLE_ONE_STATS = ("max", "mean", "min", "rmse", "std")

#: Table I: scene -> method -> (max, mean, min, rmse, std) translation error (m).
TABLE_ONE: dict[str, dict[str, tuple[float, float, float, float, float]]] = {
    "UMAD": {"regressor": (7.03, 1.69, 0.34, 2.07, 1.20), "inerf": (56.18, 12.36, 4.70, 18.28, 13.48),
             "latitude": (0.25, 0.05, 0.01, 0.06, 0.04)},
    "Mill 19": {"regressor": (8.77, 2.22, 0.39, 3.13, 2.20), "inerf": (33.81, 17.52, 19.42, 20.43, 10.51),
                "latitude": (0.15, 0.11, 0.06, 0.11, 0.02)},
}

#: Tables II (initial translation error, m) and III (initial rotation error, deg), UMAD:
#: level -> method -> (final translation error m, final rotation error deg), averages of 4 positions.
ABLATION: dict[str, dict[float, dict[str, tuple[float, float]]]] = {
    "II": {
        4.0: {"inerf": (0.19, 0.69), "manifold": (0.83, 0.21), "latitude": (0.02, 0.10)},
        8.0: {"inerf": (22.78, 8.81), "manifold": (1.97, 0.17), "latitude": (0.02, 0.09)},
        12.0: {"inerf": (7.14, 4.30), "manifold": (2.10, 4.47), "latitude": (0.03, 0.10)},
        16.0: {"inerf": (7.41, 5.86), "manifold": (4.19, 2.10), "latitude": (3.84, 0.97)},
    },
    "III": {
        4.0: {"inerf": (8.72, 13.5), "manifold": (0.86, 1.03), "latitude": (0.02, 0.09)},
        8.0: {"inerf": (20.95, 17.00), "manifold": (3.18, 5.45), "latitude": (0.02, 0.10)},
        12.0: {"inerf": (7.81, 28.92), "manifold": (6.12, 11.03), "latitude": (0.70, 3.39)},
        16.0: {"inerf": (9.99, 19.74), "manifold": (6.12, 17.67), "latitude": (3.24, 4.80)},
    },
}

#: Table IV at 8 m / 8 deg: scene -> alpha0 (fraction of L) -> (translation m, rotation deg).
ALPHA: dict[str, dict[float, tuple[float, float]]] = {
    "UMAD": {0.0: (200.07, 34.10), 0.1: (81.18, 50.24), 0.3: (0.04, 28.49), 0.4: (0.02, 0.10), 0.5: (0.03, 0.18),
             0.7: (0.06, 0.20)},
    "Mill 19 Building": {0.0: (0.69, 7.92), 0.1: (0.18, 4.83), 0.3: (0.09, 1.97), 0.4: (0.06, 0.20),
                         0.5: (0.07, 0.14), 0.7: (0.10, 3.24)},
}


def as_json() -> dict:
    """All of the above, JSON-ready (float keys as strings)."""
    return {
        "source": "LATITUDE, ICRA 2023 (latitude-paper.tex, Tables I-IV); other data, other rotation metric",
        "table_one_stats": list(TABLE_ONE_STATS),
        "I": {scene: {m: list(v) for m, v in rows.items()} for scene, rows in TABLE_ONE.items()},
        **{t: {f"{level:g}": {m: list(v) for m, v in rows.items()} for level, rows in levels.items()}
           for t, levels in ABLATION.items()},
        "IV": {scene: {f"{a:g}": list(v) for a, v in rows.items()} for scene, rows in ALPHA.items()},
    }
