"""Bad inputs and faults of issue #9, one table shared by the tests and ``docs/errors.md``.

Each `Case` is what a user did (files it makes in an empty folder, the ``crank`` command line),
what must happen (exit status, a phrase of the one-line message) and what the message means.
``tests/test_errors.py`` runs every case through the real CLI in a subprocess; the page
``docs/errors.md`` is rendered from the same table (regenerate it with
``python tests/error_cases.py > docs/errors.md``; a test checks that it is current).
"""

from __future__ import annotations

import io
import json
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

CLASSES = {
    1: "Broken FMU or SSP files",
    2: "Wrongly wired systems",
    3: "Unstable or meaningless steps",
    4: "Parameters unphysical together",
    5: "Output folders",
    6: "Records",
    7: "The campaign",
    8: "Interrupts",
}

Setup = Callable[[Path, Path], None]
"""``setup(folder, built)``: make the case's files in ``folder``; ``built`` holds the project's
``Model1.ssp``, ``Model2.ssp`` and ``fmus/``."""


@dataclass(frozen=True)
class Case:
    id: str
    cls: int
    what: str
    """What the user did (one line in the docs)."""
    argv: tuple[str, ...]
    """After ``crank``; ``{built}`` is the folder of the built SSPs and FMUs."""
    message: str
    """A phrase the one-line message must contain."""
    meaning: str
    """What the message means and what to do (docs)."""
    setup: Setup | None = None
    exit_code: int = 2
    interrupt_after: float | None = None
    """Send SIGINT this many seconds after the start (class 8)."""
    kept: tuple[str, ...] = ()
    """Files that must exist in the folder afterwards (e.g. a partial result)."""


# --------------------------------------------------------------------------------------------
# Fixture builders


def _rewrite_member(src: Path, dst: Path, member: str, transform: Callable[[bytes], bytes | None]):
    """Copy the zip ``src`` to ``dst`` with ``member`` replaced by ``transform(data)``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == member:
                data = transform(data)
                if data is None:
                    continue
            zout.writestr(item.filename, data)


def _drop_from_fmu(keep: Callable[[str], bool]) -> Callable[[bytes], bytes]:
    def transform(data: bytes) -> bytes:
        out = io.BytesIO()
        with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(out, "w") as zout:
            for item in zin.infolist():
                if keep(item.filename):
                    zout.writestr(item, zin.read(item.filename))
        return out.getvalue()

    return transform


def broken_engine(transform: Callable[[bytes], bytes | None]) -> Setup:
    """Model2.ssp with its Engine2.fmu transformed, saved as ``broken.ssp``."""

    def setup(folder: Path, built: Path) -> None:
        _rewrite_member(
            built / "Model2.ssp", folder / "broken.ssp", "resources/Engine2.fmu", transform
        )

    return setup


def write_file(name: str, content: bytes | str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            path.write_text(content)
        else:
            path.write_bytes(content)

    return setup


def make_dir(name: str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        (folder / name).mkdir(parents=True)

    return setup


def params(doc: dict) -> Setup:
    return write_file("params.json", json.dumps(doc))


SIM = ("simulate", "--temperature", "-20", "--soc", "0.9")
SHORT = (*SIM, "--duration", "0.05", "--ssp", "{built}/Model2.ssp")

CASES: tuple[Case, ...] = (
    # 1 -------------------------------------------------------------------------------------
    Case(
        "fmu-truncated",
        1,
        "an FMU inside the SSP is truncated (half of the file)",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "component 'Engine2' (resources/Engine2.fmu): not a readable zip archive",
        "The FMU file is damaged (an interrupted copy or download): rebuild or copy it again.",
        broken_engine(lambda data: data[: len(data) // 2]),
    ),
    Case(
        "fmu-empty",
        1,
        "an FMU inside the SSP is an empty file",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "(resources/Engine2.fmu): the file is empty",
        "The FMU file has no content: rebuild it (`python build_fmus.py`).",
        broken_engine(lambda data: b""),
    ),
    Case(
        "fmu-not-zip",
        1,
        "an FMU inside the SSP is some other file renamed to .fmu",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "(resources/Engine2.fmu): not a readable zip archive",
        "An FMU is a zip archive; this file is not one.",
        broken_engine(lambda data: b"not an FMU\n" * 20),
    ),
    Case(
        "fmu-no-model-description",
        1,
        "an FMU without modelDescription.xml",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "no modelDescription.xml in the archive",
        "Every FMU must carry modelDescription.xml at its root; the archive is incomplete.",
        broken_engine(_drop_from_fmu(lambda n: n != "modelDescription.xml")),
    ),
    Case(
        "fmu-bad-model-description",
        1,
        "an FMU whose modelDescription.xml is not well-formed XML",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "modelDescription.xml cannot be read",
        "The model description is damaged; rebuild the FMU.",
        broken_engine(
            lambda data: _replace_in_fmu(data, "modelDescription.xml", b"<fmiModelDescription")
        ),
    ),
    Case(
        "fmu-no-binary",
        1,
        "an FMU without a binary for this platform (only win64)",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "no binary for this platform (binaries/linux64/Engine2.so missing; platforms in the "
        "archive: win64)",
        "The FMU was built for other platforms; build it on (or for) this one.",
        broken_engine(_drop_from_fmu(lambda n: not n.startswith("binaries/linux64/"))),
    ),
    Case(
        "fmu-no-resources",
        1,
        "a pythonfmu FMU without its resources/ folder (used to be a segmentation fault)",
        (*SIM, "--duration", "0.05", "--ssp", "broken.ssp", "--out", "run"),
        "pythonfmu FMU without its resources/ folder",
        "The Python slave lives in resources/; without it the FMU cannot run.",
        broken_engine(_drop_from_fmu(lambda n: not n.startswith("resources/"))),
    ),
    Case(
        "ssp-not-zip",
        1,
        "the SSP file is not a zip archive",
        (*SIM, "--ssp", "system.ssp", "--out", "run"),
        "SSP system.ssp: not a readable zip archive",
        "An SSP is a zip archive holding SystemStructure.ssd; this file is not one.",
        write_file("system.ssp", "hello"),
    ),
    # 5 -------------------------------------------------------------------------------------
    Case(
        "out-is-file",
        5,
        "`--out` names an existing file",
        (*SHORT, "--out", "notes.txt"),
        "--out notes.txt: is a file, not a folder",
        "Results go into a folder; give a folder name.",
        write_file("notes.txt", "my notes\n"),
    ),
    Case(
        "out-under-file",
        5,
        "`--out` lies under a file",
        (*SHORT, "--out", "notes.txt/run"),
        "--out notes.txt/run: notes.txt is a file, not a folder",
        "A folder cannot be made inside a file.",
        write_file("notes.txt", "my notes\n"),
    ),
    Case(
        "out-folder-where-file-goes",
        5,
        "the output folder holds a folder called result.csv",
        (*SHORT, "--out", "run"),
        "run/result.csv is a folder where a result file goes",
        "Remove or rename that folder, or choose another --out.",
        make_dir("run/result.csv"),
    ),
    Case(
        "out-foreign-files",
        5,
        "the output folder holds the user's own result.csv",
        (*SHORT, "--out", "run"),
        "--out run: holds result.csv not written by this command",
        "Results never overwrite files crank did not write; choose another folder.",
        write_file("run/result.csv", "my own table\n"),
    ),
    # 8 -------------------------------------------------------------------------------------
    Case(
        "interrupt-simulate",
        8,
        "Ctrl-C during `crank simulate`",
        (*SIM, "--duration", "30", "--ssp", "{built}/Model2.ssp", "--out", "run"),
        "interrupted at t = ",
        "The run stopped at a communication point; the result up to that time is in --out "
        "(summary.json: interrupted_at_s).",
        interrupt_after=3.0,
        exit_code=130,
        kept=("run/result.csv", "run/summary.json"),
    ),
)


def _replace_in_fmu(data: bytes, member: str, content: bytes) -> bytes:
    out = io.BytesIO()
    with zipfile.ZipFile(io.BytesIO(data)) as zin, zipfile.ZipFile(out, "w") as zout:
        for item in zin.infolist():
            zout.writestr(item, content if item.filename == member else zin.read(item.filename))
    return out.getvalue()


def render_markdown(cases: tuple[Case, ...] = CASES) -> str:
    """``docs/errors.md``: the cases grouped by class, with message and meaning."""
    lines = [
        "# Errors and what they mean",
        "",
        "<!-- generated by `python tests/error_cases.py > docs/errors.md`; do not edit -->",
        "",
        "Every `crank` command checks its input before it starts working and reports a problem "
        "as one line on stderr, `crank <command>: error: <cause>`, with exit status 2 (130 "
        "after Ctrl-C). Nothing of yours is overwritten and no temporary folder is left "
        "behind. The cases below are the ones the test suite runs (`tests/test_errors.py`); "
        "the message column shows the part of the line that names the cause.",
        "",
    ]
    for cls, title in CLASSES.items():
        rows = [c for c in cases if c.cls == cls]
        if not rows:
            continue
        lines += [f"## {cls}. {title}", "", "| what happened | message | what it means |"]
        lines.append("|---|---|---|")
        for c in rows:
            message = c.message.replace("|", "\\|")
            lines.append(f"| {c.what} | `{message}` (exit {c.exit_code}) | {c.meaning} |")
        lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    print(render_markdown(), end="")
