"""The C build helper's off-switches: A3C_NATIVE_<NAME>=0, and the name each switch had before."""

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
