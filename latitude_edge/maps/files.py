"""Map file primitives shared by map checkpoints and tile packs: errors, hashes, atomic writes,
versioned JSON documents and one cell's weights as a safetensors file (no pickle).

A cell file holds the cell's ``MegaNeRFField.state_dict()`` under the upstream parameter names
(``xyz_encodings.0.0.weight``, ..., ``embedding_a.weight``), float32, nothing else. Reading a file
checks its SHA-256 (when one is expected) on the same bytes that are parsed, then checks every
key, shape and dtype against the architecture before loading.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any

import safetensors.torch
import torch

from ..nerf.config import FieldConfig
from ..nerf.field import MegaNeRFField


class MapFileError(ValueError):
    """A map file (checkpoint or tile pack) is missing, corrupt or does not match its description."""


def sha256_hex(data: bytes) -> str:
    """Hex SHA-256 of ``data``."""
    return hashlib.sha256(data).hexdigest()


def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (no half-written files)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def write_json(path: Path, document: dict[str, Any]) -> None:
    """Write ``document`` as indented JSON, atomically."""
    write_atomic(path, (json.dumps(document, indent=1) + "\n").encode())


def read_versioned_json(path: Path, format_name: str, versions: tuple[int, ...]) -> dict[str, Any]:
    """Read a JSON object whose ``format`` is ``format_name`` and ``version`` one of ``versions``.

    Raises :class:`MapFileError` naming ``path`` when the file is missing or not JSON, or the
    format or version key is missing or unknown.
    """
    try:
        document = json.loads(Path(path).read_text())
    except OSError as e:
        raise MapFileError(f"{path}: cannot read ({e.strerror or e})") from None
    except ValueError as e:
        raise MapFileError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(document, dict):
        raise MapFileError(f"{path}: expected a JSON object, got {type(document).__name__}")
    if document.get("format") != format_name:
        raise MapFileError(f"{path}: key 'format': expected {format_name!r}, got {document.get('format')!r}")
    if "version" not in document:
        raise MapFileError(f"{path}: missing key 'version' (this reader knows versions {list(versions)})")
    if document["version"] not in versions or isinstance(document["version"], bool):
        raise MapFileError(f"{path}: unknown version {document['version']!r} (this reader knows versions {list(versions)})")
    return document


def save_cell(path: Path, field: MegaNeRFField) -> str:
    """Write ``field``'s state dict to ``path`` (safetensors); returns the file's SHA-256."""
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in field.state_dict().items()}
    data = safetensors.torch.save(tensors)
    write_atomic(path, data)
    return sha256_hex(data)


def state_bytes(field: MegaNeRFField) -> int:
    """Bytes held by ``field``'s state dict tensors (what a loaded cell costs in memory)."""
    return sum(t.numel() * t.element_size() for t in field.state_dict().values())


def load_cell(path: Path, config: FieldConfig, sha256: str | None = None) -> MegaNeRFField:
    """Read a cell file into a new ``MegaNeRFField(config)``.

    ``sha256``: the expected hex digest, or ``None`` to skip the check. Raises
    :class:`MapFileError` naming ``path`` for a missing or unreadable file, a wrong hash, or
    keys / shapes / dtypes that do not match ``config``.
    """
    try:
        data = Path(path).read_bytes()
    except OSError as e:
        raise MapFileError(f"{path}: cannot read cell weights ({e.strerror or e})") from None
    if sha256 is not None and sha256_hex(data) != sha256:
        raise MapFileError(f"{path}: SHA-256 mismatch (expected {sha256}, file has {sha256_hex(data)}); the file is corrupt or was replaced")
    try:
        tensors = safetensors.torch.load(data)
    except Exception as e:  # safetensors raises its own SafetensorError and others on bad headers
        raise MapFileError(f"{path}: not a valid safetensors file ({e})") from None
    with torch.device("meta"):  # shapes only: the file's tensors become the parameters (no init, no copy)
        field = MegaNeRFField(config)
    expected = field.state_dict()
    missing = sorted(set(expected) - set(tensors))
    unexpected = sorted(set(tensors) - set(expected))
    if missing or unexpected:
        raise MapFileError(f"{path}: parameter names do not match the cell architecture (missing {missing}, unexpected {unexpected})")
    for key, ref in expected.items():
        got = tensors[key]
        if got.shape != ref.shape or got.dtype != ref.dtype:
            raise MapFileError(
                f"{path}: {key}: expected {ref.dtype} {tuple(ref.shape)} for the cell architecture, got {got.dtype} {tuple(got.shape)}"
            )
    field.load_state_dict(tensors, strict=True, assign=True)
    if any(t.is_meta for t in (*field.parameters(), *field.buffers())):
        raise RuntimeError("MegaNeRFField holds tensors outside its state dict; load_cell cannot build it on the meta device")
    return field
