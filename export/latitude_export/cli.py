"""``latitude-export``: the offline toolchain."""

from __future__ import annotations

from collections.abc import Sequence

from latitude_edge.cli_common import run_tool

COMMANDS: dict[str, str] = {
    "pack": "latitude_export.commands.pack",
    "synth": "latitude_export.commands.synth",
    "train-nerf": "latitude_export.commands.train_nerf",
    "onnx": "latitude_export.commands.onnx",
    "train-regressor": "latitude_export.commands.train_regressor",
    "import-upstream": "latitude_export.commands.import_upstream",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``latitude-export`` console script."""
    return run_tool("latitude-export", "Offline tools: build, import and pack maps; train and export the regressor.", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
