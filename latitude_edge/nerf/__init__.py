"""Mega-NeRF map model: configuration, field (one MLP per cell), sampler, volume renderer and
cell routing. Coordinates inside this package are *normalised* DRB (see
:class:`latitude_edge.frames.Normalisation`); public map APIs elsewhere take metres."""
