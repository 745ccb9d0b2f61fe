"""Output folders checked before the work starts, and result files written atomically.

A run that fails only after it has worked for minutes, because ``--out`` is a file, or leaves a
half-written ``result.csv`` behind when it is interrupted, costs the user the run and their
trust in the folder.  Every command that writes results does two things::

    from cranking.outputs import atomic_path, check_output_dir

    check_output_dir(args.out, RESULT_FILES, "--out", owner="summary.json")  # before the work
    ...
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(args.out / "result.csv") as tmp:  # tmp is in the same folder
        np.savetxt(tmp, table)                          # renamed over the target on success

``check_output_dir`` raises `OutputError` (a ``ValueError``: the ``crank`` CLI prints it as one
line, exit status 2) and never creates or changes anything.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable, Mapping
from pathlib import Path

from orchestrator.console import atomic_path, refuse_replacing_inputs, writable


class OutputError(ValueError):
    """The output folder cannot take the results; the message names the option and path."""


def _nearest_existing(path: Path) -> Path:
    for candidate in (path, *path.parents):
        if candidate.exists():
            return candidate
    return Path.cwd()


def check_output_dir(
    out: Path,
    files: Iterable[str],
    option: str = "--out",
    owned: Callable[[Path], bool] | None = None,
    inputs: Mapping[str, Path | None] | None = None,
) -> None:
    """Refuse, before any work, an output folder that cannot receive ``files``.

    No file of ``files`` may be one of the run's ``inputs`` ({option: path}): a parameter
    file or record inside an earlier result folder would be replaced by the result made from
    it, whoever wrote the folder.

    ``out`` must be a folder or not exist yet, every existing ancestor must be a folder, the
    nearest existing one writable, and no name of ``files`` may be a folder inside ``out``.
    Existing files of those names are replaced only if ``owned(out)`` says the folder holds
    an earlier result of the same command (without ``owned`` they are never replaced), so a
    user's own ``result.csv`` is never overwritten.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise OutputError(f"{option} {out}: is a file, not a folder")
    for parent in out.parents:
        if parent.exists() and not parent.is_dir():
            raise OutputError(f"{option} {out}: {parent} is a file, not a folder")
    base = _nearest_existing(out)
    if not writable(base):
        raise OutputError(f"{option} {out}: cannot write to {base} (permission denied)")
    if not out.is_dir():
        return
    targets = [(option, out / name) for name in files]
    refuse_replacing_inputs(targets, dict(inputs or {}), OutputError)
    clashes = []
    for name in files:
        target = out / name
        if target.is_dir():
            raise OutputError(f"{option} {out}: {target} is a folder where a result file goes")
        if target.exists():
            clashes.append(name)
    if clashes and not (owned is not None and owned(out)):
        raise OutputError(
            f"{option} {out}: holds {', '.join(clashes)} not written by this command; "
            "choose another folder or remove them"
        )


def owned_by(name: str, key: str, value: str) -> Callable[[Path], bool]:
    """An ``owned`` test for `check_output_dir`: the folder's JSON file ``name`` (what an
    earlier run wrote: ``summary.json``, ``diagnosis.json``, ``batch.json``) is an object with
    ``key == value``."""

    def owned(out: Path) -> bool:
        try:
            doc = json.loads((out / name).read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, ValueError):
            return False
        return isinstance(doc, dict) and doc.get(key) == value

    return owned


def write_text_atomic(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically (see `atomic_path`)."""
    with atomic_path(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
