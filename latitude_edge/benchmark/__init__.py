"""Measurements behind ``latitude-edge bench`` (how fast, how accurate, how close to the hardware).

- :mod:`.matmul`: this machine's fp32 matmul rate (numpy / torch, 1 and 2 threads), the ceiling.
- :mod:`.flops`: FLOPs of a TDLF refinement (per sample, step, pose; exact counts by hooks) and
  of a tracked frame (:mod:`latitude_edge.tracking.flops`).
- :mod:`.field_rate`: the field MLP's measured forward + input-gradient rate.
- :mod:`.refinement_vs_tracking`: TDLF refinement vs tracking on the same test-flight frames.
- :mod:`.flight`: VPE rate and latency percentiles from a ``latitude-edge demo`` report.
- :mod:`.report`: JSON, markdown and PNG of a bench result.

The package imports nothing itself, so ``bench prior`` stays free of torch.
"""
