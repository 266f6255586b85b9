"""Numba's on-disk caches of the compiled kernels, dropped when any kernel's source changes.

Numba keys a cached function on its own file's time stamp and size alone. A kernel that calls
one of another file (the readout calls :mod:`~.modules.fusion_art_lists`, TD-FALCON's act calls
the readout) would load its old machine code after an edit of the callee's file only, as in an
editable install after a ``git pull``. So when the package is imported, before any kernel is
compiled or loaded, a digest of every kernel file is compared with the one kept beside the
caches; where they differ, the caches of those folders are deleted and the digest renewed.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

#: the files whose functions are compiled with ``cache=True``, relative to the package
FILES = ("envs/minefield_kernels.py", "envs/pursuit_kernels.py", "modules/exploration.py",
         "modules/fusion_art_kernels.py", "modules/fusion_art_lists.py", "modules/fusion_art_masks.py",
         "modules/fusion_art_search.py", "modules/td_falcon_kernels.py")
STAMP = "modules/__pycache__/kernels.sha256"


def renew(root: Path = Path(__file__).parent) -> bool:
    """Delete the kernel caches under ``root`` if the kernels' sources are not those they were
    compiled from; True where it did. A folder that cannot be written is left as it is (Numba
    cannot cache there either)."""
    digest = hashlib.sha256(b"".join((root / f).read_bytes() for f in FILES)).hexdigest()
    stamp = root / STAMP
    try:
        if stamp.read_text() == digest:
            return False
    except OSError:
        pass
    for folder in sorted({(root / f).parent / "__pycache__" for f in FILES}):
        for cached in folder.glob("*.nb[ci]"):
            try:
                cached.unlink()
            except OSError:
                pass
    try:
        stamp.parent.mkdir(exist_ok=True)
        stamp.write_text(digest)
    except OSError:
        pass
    return True
