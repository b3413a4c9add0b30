"""Ctrl-C and SIGTERM held back while code runs that must not be cut in two.

trimesh wraps its optional imports (scipy among them) in `except BaseException`, so a Ctrl-C
that landed while it imported was swallowed, and the run went on to the end with trimesh half
set up; one that landed while drjit set up its native modules left them half made (a
NameError, or a segmentation fault, later). Held back, the signal arrives just after.
"""

from __future__ import annotations

import contextlib
import importlib.abc
import importlib.machinery
import signal
import sys
import threading

HELD = (signal.SIGINT, signal.SIGTERM)


@contextlib.contextmanager
def held_back():
    """SIGINT and SIGTERM recorded, not acted on, during the block; the first that came is
    raised again as it ends, to the handlers from before. Python runs its handlers in the main
    thread whichever thread the kernel picks (a mask would leave numpy's and drjit's threads
    to take the signal), so outside the main thread this does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    came: list[int] = []
    before = {s: signal.signal(s, lambda signum, frame: came.append(signum)) for s in HELD}
    try:
        yield
    finally:
        for s, handler in before.items():
            signal.signal(s, handler)
        if came:
            signal.raise_signal(came[0])


class _HeldImport(importlib.abc.MetaPathFinder):
    """Finds the named top-level packages as usual, and runs their import `held_back`."""

    def __init__(self, names: tuple[str, ...]):
        self.names = names

    def find_spec(self, name, path, target=None):
        if name not in self.names:
            return None
        spec = importlib.machinery.PathFinder.find_spec(name, path)
        if spec is not None and spec.loader is not None and hasattr(spec.loader, "exec_module"):
            spec.loader = _HeldLoader(spec.loader)
        return spec


class _HeldLoader(importlib.abc.Loader):
    def __init__(self, loader):
        self._loader = loader

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        with held_back():
            self._loader.exec_module(module)

    def __getattr__(self, name):  # get_code, get_resource_reader, ...: the wrapped loader's
        return getattr(self._loader, name)


def hold_back_while_importing(*names: str) -> None:
    """From now on, import these top-level packages `held_back` (once per process)."""
    if not any(isinstance(f, _HeldImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _HeldImport(names))
