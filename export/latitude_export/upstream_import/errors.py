"""The error and warning the upstream importer raises."""

from __future__ import annotations


class UpstreamImportError(ValueError):
    """An upstream file is missing, is not what it should be, or holds a layout we cannot render.

    The message names the file (and key) and says what was expected.
    """


class UpstreamImportWarning(UserWarning):
    """Importable input that deserves a look (e.g. a LATITUDE ``progress`` below 0.3)."""
