"""The project's C sources, compiled on first use with the system C compiler into a per-user cache.

`envs/gfx.c` (FastCarRacing's drawing) and `a3c/fused.c` (rank 0's optimizer step) are small enough that a
wheel per platform would be more trouble than one `cc` call the first time they are needed. A library is
built once per source version, flags, compiler and machine type; every caller has a pure-Python fallback for
a machine without a compiler. Each library has an off-switch, `A3C_NATIVE_<NAME>=0`, which runs the fallback
instead; it lives here rather than in either package so that rank 0's optimizer does not import the env
package (gymnasium and pygame) to build its step.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import shutil
import subprocess
import tempfile
import warnings
from pathlib import Path


def cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "a3c-carracing"


def build(source: Path, flags: list[str]) -> Path | None:
    """The shared library for this source and these flags, built if needed; None without a compiler.

    Raises OSError when the compiler fails."""
    compiler = os.environ.get("CC") or shutil.which("cc") or shutil.which("gcc") or shutil.which("clang")
    if compiler is None:
        return None
    text = source.read_bytes()
    key = hashlib.sha256(text + " ".join([compiler, *flags, platform.machine()]).encode()).hexdigest()[:16]
    target = cache_dir() / f"{source.stem}-{key}.so"
    if target.exists():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    # Several MPI ranks may import this at once: each builds its own file and renames it into place.
    fd, tmp = tempfile.mkstemp(suffix=".so", dir=target.parent)
    os.close(fd)
    try:
        command = [compiler, "-shared", "-fPIC", *flags, "-o", tmp, str(source)]
        done = subprocess.run(command, check=False, capture_output=True, text=True, timeout=120)
        if done.returncode != 0:
            raise OSError(f"{compiler} failed: {done.stderr.strip().splitlines()[-1:]}")
        os.replace(tmp, target)
    except subprocess.SubprocessError as e:
        raise OSError(f"{compiler} failed: {e}") from e
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return target


def load(source: Path, flags: list[str]) -> ctypes.CDLL:
    """Build (if needed) and load; OSError, with the reason, where it cannot be."""
    path = build(source, flags)
    if path is None:
        raise OSError("no C compiler found (set CC)")
    return ctypes.CDLL(str(path))


def keep_freed_memory() -> bool:
    """Ask glibc to keep freed memory mapped in the process rather than hand it back to the kernel.

    A rollout's frames become a float tensor of a few MB, and the backward's buffers are as large. glibc maps
    blocks that size afresh and unmaps them on free, or trims them off the top of its heap, so every rollout
    faults each of their pages in again, zeroed by the kernel. With its mmap threshold at the maximum and
    trimming off, the same pages serve every rollout. False (nothing changed) where the C library has no
    mallopt or refuses it, as outside glibc.
    """
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):
        return False
    m_trim_threshold, m_mmap_threshold = -1, -3  # glibc's malloc.h
    return bool(mallopt(m_mmap_threshold, 32 << 20)) and bool(mallopt(m_trim_threshold, 1 << 30))


class Library:
    """A C source loaded once, on first use, unless its off-switch is 0 in the environment; where it cannot be
    built, a warning that starts with `fallback` (what runs instead) and then None for good.

    The switch is A3C_NATIVE_<NAME>; `old_switch` is the name it had before, still honoured."""

    def __init__(self, source: Path, flags: list[str], name: str, fallback: str, declare, old_switch: str = ""):
        self.source, self.flags, self.fallback, self.declare = source, flags, fallback, declare
        self.switches = [f"A3C_NATIVE_{name}", *filter(None, [old_switch])]
        self.lib: ctypes.CDLL | None = None
        self.tried = False

    def get(self) -> ctypes.CDLL | None:
        if not self.tried:
            self.tried = True
            if all(os.environ.get(switch, "1") != "0" for switch in self.switches):
                try:
                    lib = load(self.source, self.flags)
                    self.declare(lib)  # ctypes signatures
                    self.lib = lib
                except OSError as e:
                    warnings.warn(f"{self.fallback}: cannot build {self.source.name}: {e}", stacklevel=3)
        return self.lib
