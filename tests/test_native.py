"""The C build helper's off-switches: A3C_NATIVE_<NAME>=0, and the name each switch had before; and glibc's
malloc told to keep freed memory."""

import platform
import subprocess
import sys
import warnings

import pytest

from a3c import fused, native


def library() -> native.Library:
    return native.Library(fused.SOURCE, fused.FLAGS, "TESTSTEP", "fallback", fused._declare, old_switch="OLD_STEP")


@pytest.mark.parametrize("switch", ["A3C_NATIVE_TESTSTEP", "OLD_STEP"])
def test_either_name_of_the_switch_turns_the_library_off_without_a_warning(monkeypatch, switch):
    monkeypatch.setenv(switch, "0")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert library().get() is None


def test_without_the_switch_it_builds_where_a_compiler_is(monkeypatch):
    monkeypatch.delenv("A3C_NATIVE_TESTSTEP", raising=False)
    monkeypatch.delenv("OLD_STEP", raising=False)
    if native.build(fused.SOURCE, fused.FLAGS) is None:
        pytest.skip("no C compiler")
    assert library().get() is not None


def test_the_optimizer_does_not_import_the_env_package():
    import subprocess
    import sys

    code = "import sys, a3c.optim; print('envs' in sys.modules, 'gymnasium' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True).stdout
    assert out.split() == ["False", "False"]


FAULTS = """
import resource, sys
import numpy as np
from a3c.native import keep_freed_memory
if sys.argv[1] == "keep":
    assert keep_freed_memory()
faults = lambda: resource.getrusage(resource.RUSAGE_SELF).ru_minflt
x = np.ones(3 << 20, np.uint8)  # mapped, and freed: glibc's threshold rises to 3 MB, its heap trim to 6 MB
del x
counts = []
for _ in range(5):  # 7.5 MB from the heap, freed: past the trim, so glibc hands it back each time
    before = faults()
    parts = [np.ones(5 << 19, np.uint8) for _ in range(3)]
    del parts
    counts.append(faults() - before)
print(max(counts[1:]))
"""


@pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="mallopt's thresholds are glibc's")
def test_freed_memory_is_kept_instead_of_faulted_in_again():
    def worst(mode):
        done = subprocess.run([sys.executable, "-c", FAULTS, mode], capture_output=True, text=True, check=True)
        return int(done.stdout)

    pages = (3 * (5 << 19)) // 4096
    assert worst("default") > pages // 2  # each round faults most of its pages in again
    assert worst("keep") < 20
