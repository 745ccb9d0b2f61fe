"""The shared cache of compiled modules (fmus.packaging.cythonize) taken by two builds at once.

The cache lives in the user's cache folder, shared by every checkout: two worktrees building
at the same time compile the same module into it.  Each compiler run must write a file of its
own and rename it into place; with one ``.tmp`` name per target the second rename failed
(FileNotFoundError: the first build had moved the file), and ``build_fmus.py`` stopped.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path

from fmus.packaging import cythonize


def test_two_builds_of_one_cached_module_at_once(tmp_path: Path, monkeypatch) -> None:
    """Two `_to_binary` calls for one target overlap (a stand-in compiler holds its output
    open for 0.3 s): both succeed, the target holds one build's bytes, no temporary is left."""

    def compiler(argv: list[str], **kwargs: object) -> None:
        """Opens its output at once and finishes it 0.3 s later, as a linker does."""
        with Path(argv[argv.index("-o") + 1]).open("wb") as out:
            time.sleep(0.3)
            out.write(b"extension built by " + threading.current_thread().name.encode())

    monkeypatch.setattr(cythonize.subprocess, "run", compiler)
    target = tmp_path / "twins.abi3.so"
    errors: list[BaseException] = []

    def build() -> None:
        try:
            cythonize._to_binary([tmp_path / "twins.c"], target)
        except BaseException as e:  # reported below
            errors.append(e)

    threads = [threading.Thread(target=build, name=f"build {k}") for k in (1, 2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors
    assert target.read_bytes() in (b"extension built by build 1", b"extension built by build 2")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["twins.abi3.so"]
