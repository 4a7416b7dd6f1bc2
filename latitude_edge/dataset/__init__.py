"""Upstream Mega-NeRF datasets (``coordinates.pt``, ``<split>/metadata|rgbs``) plus our side data.

Public API: :func:`load_dataset` -> :class:`Dataset` of :class:`ImageRecord`; malformed data
raises :class:`DatasetError` (a ``ValueError``) naming the file and key. The layout, units and
frames are documented in :mod:`.layout`, :mod:`.metadata` and :mod:`.side_file`.
"""

from .layout import DatasetError
from .reader import Dataset, ImageRecord, load_dataset
from .side_file import SideInfo

__all__ = ["Dataset", "DatasetError", "ImageRecord", "SideInfo", "load_dataset"]
