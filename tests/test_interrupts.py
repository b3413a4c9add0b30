"""sogt.interrupts: a Ctrl-C that lands in code that swallows it (trimesh's imports) still
stops the command, just after that code."""

import importlib
import os
import signal
import sys

import pytest

from sogt.interrupts import _HeldImport, held_back, hold_back_while_importing

# A package that does what trimesh does around its optional imports.
SWALLOWING_PACKAGE = """
import os, signal
try:
    os.kill(os.getpid(), signal.SIGINT)  # a Ctrl-C while it imports
    for _ in range(10 ** 5):
        pass
except BaseException as exc:
    swallowed = exc
else:
    swallowed = None
"""


def test_a_signal_during_the_block_comes_after_it():
    with pytest.raises(KeyboardInterrupt):
        with held_back():
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10 ** 5):  # Python would have acted on it by now
                pass
            reached_the_end = True
    assert reached_the_end
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    with held_back():
        pass  # nothing came: nothing raised


def test_a_ctrl_c_while_a_held_package_imports_is_not_swallowed(tmp_path, monkeypatch):
    (tmp_path / "swallower").mkdir()
    (tmp_path / "swallower" / "__init__.py").write_text(SWALLOWING_PACKAGE)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(sys, "meta_path", [f for f in sys.meta_path if not isinstance(f, _HeldImport)])
    hold_back_while_importing("swallower")
    with pytest.raises(KeyboardInterrupt):  # once it has run whole (so the import fails with it)
        importlib.import_module("swallower")
    assert "swallower" not in sys.modules
    # Without the hold, the package swallows it and the import goes on as if nothing came.
    monkeypatch.setattr(sys, "meta_path", [f for f in sys.meta_path if not isinstance(f, _HeldImport)])
    importlib.import_module("swallower")
    assert isinstance(sys.modules.pop("swallower").swallowed, KeyboardInterrupt)


def test_the_command_line_holds_back_the_imports_of_trimesh(capsys):
    from sogt.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    assert any(isinstance(f, _HeldImport) and "trimesh" in f.names for f in sys.meta_path)
