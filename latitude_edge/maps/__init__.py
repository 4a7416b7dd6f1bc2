"""Map files: :class:`MapDescription`, map checkpoints (training / import output) and tile packs
(the onboard format, read by :class:`TileStore`). Safetensors + JSON only, no pickle.

Public API: :mod:`.description` (``MapDescription``), :mod:`.checkpoint`
(``save_map_checkpoint``, ``load_map_checkpoint``), :mod:`.manifest` (``TilePackManifest``,
``TilePackError``), :mod:`.tile_pack` (``TileStore``, ``load_map``), :mod:`.tiling` (tile
geometry) and :mod:`.files` (shared file primitives).
"""
