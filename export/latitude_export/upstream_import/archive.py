"""What kind of ``.pt`` file a path holds, found without unpickling anything.

Upstream writes two kinds (``docs/upstream.md`` §1.1, §1.3): the merged model is a TorchScript
archive (a zip with ``code/``, ``constants.pkl`` and ``data.pkl``), training checkpoints and
plain state dicts are ``torch.save`` pickles (a zip with ``data.pkl`` only). The strings in a
pickle's opcode stream (:func:`pickletools.genops` parses it without executing it) name the
dictionary keys, which tells a training checkpoint from a state dict for error messages.
"""

from __future__ import annotations

import pickletools
import zipfile
from dataclasses import dataclass
from pathlib import Path

from .errors import UpstreamImportError

#: Kinds of :class:`TorchFile`.
TORCHSCRIPT, PICKLE, LEGACY_PICKLE, NOT_TORCH = "torchscript", "pickle", "legacy-pickle", "not-torch"

_STRING_OPS = {"SHORT_BINUNICODE", "BINUNICODE", "BINUNICODE8", "UNICODE", "SHORT_BINSTRING", "BINSTRING", "STRING"}
#: Keys of an upstream training checkpoint's top-level dict (``Runner._save_checkpoint``).
CHECKPOINT_KEYS = ("model_state_dict", "bg_model_state_dict", "optimizers", "iteration")


@dataclass(frozen=True)
class TorchFile:
    """``kind`` (one of the constants above) and, for pickles, the strings found in ``data.pkl``."""

    path: Path
    kind: str
    strings: frozenset[str] = frozenset()

    @property
    def is_training_checkpoint(self) -> bool:
        """A pickle whose strings include ``model_state_dict`` (an upstream ``<iter>.pt``)."""
        return self.kind == PICKLE and "model_state_dict" in self.strings

    def describe(self) -> str:
        """A phrase for error messages, e.g. ``'a torch.save pickle of a state dict ...'``."""
        if self.kind == TORCHSCRIPT:
            return "a TorchScript archive"
        if self.is_training_checkpoint:
            found = [k for k in CHECKPOINT_KEYS if k in self.strings]
            return f"a torch.save pickle holding an upstream training checkpoint (keys {found})"
        if self.kind == PICKLE:
            weights = sorted(s for s in self.strings if s.endswith((".weight", ".bias")))
            if weights:
                return f"a torch.save pickle of a plain state dict (keys such as {weights[0]!r})"
            return "a torch.save pickle"
        if self.kind == LEGACY_PICKLE:
            return "a legacy (pre-zip) torch.save pickle"
        return "neither a TorchScript archive nor a torch.save file (not a zip archive)"


def probe(path: Path) -> TorchFile:
    """Classify ``path``; raises :class:`UpstreamImportError` when it cannot be read."""
    path = Path(path)
    if not path.is_file():
        raise UpstreamImportError(f"{path}: file not found")
    if not zipfile.is_zipfile(path):
        with path.open("rb") as f:
            head = f.read(2)
        return TorchFile(path, LEGACY_PICKLE if head == b"\x80\x02" else NOT_TORCH)
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
            if any(n.endswith("/constants.pkl") or "/code/" in n for n in names):
                return TorchFile(path, TORCHSCRIPT)
            data = [n for n in names if n == "data.pkl" or n.endswith("/data.pkl")]
            if not data:
                return TorchFile(path, NOT_TORCH)
            return TorchFile(path, PICKLE, _pickle_strings(z.read(data[0])))
    except (zipfile.BadZipFile, OSError) as e:
        raise UpstreamImportError(f"{path}: cannot read the zip archive ({e})") from None


def _pickle_strings(data: bytes) -> frozenset[str]:
    strings = set()
    try:
        for opcode, arg, _pos in pickletools.genops(data):
            if opcode.name in _STRING_OPS and isinstance(arg, (str, bytes)):
                strings.add(arg if isinstance(arg, str) else arg.decode("latin-1"))
    except ValueError:  # a truncated or corrupt pickle: keep what was read
        pass
    return frozenset(strings)
