"""pythonfmu 0.7.0 libraries loaded without our status shim: made safe at process exit.

pythonfmu's prebuilt wrapper (``libpythonfmu-export.so``, an FMU's ``binaries/linux64/*.so``)
frees its interpreter state twice at exit if it is still loaded then, which on Linux is always
true of the first copy a process loads (it defines STB_GNU_UNIQUE symbols of the libstdc++ code
it carries, and the loader marks such an object NODELETE) and of any copy with instances not
freed: exit() runs the C++ destructor of its global ``std::shared_ptr<PyState>``, then its
``__attribute__((destructor))`` assigns nullptr to that destroyed pointer, releasing the freed
block again. That write into freed heap memory goes unnoticed or aborts the process after all
its work is done ("corrupted double-linked list"): measured on 18 Dec 2026 in 2 of 4 runs of
this project's test suite, whose process ends with 35 FMU libraries loaded; valgrind shows the
invalid access for a single FMU instantiated and freed.

Releasing the state first (the library's own exported ``finalizePythonInterpreter``) makes
both later accesses no-ops. This project's FMUs do that in their shim
(``fmus/shim/fmi2_status_shim.c``, "At process exit"); for any other pythonfmu FMU the master
runs, `remember` notes the library and an ``atexit`` handler, which Python runs before the C
library's exit, releases it.
"""

from __future__ import annotations

import atexit
import ctypes
import os
import sys
from typing import Any

_SYMBOL = "finalizePythonInterpreter"

_LIBRARIES: set[str] = set()
"""Paths of the pythonfmu libraries this process loaded directly (not through our shim)."""


def remember(library: Any) -> None:
    """Note a loaded FMU library (a ``ctypes.CDLL``) if it is a bare pythonfmu wrapper."""
    if sys.platform.startswith("linux") and hasattr(library, _SYMBOL):
        _LIBRARIES.add(library._name)


def release_all() -> None:
    """Release the interpreter state of every remembered library that is still loaded.

    Harmless while instances are alive: each holds its own reference to the state.
    """
    for path in sorted(_LIBRARIES):
        try:  # RTLD_NOLOAD: a handle only if the library is still loaded, never a new load
            library = ctypes.CDLL(path, mode=os.RTLD_NOW | os.RTLD_NOLOAD)
        except OSError:
            continue
        release = getattr(library, _SYMBOL)
        release.argtypes, release.restype = [], None
        release()


atexit.register(release_all)
