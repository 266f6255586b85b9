"""A run folder's checkpoints: written so that a crash at any moment leaves one intact, and
checked before a resume reads them.

A save writes ``checkpoint.next/`` (TorchRL's ``Checkpoint.save``, itself atomic) with a
``digest.json`` of the SHA-256 of every file, then renames the current ``checkpoint/`` to
``checkpoint.prev/`` and ``checkpoint.next/`` to ``checkpoint/``. :func:`intact_checkpoint`
returns the first of ``checkpoint/``, ``checkpoint.next/`` and ``checkpoint.prev/`` whose files
match their digest, so a truncated or corrupted checkpoint falls back to the one before it
(with a warning naming what was wrong), and a folder with none intact raises. Resuming from an
older checkpoint replays the trials after it, with the same numbers.
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import warnings
from pathlib import Path

CANDIDATES = ("checkpoint", "checkpoint.next", "checkpoint.prev")
DIGEST = "digest.json"


def _digests(path: Path) -> dict[str, str]:
    out = {}
    for file in sorted(p for p in path.rglob("*") if p.is_file() and p.name != DIGEST):
        out[file.relative_to(path).as_posix()] = hashlib.sha256(file.read_bytes()).hexdigest()
    return out


def _move(src: Path, dst: Path) -> None:
    os.replace(src, dst)  # atomic on one filesystem


def save_checkpoint(checkpoint, folder: Path) -> Path:
    """Save ``checkpoint`` (a ``torchrl.checkpoint.Checkpoint``) as ``folder/checkpoint``, keeping
    the previous one as ``folder/checkpoint.prev``."""
    folder = Path(folder)
    nxt, cur, prev = (folder / name for name in ("checkpoint.next", "checkpoint", "checkpoint.prev"))
    checkpoint.save(nxt)
    (nxt / DIGEST).write_text(json.dumps(_digests(nxt), indent=1) + "\n")
    if cur.exists():
        shutil.rmtree(prev, ignore_errors=True)
        _move(cur, prev)
    _move(nxt, cur)
    return cur


def _problem(path: Path) -> str | None:
    """What is wrong with checkpoint ``path``, or None if its files match their digest (one
    without a digest is taken as it is)."""
    digest = path / DIGEST
    if not digest.exists():
        return None if (path / "manifest.json").exists() or any(path.iterdir()) else "empty"
    try:
        expected = json.loads(digest.read_text())
    except (OSError, json.JSONDecodeError):
        return f"{DIGEST} is unreadable"
    found = _digests(path)
    for name, value in expected.items():
        if name not in found:
            return f"{name} is missing"
        if found[name] != value:
            return f"{name} does not match its digest (truncated or corrupted)"
    return None


def has_checkpoint(folder: str | Path) -> bool:
    """Whether ``folder`` holds any checkpoint to resume from."""
    return any((Path(folder) / name).is_dir() for name in CANDIDATES)


def intact_checkpoint(folder: str | Path) -> Path:
    """The newest intact checkpoint of run folder ``folder`` (see the module docstring).

    Examples:
        >>> import tempfile
        >>> from torchrl.checkpoint import Checkpoint
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = save_checkpoint(Checkpoint(value={"trials": 1}), folder)
        >>> _ = save_checkpoint(Checkpoint(value={"trials": 2}), folder)
        >>> intact_checkpoint(folder).name
        'checkpoint'
        >>> data = next((folder / "checkpoint").rglob("value*")); _ = data.write_text("{")  # corrupt it
        >>> import warnings; warnings.simplefilter("ignore")
        >>> intact_checkpoint(folder).name
        'checkpoint.prev'
    """
    folder = Path(folder)
    problems = []
    for name in CANDIDATES:
        path = folder / name
        if not path.is_dir():
            continue
        why = _problem(path)
        if why is None:
            if problems:
                warnings.warn(f"{folder}: {'; '.join(problems)}; resuming from {name}/ instead", stacklevel=2)
            return path
        problems.append(f"{name}/: {why}")
    raise ValueError(f"{folder} holds no intact checkpoint to resume from"
                     + (f" ({'; '.join(problems)})" if problems else ""))
