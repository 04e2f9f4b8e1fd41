"""The environment variables every mpirun of this project needs, defined once in a3c/mpi.env.

mpirun.sh exports the same file; the tests and the benchmarks that start mpirun themselves use this.
"""

from __future__ import annotations

import os
from pathlib import Path

FILE = Path(__file__).with_name("mpi.env")


def settings() -> dict[str, str]:
    pairs = {}
    for line in FILE.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            name, _, value = line.partition("=")
            pairs[name] = value
    return pairs


def mpi_environment(base: dict | None = None, **extra: str) -> dict[str, str]:
    """`base` (the current environment by default) with a3c/mpi.env's settings and `extra` on top."""
    return {**(os.environ if base is None else base), **settings(), **extra}
