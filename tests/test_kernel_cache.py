"""Numba's kernel caches are dropped when any kernel file changes, since Numba itself checks only
the file that defines each function."""
from __future__ import annotations

import shutil
from pathlib import Path

import torchrl_falcon
from torchrl_falcon._kernel_cache import FILES, STAMP, renew


def test_an_edit_of_any_kernel_file_drops_every_kernel_cache(tmp_path):
    src = Path(torchrl_falcon.__file__).parent
    for f in FILES:
        (tmp_path / f).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(src / f, tmp_path / f)
    caches = [tmp_path / "modules/__pycache__/fusion_art_kernels.readout-1.py311.nbi",
              tmp_path / "envs/__pycache__/pursuit_kernels.step-1.py311.nbc"]

    def cache():
        for c in caches:
            c.parent.mkdir(parents=True, exist_ok=True)
            c.write_bytes(b"x")

    cache()
    assert renew(tmp_path) and not any(c.exists() for c in caches)  # no digest yet
    assert (tmp_path / STAMP).exists()
    cache()
    assert not renew(tmp_path) and all(c.exists() for c in caches)  # the sources they were compiled from
    lists = tmp_path / "modules/fusion_art_lists.py"
    lists.write_text(lists.read_text() + "\n# edited\n")  # a callee's file only
    assert renew(tmp_path) and not any(c.exists() for c in caches)
    cache()
    assert not renew(tmp_path) and all(c.exists() for c in caches)
    (tmp_path / "modules/__pycache__/kept.pyc").write_bytes(b"x")
    lists.write_text(lists.read_text() + "# again\n")
    assert renew(tmp_path) and (tmp_path / "modules/__pycache__/kept.pyc").exists()  # only Numba's files go


def test_every_cached_kernel_file_is_watched():
    src = Path(torchrl_falcon.__file__).parent
    cached = {str(p.relative_to(src)) for p in src.rglob("*.py") if "njit(cache=True" in p.read_text()}
    assert cached == set(FILES)
