"""``latitude-edge``: the onboard tool (serve, demo, eval, bench, render)."""

from __future__ import annotations

from collections.abc import Sequence

from .cli_common import run_tool

COMMANDS: dict[str, str] = {
    "serve": "latitude_edge.commands.serve",
    "render": "latitude_edge.commands.render",
    "bench": "latitude_edge.commands.bench",
    "demo": "latitude_edge.commands.demo",
    "eval": "latitude_edge.commands.eval",
}


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``latitude-edge`` console script."""
    return run_tool("latitude-edge", "Onboard GPS-free localisation against a Mega-NeRF city map.", COMMANDS, argv)


if __name__ == "__main__":
    raise SystemExit(main())
