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
import os
import re
import shutil
import signal
import zipfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from third_party import FMI_TEST_FMUS, third_party

from orchestrator import Component, Connection, System, write_ssp

CLASSES = {
    1: "Broken FMU or SSP files",
    2: "Wrongly wired systems",
    3: "Unstable or meaningless steps",
    4: "Parameters unphysical together",
    5: "Output folders",
    6: "Records",
    7: "The campaign",
    8: "Interrupts and signals",
    9: "On-board logs (J1939 CAN logs, MDF 4)",
    10: "Unbounded work",
    11: "Outputs that would replace inputs",
    12: "Duplicates",
    13: "Inputs that are something else",
    14: "Records off a cranking's scale",
    15: "FMI 3.0 FMUs: interfaces, arrays, structural parameters and integer ranges",
    16: "Options that contradict the record",
    17: "A full disk",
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
    interrupt_on: str | None = None
    """Send SIGINT as soon as a line on stderr matches this regular expression (class 8): a
    progress line that shows the work is under way, never a fixed delay (a run that got faster
    would end before the signal and the test would fail on a quiet machine)."""
    signum: int = signal.SIGINT
    """The signal ``interrupt_on`` sends (SIGTERM, SIGHUP: exit status 128 + the signal)."""
    timeout: float = 300.0
    """Seconds the command may take (a case that would block gets less)."""
    program: str = "crank"
    """The command run as ``python -m <program>``: ``crank`` or ``orchestrator``."""
    kept: tuple[str, ...] = ()
    """Files that must exist in the folder afterwards (e.g. a partial result)."""
    fsize: int | None = None
    """The run's RLIMIT_FSIZE [bytes], SIGXFSZ ignored: a write beyond it fails with EFBIG as
    one on a full disk fails with ENOSPC (class 17; tested everywhere, no mount needed)."""
    absent: tuple[str, ...] = ()
    """Paths that must not exist afterwards (no empty or partial output folder)."""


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


def edited_system(old: str, new: str, model: int = 2) -> Setup:
    """ModelN.ssp with one text edit of SystemStructure.ssd, saved as ``edited.ssp``."""

    def transform(data: bytes) -> bytes:
        text = data.decode("utf-8")
        assert old in text, old
        return text.replace(old, new, 1).encode("utf-8")

    def setup(folder: Path, built: Path) -> None:
        src = built / f"Model{model}.ssp"
        _rewrite_member(src, folder / "edited.ssp", "SystemStructure.ssd", transform)

    return setup


def _connection(src: str, src_var: str, dst: str, dst_var: str) -> str:
    return (
        f'<ssd:Connection startElement="{src}" startConnector="{src_var}" '
        f'endElement="{dst}" endConnector="{dst_var}" />'
    )


def write_file(name: str, content: bytes | str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(content, str):
            path.write_text(content)
        else:
            path.write_bytes(content)

    return setup


def with_vehicle(text: str, vehicle: str = "T1") -> str:
    """A record's text with the vehicle metadata ``crank diagnose --records`` needs."""
    first, rest = text.split("\n", 1)
    return f"{first}\n# vehicle: {vehicle}\n{rest}"


def make_dir(name: str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        (folder / name).mkdir(parents=True)

    return setup


def params(doc: dict) -> Setup:
    return write_file("params.json", json.dumps(doc))


def reference_fmu(version: int, model: str, edit: Callable[[str], str] | None = None) -> Setup:
    """A Modelica Reference-FMU (third-party, tests/third_party.py: skipped where absent)
    copied as ``<model>.fmu``, its modelDescription.xml passed through ``edit``."""

    def setup(folder: Path, built: Path) -> None:
        source = third_party(FMI_TEST_FMUS) / f"fmi{version}" / f"{model}.fmu"
        if edit is None:
            shutil.copy(source, folder / source.name)
        else:
            _rewrite_member(
                source,
                folder / source.name,
                "modelDescription.xml",
                lambda data: edit(data.decode("utf-8")).encode("utf-8"),
            )

    return setup


def reference_file(member: str) -> Setup:
    """A file of the Reference-FMUs' folder (``results/...``) copied into the case's folder."""

    def setup(folder: Path, built: Path) -> None:
        source = third_party(FMI_TEST_FMUS) / member
        shutil.copy(source, folder / source.name)

    return setup


def _without_co_simulation(text: str) -> str:
    edited = re.sub(r"<CoSimulation[^>]*/>", "", text, count=1)
    assert edited != text
    return edited


def int32_into_int8(folder: Path, built: Path) -> None:
    """``mixed.ssp``: an FMI 2 Feedthrough's Int32 output (300) drives an FMI 3 Int8 input."""
    for version in (2, 3):
        source = third_party(FMI_TEST_FMUS) / f"fmi{version}" / "Feedthrough.fmu"
        shutil.copy(source, folder / f"Feedthrough{version}.fmu")
    system = System(
        "mixed",
        [
            Component("FT2", folder / "Feedthrough2.fmu", {"Int32_input": 300}),
            Component("FT3", folder / "Feedthrough3.fmu"),
        ],
        [Connection("FT2", "Int32_output", "FT3", "Int8_input")],
    )
    write_ssp(folder / "mixed.ssp", system)
    for version in (2, 3):
        (folder / f"Feedthrough{version}.fmu").unlink()


RECORD = Path(__file__).resolve().parent.parent / "data" / "default_campaign" / "crank_-20C_01.csv"
RECORD_M10 = RECORD.with_name("crank_-10C_01.csv")
"""A record of the bundled campaign at −10 °C."""


CALIBRATION = json.dumps(
    {
        name: values
        for name, values in json.loads(
            (RECORD.parents[2] / "fmus" / "parameters" / "physical_defaults.json").read_text()
        ).items()
        if name in ("Engine2", "StarterMotor2")
    }
)
"""A Model 2 calibration (engine and starter) for `crank diagnose`: the physical defaults."""


def edited_record(name: str, old: str, new: str) -> Setup:
    """A bundled record (from the campaign, so with its campaign key) with one text edit."""

    def setup(folder: Path, built: Path) -> None:
        text = RECORD.read_text(encoding="utf-8")
        assert old in text
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_text(text.replace(old, new, 1), encoding="utf-8")

    return setup


def edited_record_into(name: str, old: str, new: str) -> Setup:
    """One text edit of a record another setup already wrote into the folder."""

    def setup(folder: Path, built: Path) -> None:
        text = (folder / name).read_text(encoding="utf-8")
        assert old in text
        (folder / name).write_text(text.replace(old, new, 1), encoding="utf-8")

    return setup


def speed_only_record(name: str) -> Setup:
    """The bundled record with its current and voltage columns taken out (an on-board log)."""

    def setup(folder: Path, built: Path) -> None:
        lines = RECORD.read_text(encoding="utf-8").splitlines()
        k = next(i for i, line in enumerate(lines) if line.startswith("time [s]"))
        assert lines[k] == "time [s],I [A],U_b [V],speed [rpm]"
        rows = [",".join((cells := line.split(","))[:1] + cells[3:]) for line in lines[k:]]
        (folder / name).write_text("\n".join([*lines[:k], *rows]) + "\n", encoding="utf-8")

    return setup


def _scaled_column(column: int, factor: float) -> str:
    """The bundled record with one data column multiplied by ``factor`` (its label kept, the
    ``fs`` metadata dropped): a value in another unit than its label says."""
    lines = []
    for line in RECORD.read_text(encoding="utf-8").splitlines():
        if line.startswith("# fs"):
            continue
        if line and not line.startswith(("#", "time")):
            cells = line.split(",")
            cells[column] = repr(float(cells[column]) * factor)
            line = ",".join(cells)
        lines.append(line)
    return "\n".join(lines) + "\n"


def _from_time(t0: float) -> str:
    """The bundled record without its samples before ``t0`` [s] (a logging begun late)."""
    lines = RECORD.read_text(encoding="utf-8").splitlines()
    kept = [x for x in lines if x.startswith(("#", "time")) or float(x.split(",")[0]) >= t0]
    return "\n".join(kept) + "\n"


def corrupt_mat(name: str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        from estimation.formats import load_record, save_record

        save_record(load_record(RECORD), folder / name)
        data = bytearray((folder / name).read_bytes())
        data[300:400] = bytes(100)  # inside the compressed variables
        (folder / name).write_bytes(bytes(data))

    return setup


def sparse_file(name: str, size: int) -> Setup:
    """A file of ``size`` bytes that takes no disk space."""

    def setup(folder: Path, built: Path) -> None:
        with open(folder / name, "wb") as fh:
            fh.truncate(size)

    return setup


def fifo(name: str) -> Setup:
    """A named pipe called ``name``: reading it blocks until someone writes (nobody will)."""

    def setup(folder: Path, built: Path) -> None:
        os.mkfifo(folder / name)

    return setup


def symlink(name: str, target: str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        (folder / name).symlink_to(target)

    return setup


def all_of(*setups: Setup) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        for one in setups:
            one(folder, built)

    return setup


def truck_log(name: str, frames: Callable[[], list], ordered: bool = True) -> Setup:
    """A candump log of J1939 frames built by hand (tests/j1939_frames.py) and the
    calibration `crank diagnose` needs."""

    def setup(folder: Path, built: Path) -> None:
        from j1939_frames import write_candump

        write_candump(folder / name, frames(), ordered)
        (folder / "cal.json").write_text(CALIBRATION)

    return setup


def _frames(**kwargs: object) -> Callable[[], list]:
    def make() -> list:
        from j1939_frames import crank_frames

        return crank_frames(**kwargs)  # type: ignore[arg-type]

    return make


def _without_eec1() -> list:
    from j1939_frames import EEC1, crank_frames

    return [f for f in crank_frames(3.0, 4.5, t_end=6.0) if f[1] != EEC1]


def _clock_jump() -> list:
    frames = _frames(t_on=8.0, t_off=9.5, t_end=11.0)()
    return [(t - 3.0 if t > 5.0 else t, i, d) for t, i, d in frames]


def _two_cranks_close() -> list:
    first = _frames(t_on=3.0, t_off=4.2, t_end=7.98, run_rpm=None)()
    return first + _frames(t_on=10.0, t_off=11.2, t_begin=8.0, t_end=14.0)()


def _starter_inhibited() -> list:
    from j1939_frames import EEC1, eec1

    frames = _frames(t_on=3.0, t_off=4.5, t_end=6.0)()
    return [(t, i, eec1(700.0, 4) if i == EEC1 and t >= 3.0 else d) for t, i, d in frames]


def _mdf_without_speed(name: str) -> Setup:
    def setup(folder: Path, built: Path) -> None:
        import numpy as np
        from asammdf import MDF, Signal

        t = np.arange(0.0, 5.0, 0.02)
        mdf = MDF(version="4.10")
        mdf.append([Signal(np.full(t.size, -10.0), t, name="AmbientAirTemp", unit="degC")])
        mdf.save(folder / name, overwrite=True)
        (folder / "cal.json").write_text(CALIBRATION)

    return setup


def _mdf_cut(name: str) -> Setup:
    """An MDF 4 log of an engine speed cut to 40 % of its bytes (a logger that lost power)."""

    def setup(folder: Path, built: Path) -> None:
        import numpy as np
        from asammdf import MDF, Signal

        t = np.arange(0.0, 8.0, 0.01)
        mdf = MDF(version="4.10")
        mdf.append([Signal(np.where(t > 3.0, 150.0, 0.0), t, name="EngSpeed", unit="rpm")])
        mdf.save(folder / name, overwrite=True)
        data = (folder / name).read_bytes()
        (folder / name).write_bytes(data[: int(0.4 * len(data))])
        (folder / "cal.json").write_text(CALIBRATION)

    return setup


def _damaged_journal(folder: Path, built: Path) -> None:
    """A finished batch (one unreadable record) in ``out``, its journal's line garbled, and a
    good record added to the fleet."""
    import subprocess
    import sys

    (folder / "fleet").mkdir()
    (folder / "fleet" / "x.csv").write_text("not a record\n")
    (folder / "cal.json").write_text(CALIBRATION)
    argv = ["diagnose", "--records", "fleet", "--calibration", "cal.json", "--out", "out"]
    subprocess.run([sys.executable, "-m", "crank", *argv], cwd=folder, check=True,
                   capture_output=True, timeout=300)  # fmt: skip
    journal = folder / "out" / "diagnoses.jsonl"
    journal.write_text("{not json\n" + journal.read_text())
    (folder / "fleet" / "a.csv").write_text(with_vehicle(RECORD.read_text()))


NO_SPEED_DBC = """VERSION ""
BS_:
BU_: Engine
BO_ 2566843904 ET1: 8 Engine
 SG_ EngCoolantTemp : 0|8@1+ (1,-40) [-40|210] "degC" Vector__XXX
"""

# --------------------------------------------------------------------------------------------
# Command lines and cases of a repeated shape


def cli(*words: str, **options: str) -> tuple[str, ...]:
    """A command line: ``words`` as given, then ``--name value`` per option in the order
    given (``_`` in a name is ``-``)."""
    argv = list(words)
    for name, value in options.items():
        argv += ["--" + name.replace("_", "-"), value]
    return tuple(argv)


M1, M2 = "{built}/Model1.ssp", "{built}/Model2.ssp"
SIM = ("simulate", "--temperature", "-20", "--soc", "0.9")
SHORT = (*SIM, "--duration", "0.05", "--ssp", M2)
DIAGNOSE_LOG = ("diagnose", "--record", "truck.log", "--calibration", "cal.json", "--out", "diag")


def diagnose(*extra: str, record: str = "rec.csv") -> tuple[str, ...]:
    """``crank diagnose`` of ``record`` with the calibration ``cal.json`` into ``diag``."""
    return ("diagnose", *extra, "--record", record, "--calibration", "cal.json", "--out", "diag")


def estimate_battery(*extra: str, data: str = "rec.csv") -> tuple[str, ...]:
    """``crank estimate battery`` of ``data`` into ``est``."""
    return ("estimate", "battery", *extra, "--data", data, "--out", "est")


BUNDLED = write_file("rec.csv", RECORD.read_bytes())
"""The bundled record as ``rec.csv``."""
CAL = write_file("cal.json", CALIBRATION)
"""The calibration of `crank diagnose` as ``cal.json``."""
BUNDLED_AND_CAL = all_of(BUNDLED, CAL)


def short_run(
    id: str, cls: int, what: str, ssp: str, message: str, meaning: str, setup: Setup
) -> Case:
    """A 50 ms ``crank simulate`` of the system file ``ssp`` that ``setup`` makes (a broken
    FMU inside it, an edited wiring)."""
    argv = (*SIM, "--duration", "0.05", "--ssp", ssp, "--out", "run")
    return Case(id, cls, what, argv, message, meaning, setup)


CASES: tuple[Case, ...] = (
    # 1 -------------------------------------------------------------------------------------
    short_run(
        "fmu-truncated",
        1,
        "an FMU inside the SSP is truncated (half of the file)",
        "broken.ssp",
        "component 'Engine2' (resources/Engine2.fmu): not a readable zip archive",
        "The FMU file is damaged (an interrupted copy or download): rebuild or copy it again.",
        broken_engine(lambda data: data[: len(data) // 2]),
    ),
    short_run(
        "fmu-empty",
        1,
        "an FMU inside the SSP is an empty file",
        "broken.ssp",
        "(resources/Engine2.fmu): the file is empty",
        "The FMU file has no content: rebuild it (`python build_fmus.py`).",
        broken_engine(lambda data: b""),
    ),
    short_run(
        "fmu-not-zip",
        1,
        "an FMU inside the SSP is some other file renamed to .fmu",
        "broken.ssp",
        "(resources/Engine2.fmu): not a readable zip archive",
        "An FMU is a zip archive; this file is not one.",
        broken_engine(lambda data: b"not an FMU\n" * 20),
    ),
    short_run(
        "fmu-no-model-description",
        1,
        "an FMU without modelDescription.xml",
        "broken.ssp",
        "no modelDescription.xml in the archive",
        "Every FMU must carry modelDescription.xml at its root; the archive is incomplete.",
        broken_engine(_drop_from_fmu(lambda n: n != "modelDescription.xml")),
    ),
    short_run(
        "fmu-bad-model-description",
        1,
        "an FMU whose modelDescription.xml is not well-formed XML",
        "broken.ssp",
        "modelDescription.xml cannot be read",
        "The model description is damaged; rebuild the FMU.",
        broken_engine(
            lambda data: _replace_in_fmu(data, "modelDescription.xml", b"<fmiModelDescription")
        ),
    ),
    short_run(
        "fmu-no-binary",
        1,
        "an FMU without a binary for this platform (only win64)",
        "broken.ssp",
        "no binary for this platform (binaries/linux64/Engine2.so missing; platforms in the "
        "archive: win64)",
        "The FMU was built for other platforms; build it on (or for) this one.",
        broken_engine(_drop_from_fmu(lambda n: not n.startswith("binaries/linux64/"))),
    ),
    short_run(
        "fmu-no-resources",
        1,
        "a pythonfmu FMU without its resources/ folder (used to be a segmentation fault)",
        "broken.ssp",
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
    # 2 -------------------------------------------------------------------------------------
    short_run(
        "ssp-input-undriven",
        2,
        "an SSP whose engine input T_em is not connected (used to crank at 0 rpm, exit 0)",
        "edited.ssp",
        "input Engine2.T_em is not driven by StarterMotor2.T_em",
        "The system file is not wired as the model needs (thesis Fig. 3.1); the message lists "
        "the inputs left at their start values.",
        edited_system(_connection("StarterMotor2", "T_em", "Engine2", "T_em"), ""),
    ),
    short_run(
        "ssp-self-connection",
        2,
        "an SSP that feeds the starter's current output into its own voltage input",
        "edited.ssp",
        "connects StarterMotor2 to its own input",
        "Each problem of the wiring is listed (here also the unit clash A -> V).",
        edited_system(
            _connection("Battery", "U_b", "StarterMotor2", "U_b"),
            _connection("StarterMotor2", "I", "StarterMotor2", "U_b"),
        ),
    ),
    short_run(
        "ssp-binding-out-of-range",
        2,
        "an SSP parameter binding outside the variable's range (K_E = 5 V/K)",
        "edited.ssp",
        "parameter Battery.K_E = 5.0 V/K is outside its range [0, 1]",
        "SSP bindings are applied (after the defaults, before --params and the operating "
        "point) and checked against the FMU's model description first.",
        edited_system('<ssv:Real value="0.0072" />', '<ssv:Real value="5.0" />'),
    ),
    short_run(
        "ssp-binding-wrong-type",
        2,
        "an SSP binding of the Integer rc_form given as a Real 0.5",
        "edited.ssp",
        "parameter Battery.rc_form is Integer; got 0.5",
        "A binding must have the variable's type.",
        edited_system('<ssv:Integer value="0" />', '<ssv:Real value="0.5" />'),
    ),
    Case(
        "ssp-other-model",
        2,
        "`--ssp` of Model 1 given to `--model 2`",
        (*SIM, "--duration", "0.05", "--ssp", "{built}/Model1.ssp", "--out", "run"),
        "has no component 'StarterMotor2', 'Engine2' of Model 2",
        "Give the system of the model you simulate (or change --model).",
    ),
    # 3 -------------------------------------------------------------------------------------
    Case(
        "step-too-large",
        3,
        "`--step 0.05` for Model 1 at +20 °C (used to give 790 rpm against 298 rpm, exit 0)",
        cli("simulate", model="1", temperature="20", soc="0.9", step="0.05", ssp=M1, out="run"),
        "steps per compression period at 790 rpm (needs >= 2): the result is meaningless",
        "The starter sees the engine speed only at communication points; fewer than 2 per "
        "compression period alias the speed ripple (criterion: cranking/step_check.py). Nothing is "
        "written; use the step the message suggests. Between 2 and 10 steps, a warning.",
    ),
    Case(
        "step-beyond-any-crank",
        3,
        "`--step 1` for Model 2 (used to give 2346 rpm, exit 0)",
        (*SIM, "--step", "1", "--ssp", "{built}/Model2.ssp", "--out", "run"),
        "--step 1 s is longer than half a compression period even at 50 rpm",
        "Refused before any work: no cranking speed makes such a step meaningful.",
    ),
    Case(
        "stiff-coupling",
        3,
        "an engine inertia of 0.01 kg·m² at the default step (diverged from the reference)",
        (*SIM, *cli(duration="1", ssp=M2, params="params.json", out="run")),
        "sustained mechanical coupling h·k/J = 3.9 > 0.9 at the quasi-steady crank of 175 rpm",
        "Judged from the parameters before the run: the engine is stepped on the torque "
        "extrapolated from the last two points while the speed it depends on moves; beyond "
        "h·k/J = 0.9 at the quasi-steady crank that coupling is unstable (beyond 0.25 a "
        "warning; docs/step-check.md). Use the --step the message names.",
        params({"Engine2": {"J": 0.01}}),
    ),
    Case(
        "duration-beyond-memory",
        3,
        "`--duration 1e9` (used to ask for 7 TiB and die with a traceback)",
        cli(
            "simulate", master="reference", temperature="-20", soc="0.9", duration="1e9", out="run"
        ),
        "of memory is free: shorten --duration or enlarge --step",
        "The results would not fit in memory; refused before any work.",
    ),
    Case(
        "battery-empty-reference",
        3,
        "a reference run longer than the battery lasts (SOC 0.02)",
        cli("simulate", master="reference", temperature="-20", soc="0.02", duration="5", out="run"),
        "reference: battery empty at t = ",
        "The battery ran empty before --duration; shorten it or start fuller.",
    ),
    Case(
        "cosim-chatters-in-range",
        3,
        "T_fric_em = 1000 N·m (its declared maximum): the co-simulation chattered",
        cli(
            "simulate",
            model="2",
            temperature="-20",
            soc="0.9",
            duration="1",
            params="params.json",
            out="run",
        ),
        "times its quasi-steady crawl of 2.25 rpm (more than 1",
        "The first step throws the engine to 11.7 rpm, 5.2 times the crawl the motor friction "
        "leaves; at 1 ms the run chattered (T_em ±1e4 N·m, 14.9 rpm against 2.3 rpm from "
        "--master reference). Refused before the run; at the step the message names (0.1 ms) "
        "it agrees (2.2 rpm). A result that departs from physics all the same (T_em "
        "switching sign every step, the engine turning backwards) is refused after the run.",
        params({"StarterMotor2": {"T_fric_em": 1000.0}}),
    ),
    Case(
        "cosim-inrush-unstable",
        3,
        "Model 1 with kappa_em = 10 H (its declared maximum): the first step overshoots",
        cli(
            "simulate",
            model="1",
            temperature="-20",
            soc="0.9",
            duration="1",
            params="params.json",
            out="run",
        ),
        "throws the engine to 3.67e+03 rpm, 641 times its quasi-steady crawl of 5.72 rpm",
        "The first step, taken on the starter torque at standstill, throws the engine far past "
        "the speed its starter can hold; it coasts back on its load alone (448 rpm against "
        "3.9 rpm from --master reference). Refused from the parameters before any simulation "
        "(docs/step-check.md); at the step the message names (0.1 ms) the run agrees.",
        params({"StarterMotor1": {"kappa_em": 10.0}}),
    ),
    # 4 -------------------------------------------------------------------------------------
    Case(
        "emf-negative",
        4,
        "`K_E = 1 V/K` (inside its range) at +20 °C: negative EMF (used to run with I < 0)",
        cli(
            "simulate",
            temperature="20",
            soc="0.9",
            duration="0.05",
            ssp=M2,
            params="params.json",
            out="run",
        ),
        "EMF E_m = E_m0 - K_E·T·(1 - SOC) = -3.715 V is not > 0 (B1)",
        "Each parameter is in range but together they describe no battery; checked at "
        "initialization by the Battery FMU and the reference.",
        params({"Battery": {"K_E": 1.0}}),
    ),
    Case(
        "emf-negative-reference",
        4,
        "the same with `--master reference`",
        cli(
            "simulate",
            master="reference",
            temperature="20",
            soc="0.9",
            duration="0.05",
            params="params.json",
            out="run",
        ),
        "Battery: parameters E_m0 = 25.6 V, K_E = 1 V/K",
        "The monolithic reference applies the same cross-checks (fmus/consistency.py).",
        params({"Battery": {"K_E": 1.0}}),
    ),
    Case(
        "engine-geometry",
        4,
        "a connecting rod shorter than the crank radius",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "parameter l = 0.05 m must exceed the crank radius S/2",
        "The slider-crank geometry (§3.2) is impossible.",
        params({"Engine2": {"l": 0.05}}),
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
        "out-unwritable",
        5,
        "`--out` in a folder nobody may write to (also root: /proc)",
        (*SHORT, "--out", "/proc/crank-run"),
        "--out /proc/crank-run: cannot write to /proc (permission denied)",
        "Tried before any work (by creating a probe file, since root ignores mode bits).",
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
    # 6 -------------------------------------------------------------------------------------
    Case(
        "mat-tiny",
        6,
        "a .mat record of a few bytes",
        (*SHORT[:-2], "--compare", "tiny.mat", "--out", "run"),
        "tiny.mat: not a readable MATLAB file, truncated or corrupted",
        "The file is not a complete MATLAB file.",
        write_file("tiny.mat", b"MATLAB 5.0"),
    ),
    Case(
        "mat-corrupt",
        6,
        "a .mat record whose compressed data are damaged",
        (*SHORT[:-2], "--compare", "corrupt.mat", "--out", "run"),
        "corrupt.mat: not a readable MATLAB file, truncated or corrupted",
        "The file was damaged after it was written; export it again.",
        corrupt_mat("corrupt.mat"),
    ),
    Case(
        "csv-huge-field",
        6,
        "a CSV record with a cell beyond the csv module's field limit",
        (*SHORT[:-2], "--compare", "big.csv", "--out", "run"),
        "big.csv, line 15: not a CSV cranking record (field larger than field limit",
        "Some line is no table row (binary data, a pasted blob); the line is named.",
        edited_record("big.csv", "\n0.001,", "\n" + "9" * 200_000 + ","),
    ),
    Case(
        "sensor-accuracy-metadata",
        6,
        "a record whose `sensor_accuracy` metadata holds a negative σ",
        estimate_battery("--workers", "1", data="acc.csv"),
        "acc.csv: metadata 'sensor_accuracy': U_b = '-0.01' is not a finite number ≥ 0",
        "The record declares its sensors' 1σ constant offsets (SI: U_b in V, I in A, omega in "
        "rad/s) as `channel=value,…`; fix the line or override it with --sensor-accuracy.",
        edited_record("acc.csv", "U_b=0.01", "U_b=-0.01"),
    ),
    Case(
        "sensor-accuracy-option",
        6,
        "`--sensor-accuracy` naming a channel that has none",
        cli("estimate", "battery", data="rec.csv", out="est", sensor_accuracy="T=1"),
        "--sensor-accuracy: 'T=1' is not 'channel=value' with channel one of U_b, I, omega",
        "Give the sensors' 1σ constant offsets in SI, e.g. U_b=0.01,I=2 (V, A; omega in rad/s).",
        BUNDLED,
    ),
    Case(
        "battery-structure-option",
        6,
        "`crank estimate battery --structure` naming no battery structure",
        cli("estimate", "battery", data="rec.csv", out="est", structure="rc2"),
        "argument --structure: invalid choice: 'rc2'",
        "The battery stage fits select (all three, one kept), thesis, kinetic or kinetic+E_m0 "
        "(docs/battery.md, docs/estimation.md §7a).",
        BUNDLED,
    ),
    Case(
        "record-huge",
        6,
        "a 300 MiB file given as a record",
        (*SHORT[:-2], "--compare", "huge.csv", "--out", "run"),
        "huge.csv: 300 MiB is more than a cranking record can be",
        "Records are read whole; cut the cranking(s) out of a long logging first.",
        sparse_file("huge.csv", 300 * 2**20),
    ),
    Case(
        "record-no-temperature",
        6,
        "`--compare` with a record that does not state its temperature",
        cli("simulate", soc="0.9", ssp=M2, compare="r.csv", out="run"),
        "the record does not give its ambient temperature (T_amb); give --temperature",
        "A fit at a guessed operating point would mislead; without a record, `crank simulate` "
        "names the defaults it uses (stderr and summary.json: operating_point_defaults).",
        edited_record("r.csv", "# T_amb [K]: 253.14999999999998\n", ""),
    ),
    Case(
        "record-battery-stage-no-current",
        6,
        "`crank estimate battery` on a record without current and voltage (an on-board log)",
        estimate_battery(data="r.csv"),
        "r.csv: no battery current (I) in the record; the battery stage needs battery current "
        "(I) and battery voltage (U_b)",
        "The battery stage drives Battery.fmu with the measured current and fits the voltage; "
        "records of engine speed alone serve the cranking stage and `crank diagnose --sensors "
        "speed`.",
        speed_only_record("r.csv"),
    ),
    Case(
        "record-diagnose-voltage-missing",
        6,
        "`crank diagnose --sensors speed+voltage` on a record without voltage",
        diagnose("--sensors", "speed+voltage", record="r.csv"),
        "r.csv: no battery voltage (U_b) in the record; crank diagnose --sensors speed+voltage "
        "needs engine speed (omega) and battery voltage (U_b)",
        "Choose the sensor case the record has: `--sensors speed` needs the engine speed and a "
        "temperature only.",
        all_of(speed_only_record("r.csv"), write_file("cal.json", CALIBRATION)),
    ),
    Case(
        "record-diagnose-speed-sensor-metadata",
        6,
        "a speed-only record whose metadata names a speed sensor the package does not know",
        diagnose(record="r.csv"),
        "r.csv: metadata speed_sensor 'EEC2' is neither a preset ('J1939 EEC1', '1 kHz test-cell "
        "sensor') nor 'NAME; period T s; window N firings|instantaneous; resolution Q rpm'",
        "The fit compares the measured speed with the simulated one as that sensor reports it "
        "(docs/onboard.md): the instantaneous speed of a test-cell pick-up, or the J1939 EEC1 "
        "mean over the last firing interval. Name one of the presets, describe the sensor, or "
        "give `--speed-sensor`.",
        all_of(
            speed_only_record("r.csv"),
            edited_record_into("r.csv", "# lapse: 1\n", "# lapse: 1\n# speed_sensor: EEC2\n"),
            write_file("cal.json", CALIBRATION),
        ),
    ),
    Case(
        "diagnose-speed-sensor-option",
        6,
        "`crank diagnose --speed-sensor` with a period that is not a positive number",
        diagnose(
            "--speed-sensor",
            "EEC1; period -0.02 s; window 1 firings; resolution 0.125 rpm",
            record="r.csv",
        ),
        "speed sensor period must be > 0 s, got -0.02",
        "A sensor reads every `period` seconds (J1939 EEC1: 0.01–0.02 s) the mean speed over "
        "`window` firing intervals (or the instantaneous speed), in steps of `resolution`.",
        all_of(speed_only_record("r.csv"), write_file("cal.json", CALIBRATION)),
    ),
    Case(
        "capacity-one-temperature",
        6,
        "`crank estimate capacity` with a capacity test at one temperature",
        ("estimate", "capacity", "--data", "cap.csv", "--out", "kt.json"),
        "cap.csv: 1 test temperature(s)",
        "K_t(T) is the charge at T relative to that at 25 °C (docs/battery.md): the test needs "
        "25 °C and at least one other temperature.",
        write_file("cap.csv", "temperature_C,charge_Ah\n25,100\n"),
        absent=("kt.json",),
    ),
    Case(
        "capacity-no-reference",
        6,
        "a capacity test that neither includes nor encloses 25 °C",
        ("estimate", "capacity", "--data", "cap.csv", "--out", "kt.json"),
        "which the test must include or enclose",
        "The table is anchored at 25 °C, where C_0 is rated; test there too (or on both sides).",
        write_file("cap.csv", "temperature_C,charge_Ah\n0,100\n-20,90\n"),
        absent=("kt.json",),
    ),
    # 7 -------------------------------------------------------------------------------------
    Case(
        "campaign-foreign-folder",
        7,
        "`crank campaign --out` a folder holding the user's own files",
        ("campaign", "--temperatures=20", "--max-per-temperature", "1", "--out", "mine"),
        "--out mine: not empty and not a campaign folder (holds manifest.json, notes.txt)",
        "A campaign writes manifest.json, truth.json and records; it never does so over files "
        "it did not write. Use a new or empty folder.",
        all_of(write_file("mine/notes.txt", "mine\n"), write_file("mine/manifest.json", "{}")),
    ),
    Case(
        "campaign-foreign-record",
        7,
        "a user's file with a record's name inside a campaign folder",
        ("campaign", "--temperatures=20", "--max-per-temperature", "1", "--out", "camp"),
        "camp: crank_+20C_01.csv has a record's name but was not written by a campaign",
        "The campaign would replace it; move it away.",
        all_of(
            edited_record("camp/crank_+0C_01.csv", "", ""),
            write_file("camp/crank_+20C_01.csv", "time,I\n0,0\n"),
        ),
    ),
    Case(
        "campaign-truth-unphysical",
        7,
        "a truth file whose battery EMF turns negative as the series runs down (K_E = 1)",
        ("campaign", "--temperatures=-20", "--truth", "params.json", "--out", "camp"),
        "truth parameters, series -20 °C: Battery: parameters E_m0 = 25.6 V, K_E = 1 V/K",
        "Checked over the campaign's SOC range before any record (used to write records of "
        "negative current).",
        params({"Battery": {"K_E": 1.0}}),
    ),
    Case(
        "campaign-worker-fmu-error",
        7,
        "an FMU error inside a worker process (`--simulator cosim --jobs 2`)",
        cli(
            "campaign",
            "--temperatures=20,0",
            simulator="cosim",
            jobs="2",
            max_per_temperature="1",
            truth="params.json",
            out="camp",
        ),
        "FMU 'Engine2': fmi2GetReal returned error at t = 0 s: Engine2 'Engine2': parameter l",
        "The worker's error arrives with its cause (it used to be BrokenProcessPool).",
        params({"Engine2": {"l": 0.05}}),
    ),
    Case(
        "campaign-bus-period",
        7,
        "`crank campaign --sensors on-board --bus-period 0.5`",
        cli("campaign", sensors="on-board", bus_period="0.5", out="camp"),
        "--bus-period 0.5 s: use 0.001 … 0.1",
        "J1939 broadcasts EEC1 every 10–20 ms; the option takes 1 ms to 100 ms.",
    ),
    Case(
        "campaign-sensors",
        7,
        "`crank campaign --sensors truck`",
        ("campaign", "--sensors", "truck", "--out", "camp"),
        "argument --sensors: invalid choice: 'truck'",
        "The sensor presets are test-cell (current, voltage, speed) and on-board (the CAN bus).",
    ),
    Case(
        "campaign-cosim-step-coarse",
        7,
        "`crank campaign --simulator cosim --cosim-step 0.05 --model 1`",
        cli(
            "campaign",
            "--temperatures=20",
            simulator="cosim",
            cosim_step="0.05",
            model="1",
            max_per_temperature="1",
            jobs="1",
            out="camp",
        ),
        "--cosim-step 0.05 s gives 0.33 steps per compression period at 1466 rpm",
        "The campaign applies the step check of `crank simulate` to every co-simulated record "
        "(the records cranked at 1466 rpm); no record is written at a refused step.",
    ),
    Case(
        "campaign-cosim-step-meaningless",
        7,
        "`crank campaign --simulator cosim --cosim-step 0.5`",
        cli("campaign", simulator="cosim", cosim_step="0.5", out="camp"),
        "--cosim-step 0.5 s is longer than half a compression period even at 50 rpm",
        "Refused before any record, as `crank simulate --step 0.5` is.",
    ),
    Case(
        "campaign-cosim-step-warned",
        7,
        "`crank campaign --simulator cosim --cosim-step 0.02 --model 1`: a step simulate warns of",
        cli(
            "campaign",
            "--temperatures=20",
            simulator="cosim",
            cosim_step="0.02",
            model="1",
            max_per_temperature="1",
            jobs="1",
            out="camp",
        ),
        "--cosim-step 0.02 s: only 2.62 steps per compression period at 458 rpm",
        "The records cranked at 458 rpm against the reference's 287: what `crank simulate` "
        "only warns about is refused for a campaign, whose records are the truth of later "
        "fits; the folder it made is removed again.",
        absent=("camp",),
    ),
    Case(
        "diagnose-calibration-unsimulable",
        7,
        "`crank diagnose` with a calibration whose engine inertia is 0.01 kg·m²",
        diagnose(),
        "calibration cal.json: the fit's step 0.001 s: sustained mechanical coupling h·k/J = 3.91",
        "The diagnosis applies the step check of `crank simulate` to its first simulation; it "
        "used to fit on a diverging co-simulation for minutes.",
        all_of(
            BUNDLED,
            write_file(
                "cal.json",
                json.dumps(
                    {
                        k: {**v, "J": 0.01} if k == "Engine2" else v
                        for k, v in json.loads(CALIBRATION).items()
                    }
                ),
            ),
        ),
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
        interrupt_on=r"^simulate Model2: ",  # the stepping has begun (about 1.5 s remain)
        exit_code=130,
        kept=("run/result.csv", "run/summary.json"),
    ),
    Case(
        "interrupt-campaign",
        8,
        "Ctrl-C during `crank campaign --jobs 2`",
        ("campaign", "--temperatures=20,0,-10", "--jobs", "2", "--out", "camp"),
        "interrupted; ",
        "The workers stop; the records made so far are kept and listed in manifest.json, and "
        "the same command resumes.",
        interrupt_on=r"^campaign: .* start 1: ",  # the first record made; dozens remain
        exit_code=130,
        kept=("camp/manifest.json",),
    ),
    Case(
        "interrupt-estimate",
        8,
        "Ctrl-C during `crank estimate battery`",
        estimate_battery("--workers", "1"),
        "interrupted",
        "Ctrl-C is honoured between two simulations, never inside an FMU call; every finished "
        "evaluation stays in --out/checkpoints and the same command resumes from there.",
        BUNDLED,
        interrupt_on=r"^estimate battery( \[[\w+-]+\])?: \[0/1\] rec: ",  # a fit is under way
        exit_code=130,
        kept=("est/checkpoints/run.json",),
    ),
    Case(
        "interrupt-diagnose",
        8,
        "Ctrl-C during `crank diagnose`",
        diagnose(),
        "interrupted",
        "Ctrl-C is honoured between two simulations (fit and forecast); no result file is written.",
        BUNDLED_AND_CAL,
        interrupt_on=r"^diagnose .*: speed: least squares",  # the fit has started
        exit_code=130,
    ),
    Case(
        "terminate-estimate",
        8,
        "SIGTERM (`kill PID`) to `crank estimate battery --workers 2`",
        estimate_battery("--workers", "2"),
        "interrupted by SIGTERM",
        "Ended like Ctrl-C: the worker processes (and multiprocessing's resource tracker) are "
        "stopped, the checkpoints stay in --out/checkpoints and the same command resumes.",
        BUNDLED,
        interrupt_on=r"^estimate battery( \[[\w+-]+\])?: \[0/1\] rec: ",
        signum=signal.SIGTERM,
        exit_code=143,
        kept=("est/checkpoints/run.json",),
    ),
    Case(
        "terminate-estimate-dask-local",
        8,
        "SIGTERM to `crank estimate battery --workers 2 --scheduler local` (a Dask LocalCluster)",
        estimate_battery("--workers", "2", "--scheduler", "local"),
        "interrupted by SIGTERM",
        "Ended like Ctrl-C: the cluster's scheduler, nannies and workers stop without their own "
        "log lines (a cancelled task used to print Dask's warnings before the one line); the "
        "checkpoints stay in --out/checkpoints.",
        BUNDLED,
        interrupt_on=r"^estimate battery( \[[\w+-]+\])?: \[0/1\] rec: ",
        signum=signal.SIGTERM,
        exit_code=143,
        kept=("est/checkpoints/run.json",),
    ),
    Case(
        "hangup-diagnose",
        8,
        "SIGHUP (the terminal closed) to `crank diagnose --workers 2`",
        diagnose("--workers", "2"),
        "interrupted by SIGHUP",
        "Ended like Ctrl-C: the worker processes stop; no result file is written.",
        BUNDLED_AND_CAL,
        interrupt_on=r"^diagnose .*: speed: least squares",
        signum=signal.SIGHUP,
        exit_code=129,
    ),
    # 9 -------------------------------------------------------------------------------------
    Case(
        "onboard-dbc-missing",
        9,
        "`--dbc` a file that does not exist",
        (*DIAGNOSE_LOG, "--dbc", "nope.dbc"),
        "nope.dbc: no such DBC file",
        "Without --dbc the shipped J1939 DBC is used.",
        truck_log("truck.log", _frames(t_on=3.0, t_off=4.5, t_end=6.0)),
    ),
    Case(
        "onboard-crank-zero",
        9,
        "`--crank 0`",
        (*DIAGNOSE_LOG, "--crank", "0"),
        "--crank must be >= 1, got '0'",
        "Cranks are counted from 1 in the order of the log.",
        truck_log("truck.log", _frames(t_on=3.0, t_off=4.5, t_end=6.0)),
    ),
    Case(
        "onboard-crank-beyond",
        9,
        "`--crank 3` of a log with two cranks",
        (*DIAGNOSE_LOG, "--crank", "3"),
        "truck.log: --crank 3: the log holds 2 crank(s)",
        "Cranks are counted from 1 in the order of the log.",
        truck_log("truck.log", _two_cranks_close),
    ),
    Case(
        "onboard-corrupt-log",
        9,
        "a `.log` that is not a candump log",
        DIAGNOSE_LOG,
        "truck.log: not a readable CAN log, truncated or corrupted",
        "candump -l writes one '(seconds) bus ID#DATA' per line; python-can could not read it.",
        all_of(
            write_file("truck.log", "hello world\nthis is not a log\n"),
            write_file("cal.json", CALIBRATION),
        ),
    ),
    Case(
        "onboard-no-eec1",
        9,
        "`crank diagnose --record` a CAN log without EEC1 frames",
        DIAGNOSE_LOG,
        "truck.log: EngSpeed: no EEC1 frames (PGN 61444, engine speed SPN 190) in the log",
        "The engine speed comes in EEC1 from the engine controller; a log of another bus (or "
        "filtered) lacks it. The message lists the PGNs the log does carry.",
        truck_log("truck.log", _without_eec1),
    ),
    Case(
        "onboard-dbc-no-speed",
        9,
        "`--dbc` a DBC without the engine speed signal",
        (*DIAGNOSE_LOG, "--dbc", "other.dbc"),
        "other.dbc: EngSpeed: the DBC has no engine speed signal (J1939 SPN 190",
        "A DBC for on-board logs must define SPN 190 (an SPN attribute, or a signal named "
        "EngSpeed); without --dbc the shipped J1939 DBC is used.",
        all_of(
            truck_log("truck.log", _frames(t_on=3.0, t_off=4.5, t_end=6.0)),
            write_file("other.dbc", NO_SPEED_DBC),
        ),
    ),
    Case(
        "onboard-no-crank",
        9,
        "a log in which the engine never turns (no starter mode either)",
        DIAGNOSE_LOG,
        "truck.log: omega: no cranking found: the engine speed stays below 30 rpm",
        "Without the starter mode a crank is the speed rising above 30 rpm for 20 ms.",
        truck_log(
            "truck.log",
            _frames(t_on=3.0, t_off=4.5, t_end=6.0, crank_rpm=0.0, run_rpm=None, mode=False),
        ),
    ),
    Case(
        "onboard-starter-never-engaged",
        9,
        "a log whose starter mode never says engaged (the engine already runs)",
        DIAGNOSE_LOG,
        "truck.log: starter_mode: no cranking found: the starter mode (J1939 SPN 1675) never "
        "reports the starter engaged (codes 1 or 2; codes seen: 0, 4)",
        "The log holds no start: code 4 is 'starter inhibited, engine already running'.",
        truck_log("truck.log", _starter_inhibited),
    ),
    Case(
        "onboard-speed-never-rises",
        9,
        "a log whose starter is engaged but whose engine speed never rises",
        DIAGNOSE_LOG,
        "truck.log: omega: the starter is engaged from t = 3 s but the engine speed never "
        "exceeds 30 rpm",
        "A seized engine, a starter that does not turn it, or the speed of another engine.",
        truck_log(
            "truck.log", _frames(t_on=3.0, t_off=4.5, t_end=6.0, crank_rpm=0.0, run_rpm=None)
        ),
    ),
    Case(
        "onboard-cut-at-start",
        9,
        "a log that begins 0.1 s before the switch-on",
        DIAGNOSE_LOG,
        "truck.log: EEC1.EngSpeed: crank 1: cut off at the log's start",
        "The speed's zero reading before the switch-on needs 0.5 s of standstill in the log.",
        truck_log("truck.log", _frames(t_on=0.1, t_off=1.5, t_end=3.0)),
    ),
    Case(
        "onboard-cut-at-end",
        9,
        "a log that ends while the starter still cranks",
        DIAGNOSE_LOG,
        "truck.log: EEC1.EngSpeed: crank 1: cut off at the log's end",
        "The end of the crank (ignition or release) decides the fitted window; log longer.",
        truck_log("truck.log", _frames(t_on=3.0, t_off=9.0, t_end=4.0)),
    ),
    Case(
        "onboard-cranks-seconds-apart",
        9,
        "`--crank 2` of two cranks 5.8 s apart",
        (*DIAGNOSE_LOG, "--crank", "2"),
        "truck.log: EEC1.EngSpeed: crank 2: starts 5.8 s after crank 1 ended",
        "The model starts from a rested battery; its averaging current relaxes with τ1 = 25 s, "
        "so a crank needs 75 s of rest before it. The first crank can be diagnosed.",
        truck_log("truck.log", _two_cranks_close),
    ),
    Case(
        "onboard-several-cranks",
        9,
        "a log with two cranks and no `--crank`",
        DIAGNOSE_LOG,
        "truck.log: EEC1.EngSpeed: the log holds 2 cranks (switch-on at t = 2.98, 9.98 s); "
        "choose one with --crank N",
        "One diagnosis per crank: say which.",
        truck_log("truck.log", _two_cranks_close),
    ),
    Case(
        "onboard-clock-jumps",
        9,
        "a log whose clock jumps back by 3 s",
        DIAGNOSE_LOG,
        "truck.log: EEC1.EngSpeed: the log's clock jumps by -2.98 s at t = 5 s",
        "A logger restart or lost frames: times are no longer one time base. Cut the log there.",
        truck_log("truck.log", _clock_jump, ordered=False),
    ),
    Case(
        "onboard-mdf-no-speed",
        9,
        "an MDF 4 file without a speed channel (and no raw CAN frames)",
        diagnose(record="truck.mf4"),
        "truck.mf4: EngSpeed: no engine speed channel (names tried: EEC1.EngSpeed, EngSpeed",
        "An MDF 4 file needs the decoded speed channel or the raw bus logging (CAN_DataFrame) "
        "to decode with the DBC.",
        _mdf_without_speed("truck.mf4"),
    ),
    # 10 ------------------------------------------------------------------------------------
    Case(
        "record-fifo",
        10,
        "a named pipe (FIFO) called `rec.csv` given as a record (`--data`)",
        estimate_battery(),
        "--data rec.csv: is a named pipe (FIFO), not a record file",
        "Only regular files are read: a pipe would block the command forever, a device "
        "(/dev/zero) read without end.",
        fifo("rec.csv"),
        timeout=60.0,  # blocked on the pipe without the guard
    ),
    Case(
        "record-fifo-in-folder",
        10,
        "a folder given to `--data` that holds a FIFO named `*.csv`",
        estimate_battery(data="recs"),
        "--data recs/b.csv: is a named pipe (FIFO), not a record file",
        "Every record of a folder is checked before the run starts.",
        all_of(write_file("recs/a.csv", RECORD.read_bytes()), fifo("recs/b.csv")),
        timeout=60.0,  # blocked on the pipe without the guard
    ),
    Case(
        "record-device",
        10,
        "`crank diagnose --record` of a link to /dev/zero named `zero.csv`",
        diagnose(record="zero.csv"),
        "zero.csv: is a character device, not a record file",
        "A device has no end; give the record file.",
        all_of(symlink("zero.csv", "/dev/zero"), write_file("cal.json", CALIBRATION)),
    ),
    Case(
        "params-fifo",
        10,
        "a FIFO given as the parameter file (`--params`)",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "params.json: is a named pipe (FIFO), not a parameter file",
        "Parameter files are read whole, and only regular files are.",
        fifo("params.json"),
        timeout=60.0,  # blocked on the pipe without the guard
    ),
    Case(
        "orchestrator-stop-huge",
        10,
        "`python -m orchestrator run Model2.ssp --stop 1e12`",
        ("run", "{built}/Model2.ssp", "--stop", "1e12"),
        "--stop 1e+12 s at the step 0.001 s from 0 s is 1e+15 communication points",
        "The result of every step is kept in memory; a run that cannot fit (more than half "
        "of the free memory) is refused before its first step, as `crank simulate` does.",
        program="orchestrator",
    ),
    Case(
        "orchestrator-step-tiny",
        10,
        "`python -m orchestrator run Model2.ssp --stop 3 --step 1e-15`",
        ("run", "{built}/Model2.ssp", "--stop", "3", "--step", "1e-15"),
        "--stop 3 s at the step 1e-15 s from 0 s is 3e+15 communication points",
        "As above: enlarge the step or shorten the run.",
        program="orchestrator",
    ),
    Case(
        "workers-too-many",
        10,
        "`crank estimate battery --workers 1000`",
        estimate_battery("--workers", "1000"),
        "--workers 1000: at most ",
        "At most 4 worker processes per CPU: more only compete for the CPUs while each holds "
        "an interpreter and FMU instances (the same bound for `diagnose`, `campaign --jobs`).",
        BUNDLED,
    ),
    Case(
        "diagnose-samples-too-many",
        10,
        "`crank diagnose --samples 1000000`",
        diagnose("--samples", "1000000"),
        "--samples 1000000: at most 1000",
        "Each draw is a co-simulation per forecast temperature; 1000 give the probability of "
        "a start to about ±1.5 points.",
        BUNDLED_AND_CAL,
    ),
    Case(
        "campaign-starts-too-many",
        10,
        "`crank campaign --max-per-temperature 1000000`",
        cli("campaign", max_per_temperature="1000000", out="camp"),
        "--max-per-temperature 1000000: at most 1000 starts per series",
        "A series ends at its failed start; a battery hardly drained (--drain 0) would take "
        "about 900 starts to fail. Likewise at most 50 temperatures.",
    ),
    Case(
        "campaign-temperatures-too-many",
        10,
        "`crank campaign --temperatures=` with 60 temperatures",
        ("campaign", "--temperatures=" + ",".join(str(T) for T in range(-30, 30)), "--out", "c"),
        "--temperatures: 60 given, at most 50",
        "Each temperature is a series of cold starts (the thesis's campaign has 7); the message "
        "names the option typed, not the campaign's internal field.",
        absent=("c",),
    ),
    # 11 ------------------------------------------------------------------------------------
    Case(
        "fleet-same-record-twice",
        5,
        "`crank diagnose --records fleet` with the same record under two names",
        cli("diagnose", records="fleet", calibration="cal.json", out="out"),
        "--records fleet: b.csv is the same crank as a.csv (the same time, current, voltage "
        "and speed samples)",
        "It would be diagnosed twice and counted twice in its vehicle's trend (here a copy "
        "with CRLF line endings); refused before the first diagnosis, nothing written.",
        all_of(
            write_file("fleet/a.csv", with_vehicle(RECORD.read_text())),
            write_file("fleet/b.csv", with_vehicle(RECORD.read_text()).replace("\n", "\r\n")),
            CAL,
        ),
        absent=("out",),
    ),
    Case(
        "fleet-same-crank-two-vehicles",
        12,
        "`crank diagnose --records fleet` with one crank in two files of two vehicles",
        cli("diagnose", records="fleet", calibration="cal.json", out="out"),
        "--records fleet: b.csv is the same crank as a.csv (the same time, current, voltage "
        "and speed samples; vehicles T1 and T2)",
        "The files differ only in their metadata lines (`# vehicle:`, notes): one crank "
        "labelled twice. It would count in the trend of a vehicle that did not make it, and "
        "which label is right no row can tell, so the whole batch is refused before its first "
        "diagnosis (a row refused in the journal would never be redone once the labels are "
        "mended). A crank is its samples as loaded (SI), whatever the file's name, metadata, "
        "line endings or format.",
        all_of(
            write_file("fleet/a.csv", with_vehicle(RECORD.read_text(), "T1")),
            write_file(
                "fleet/b.csv",
                with_vehicle(RECORD.read_text(), "T2").replace("# series: -20C", "# series: x"),
            ),
            CAL,
        ),
        absent=("out",),
    ),
    Case(
        "fleet-out-is-records",
        11,
        "`crank diagnose --records fleet --out fleet`",
        ("diagnose", "--records", "fleet", "--calibration", "cal.json", "--out", "fleet"),
        "--out fleet: is the --records folder this run reads",
        "The batch's tables would land among the records (diagnoses.csv would be read as a "
        "record by the next run): refused before anything is written; the folder is unchanged.",
        all_of(write_file("fleet/a.csv", RECORD.read_bytes()), CAL),
    ),
    Case(
        "fleet-out-inside-records",
        11,
        "`crank diagnose --records 'fleet/*.csv' --out fleet/results`",
        ("diagnose", "--records", "fleet/*.csv", "--calibration", "cal.json", "--out", "fleet/r"),
        "--out fleet/r: lies inside the --records folder fleet, which this run reads",
        "The results inside the records' folder would be taken as records by the next run (a "
        "glob's folder is the part before its first wildcard); refused, nothing written.",
        all_of(write_file("fleet/a.csv", RECORD.read_bytes()), CAL),
        absent=("fleet/r",),
    ),
    Case(
        "fleet-records-inside-out",
        11,
        "`crank diagnose --records out/fleet --out out`",
        ("diagnose", "--records", "out/fleet", "--calibration", "cal.json", "--out", "out"),
        "--records out/fleet: lies inside the --out folder out, which this run writes",
        "The batch would write amid the fleet's data; give an output folder apart from it.",
        all_of(write_file("out/fleet/a.csv", RECORD.read_bytes()), CAL),
    ),
    Case(
        "orchestrator-out-is-input",
        11,
        "`python -m orchestrator run … --input in.csv --out in.csv --overwrite`",
        (*cli("run", M2, stop="0.01", input="in.csv", out="in.csv"), "--overwrite"),
        "--out in.csv: is the --input file this run reads",
        "--overwrite replaces earlier results, never a file the run reads (the same for "
        "--plot, and for the model file).",
        write_file("in.csv", "time\n0\n"),
        program="orchestrator",
    ),
    Case(
        "orchestrator-out-unwritable",
        5,
        "`python -m orchestrator run … --out /proc/self/r.csv` (a folder no file can be made in)",
        cli("run", M2, stop="0.01", out="/proc/self/r.csv"),
        "--out /proc/self/r.csv: cannot write to the folder /proc/self",
        "Checked before the run (a read-only mount, /proc, /sys, no permission); the run "
        "used to be computed and then fail naming its hidden temporary "
        "`/proc/self/.r.<hex>.partial.csv` (probe round 6).",
        program="orchestrator",
    ),
    Case(
        "orchestrator-plot-exists",
        11,
        "`python -m orchestrator run … --plot mine.png` where mine.png exists",
        ("run", "{built}/Model2.ssp", "--stop", "0.01", "--plot", "mine.png"),
        "--plot mine.png: exists; pass --overwrite to replace it",
        "An existing file is replaced only with --overwrite.",
        write_file("mine.png", b"\x89PNG mine"),
        program="orchestrator",
    ),
    Case(
        "simulate-out-holds-params",
        11,
        "`crank simulate --params run/parameters.json --out run` (an earlier run's folder)",
        (*SHORT, "--params", "run/parameters.json", "--out", "run"),
        "--out run/parameters.json: is the --params file this run reads",
        "The run would write its parameters.json over the file it reads; give another --out "
        "(the same for --compare and --ssp, and for `crank diagnose`'s inputs).",
        all_of(
            write_file("run/summary.json", json.dumps({"command": "crank simulate"})),
            write_file("run/parameters.json", json.dumps({"Battery": {"R_00": 0.007}})),
        ),
    ),
    Case(
        "estimate-out-holds-data",
        11,
        "`crank estimate battery --data est/rec.csv --out est`",
        estimate_battery(data="est/rec.csv"),
        "--out est: holds the --data file est/rec.csv this run reads",
        "A stage writes parameters.json, tables and signals/*.csv into --out; the records and "
        "start files it reads must lie elsewhere.",
        write_file("est/rec.csv", RECORD.read_bytes()),
    ),
    Case(
        "pipeline-out-inside-data",
        11,
        "`crank estimate pipeline --data camp --out camp/est`",
        cli("estimate", "pipeline", data="camp", out="camp/est"),
        "--out camp/est: lies inside the --data folder camp, which this run reads",
        "Its results (signals/*.csv) would be taken as records by the next run; it used to "
        "start fitting. The same for --data inside --out.",
        write_file("camp/crank_-20C_01.csv", RECORD.read_bytes()),
    ),
    Case(
        "campaign-truth-inside-out",
        11,
        "`crank campaign --truth camp/truth.json --out camp` (an earlier campaign's truth)",
        cli("campaign", "--temperatures=20", truth="camp/truth.json", out="camp"),
        "--truth camp/truth.json: lies inside the --out folder camp, which this run writes",
        "The campaign writes truth.json and the records into --out; the truth it reads must "
        "lie elsewhere (copy it out first).",
        write_file("camp/truth.json", json.dumps({"Battery": {"R_00": 0.007}})),
    ),
    # 12 ------------------------------------------------------------------------------------
    Case(
        "params-duplicate-key",
        12,
        "a parameter given twice in one section of a parameter file",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "params.json: key 'R_00' appears twice in one object (with 0.006 and 0.007)",
        "JSON keeps the last of two equal keys silently; every JSON input of the package "
        "(parameters, calibration, estimates.json) refuses them.",
        write_file("params.json", '{"Battery": {"R_00": 0.006, "K_E": 0.0072, "R_00": 0.007}}'),
    ),
    Case(
        "data-same-record-twice",
        12,
        "the same record under two names in `--data`",
        ("estimate", "battery", "--data", "a.csv", "b.csv", "--out", "est"),
        "--data b.csv: the same record as a.csv (identical content)",
        "A record fitted twice counts as two independent cranks and shrinks σ by 1/√2.",
        all_of(write_file("a.csv", RECORD.read_bytes()), write_file("b.csv", RECORD.read_bytes())),
    ),
    Case(
        "orchestrator-param-twice",
        12,
        "`python -m orchestrator run … --param Battery.R_00=0.006 --param Battery.R_00=0.007`",
        (*cli("run", M2, stop="0.01", param="Battery.R_00=0.006"), "--param", "Battery.R_00=0.007"),
        "--param Battery.R_00: given twice (0.006 and 0.007)",
        "The last value used to win silently.",
        program="orchestrator",
    ),
    Case(
        "option-given-twice",
        12,
        "`crank estimate battery --data a.csv --data b.csv` (an option that takes values, twice)",
        ("estimate", "battery", "--data", "a.csv", "--data", "b.csv", "--out", "est"),
        "--data given twice (a.csv, then b.csv): the second would replace the first; give all "
        "its values after one --data",
        "argparse keeps the last value of a repeated option silently: a.csv was left out and "
        "b.csv fitted alone, exit 0 (probe round 6). Every option of `crank` and `python -m "
        "orchestrator` that takes values is refused twice; those meant to repeat (`--param`, "
        "`--calibration TYPE=PATH`) are not concerned.",
        all_of(write_file("a.csv", RECORD.read_bytes()), write_file("b.csv", RECORD.read_bytes())),
        absent=("est",),
    ),
    Case(
        "orchestrator-stop-twice",
        12,
        "`python -m orchestrator run Model2.ssp --stop 1 --stop=2`",
        (*cli("run", M2, stop="1"), "--stop=2"),
        "--stop given twice (1, then 2)",
        "As for `crank`: the run went to 2 s.",
        program="orchestrator",
    ),
    Case(
        "orchestrator-record-twice",
        12,
        "`python -m orchestrator run … --record Engine2.omega Engine2.omega`",
        (*cli("run", M2, stop="0.01", out="r.csv"), "--record", "Engine2.omega", "Engine2.omega"),
        "--record Engine2.omega: given twice",
        "The result's CSV held two columns of one name (probe round 6).",
        program="orchestrator",
        absent=("r.csv",),
    ),
    Case(
        "data-same-samples-other-file",
        12,
        "the same record once with Windows line endings in `--data`",
        ("estimate", "battery", "--data", "a.csv", "b.csv", "--out", "est"),
        "--data b.csv: the same samples as a.csv (another file of the same record)",
        "The files differ byte for byte (CRLF, separators, CSV against .mat), the samples do "
        "not: fitted twice it would count as two cranks.",
        all_of(
            write_file("a.csv", RECORD.read_bytes()),
            write_file("b.csv", RECORD.read_text(encoding="utf-8").replace("\n", "\r\n")),
        ),
    ),
    Case(
        "data-same-samples-other-metadata",
        12,
        "the same record in `--data` twice, once with another vehicle and series",
        ("estimate", "battery", "--data", "a.csv", "b.csv", "--out", "est"),
        "--data b.csv: the same samples as a.csv (another file of the same record)",
        "Metadata lines are labels, not measurements: the same samples under other labels "
        "are still one crank.",
        all_of(
            write_file("a.csv", RECORD.read_bytes()),
            write_file(
                "b.csv",
                with_vehicle(RECORD.read_text(), "T2").replace("# series: -20C", "# series: x"),
            ),
        ),
    ),
    Case(
        "orchestrator-step-longer-than-run",
        3,
        "`python -m orchestrator run Model2.ssp --stop 0.05 --step 1`",
        ("run", M2, "--stop", "0.05", "--step", "1"),
        "--step 1 s is longer than the run (0 … 0.05 s)",
        "Was one step of 0.05 s and exit 0: a result of two points, at a step the cranking "
        "system cannot follow. The step asked for cannot be taken in the run asked for.",
        program="orchestrator",
    ),
    Case(
        "orchestrator-input-fifo",
        13,
        "`python -m orchestrator run Model2.ssp --input in.csv`, in.csv a named pipe",
        ("run", M2, "--stop", "0.01", "--input", "in.csv"),
        "--input in.csv: is not a regular file (a named pipe or a device)",
        "Was refused as 'no such file' although it exists; reading it would block.",
        fifo("in.csv"),
        program="orchestrator",
        timeout=60.0,
    ),
    Case(
        "onboard-log-fifo",
        13,
        "`crank diagnose --record truck.log`, truck.log a named pipe",
        DIAGNOSE_LOG,
        "truck.log: is not a regular file (a named pipe or a device)",
        "Was 'no such file' although it exists.",
        all_of(fifo("truck.log"), CAL),
        timeout=60.0,
    ),
    Case(
        "dbc-fifo",
        13,
        "`crank diagnose --record rec.csv --dbc x.dbc`, x.dbc a named pipe",
        diagnose("--dbc", "x.dbc"),
        "x.dbc: is not a regular file (a named pipe or a device)",
        "Was a run that never ended (cantools waited on the pipe; a fleet's batch too). A "
        "--dbc given is now read first, also where no record is an on-board log.",
        all_of(write_file("rec.csv", RECORD.read_bytes()), fifo("x.dbc"), CAL),
        timeout=60.0,
        absent=("diag",),
    ),
    Case(
        "fleet-dbc-unreadable",
        9,
        "`crank diagnose --records fleet --dbc x.dbc`, CSV records and a DBC that is not one",
        cli("diagnose", records="fleet", calibration="cal.json", dbc="x.dbc", out="out"),
        "x.dbc: not a readable DBC file",
        "Was ignored (a DBC decodes on-board logs only) while every record was diagnosed; a "
        "broken file given on the command line is refused before the work.",
        all_of(
            write_file("fleet/a.csv", with_vehicle(RECORD.read_text())),
            write_file("x.dbc", "no DBC\n"),
            CAL,
        ),
        absent=("out",),
    ),
    Case(
        "onboard-mdf-truncated",
        9,
        "`crank diagnose --record truck.mf4`, an MDF 4 log cut to 40 % of its bytes",
        diagnose(record="truck.mf4"),
        "truck.mf4: not a readable MDF 4 file (ValueError: seek out of range)",
        "The one line came with asammdf's 'Exception ignored in MDF4.__del__ … Traceback' "
        "(its half-made object failing as it was freed); that report is now swallowed.",
        _mdf_cut("truck.mf4"),
    ),
    Case(
        "fleet-scheduler-unreachable",
        5,
        "`crank diagnose --records fleet --scheduler tcp://127.0.0.1:9 --out out`",
        cli(
            "diagnose",
            records="fleet",
            calibration="cal.json",
            scheduler="tcp://127.0.0.1:9",
            out="out",
        ),
        "--scheduler tcp://127.0.0.1:9: cannot connect",
        "The refusal left an empty out/ with batch.json: the folder is now made once the "
        "scheduler is connected.",
        all_of(write_file("fleet/a.csv", with_vehicle(RECORD.read_text())), CAL),
        absent=("out",),
    ),
    Case(
        "fleet-journal-damaged",
        5,
        "`crank diagnose --records fleet --out out` resuming a batch whose journal has a "
        "garbled line",
        cli("diagnose", records="fleet", calibration="cal.json", out="out"),
        "out/diagnoses.jsonl: line 1 is no row of a batch",
        "Was JSON's own 'Expecting property name enclosed in double quotes: line 1 column 2', "
        "no file named. A half-written last line (a kill mid-write) is still cut off quietly.",
        _damaged_journal,
    ),
    # 13 ------------------------------------------------------------------------------------
    Case(
        "params-nested-deeply",
        13,
        "a parameter file of 100 000 nested brackets",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "params.json: nested too deeply to be a parameter file",
        "Was an internal error (Python's RecursionError).",
        write_file("params.json", "[" * 100_000),
    ),
    Case(
        "params-is-estimates",
        13,
        "a stage's estimates.json given where a parameter file is expected",
        (*SHORT, "--params", "est/estimates.json", "--out", "run"),
        "est/estimates.json: is a stage's estimates.json, not a parameter file; give the "
        "parameters.json beside it",
        "Was \"unknown FMU 'stage'\".",
        write_file("est/estimates.json", json.dumps({"stage": "battery", "weighted": {}})),
    ),
    Case(
        "params-utf16",
        13,
        "a parameter file saved as UTF-16",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "params.json: not UTF-8 text (byte 0xff at offset 0)",
        "Parameter files are UTF-8 JSON.",
        write_file("params.json", '{"Battery": {}}'.encode("utf-16")),
    ),
    Case(
        "record-nul-bytes",
        13,
        "a record file of NUL bytes",
        estimate_battery(),
        "rec.csv: binary data (NUL bytes), not a CSV text file",
        "The file's content is not echoed into the message.",
        write_file("rec.csv", bytes(4096)),
    ),
    Case(
        "step-exceeds-duration",
        13,
        "`crank simulate --step` longer than `--duration`",
        (*SIM, "--duration", "0.01", "--step", "0.05", "--out", "run"),
        "error: --step 0.05 s exceeds --duration 0.01 s",
        "Range errors carry the error: prefix and exit status 2 (they were exit 1 without it).",
    ),
    Case(
        "params-other-model-only",
        13,
        "`crank simulate --model 2 --params` with a file of Model 1's FMUs only",
        (*SHORT, "--params", "params.json", "--out", "run"),
        "params.json: none of its FMUs (StarterMotor1) is in Model 2 (Battery, StarterMotor2, "
        "Engine2); is it a Model 1 file (--model 1)?",
        "A file may cover both models (the FMUs of the other are ignored, with a note), but "
        "one of which nothing applies would leave the run at its defaults. Probe round 6: "
        "exit 0 on the defaults.",
        params({"StarterMotor1": {"L_em": 5e-5}}),
        absent=("run",),
    ),
    Case(
        "truth-other-model-only",
        13,
        "`crank campaign --truth` with a file of Model 1's FMUs only (Model 2 campaign)",
        ("campaign", "--temperatures=-20", "--truth", "params.json", "--out", "camp"),
        "--truth params.json: none of its FMUs (Engine1) is in Model 2",
        "As for `--params`: a campaign of the defaults labelled with the user's truth.",
        params({"Engine1": {"J_e": 4.0}}),
        absent=("camp",),
    ),
    # 14 ------------------------------------------------------------------------------------
    Case(
        "record-meta-kelvin-in-celsius-field",
        14,
        "`crank estimate battery` a record whose metadata says `# T_amb [°C]: 253.15`",
        estimate_battery(),
        "rec.csv: metadata T_amb = 526.3 K (253.15 °C) is outside the 200 … 400 K the model "
        "simulates; it looks like a kelvin value given as °C",
        "A metadata value no FMU can take is refused when the record is read, as SOC_0 "
        "outside 0 … 1 is (probe round 6: a warning, then the battery FMU's error naming "
        "neither the record nor its metadata line).",
        edited_record("rec.csv", "# T_amb [K]: 253.14999999999998", "# T_amb [°C]: 253.15"),
        absent=("est",),
    ),
    Case(
        "record-current-a-as-ma",
        14,
        "`crank diagnose` a record whose current in A is labelled mA",
        diagnose(),
        "rec.csv: column 'I [mA]': peak current 1416.5 mA (1.4165 A) is orders of magnitude off "
        "a cranking's 100–5000 A; the values look like A",
        "A cranking has a known scale (hundreds of A, a crank of seconds, 50–400 rpm); a "
        "record orders of magnitude off it is refused before any fit, naming the likely unit.",
        all_of(
            edited_record("rec.csv", "time [s],I [A]", "time [s],I [mA]"),
            write_file("cal.json", CALIBRATION),
        ),
    ),
    Case(
        "record-time-ms-as-s",
        14,
        "`crank estimate battery` a record whose time in ms is labelled s (no fs metadata)",
        estimate_battery(),
        "rec.csv: column 'time [s]': the cranking current flows for 1210 s",
        "The fit would simulate a 1210 s crank; the message says the values look like ms.",
        write_file("rec.csv", _scaled_column(0, 1e3)),
    ),
    Case(
        "record-speed-rad-as-rpm",
        14,
        "`crank diagnose` a record whose speed in rad/s is labelled rpm",
        diagnose(),
        "rec.csv: column 'speed [rpm]': median speed 18.3",
        "Was a warning, then a confident diagnosis (R 4.5 × new, will not start) of a new "
        "battery; now refused before the fit.",
        all_of(
            write_file("rec.csv", _scaled_column(3, 3.141592653589793 / 30.0)),
            write_file("cal.json", CALIBRATION),
        ),
    ),
    Case(
        "diagnose-mid-crank",
        14,
        "`crank diagnose` a record that starts mid-crank (no standstill before it)",
        diagnose(),
        "omega: the engine already turns at 153 rpm at the switch-on found at t = 0.500 s: the "
        "record starts mid-crank",
        "The fit starts the engine at rest; a record cut after the starter engaged gave "
        "'SOC 56 % ± 300 points'. Give the record from before the crank.",
        all_of(write_file("rec.csv", _from_time(0.5)), write_file("cal.json", CALIBRATION)),
    ),
    Case(
        "record-voltage-mv-as-v",
        14,
        "`crank estimate battery` a record whose voltage in mV is labelled V",
        estimate_battery(),
        "rec.csv: column 'U_b [V]': resting voltage 25625 V (95th percentile of all 2196 "
        "samples) is orders of magnitude off the nominal 24 V of metadata U_nom; the values "
        "look like mV",
        "Was a warning, then a fit of U_b to -1465 %. Also a voltage that is not positive "
        "(swapped leads) is refused.",
        write_file("rec.csv", _scaled_column(2, 1e3)),
    ),
    Case(
        "record-current-reversed",
        14,
        "`crank estimate battery` a record whose current sensor was clamped the wrong way round",
        estimate_battery(),
        "rec.csv: column 'I [A]': current is negative in 100% of the 1211 cranking samples",
        'A cranking discharges the battery throughout; was a warning and then "no cranking '
        'found". Above half of the cranking samples negative a warning, above 90 % an error.',
        write_file("rec.csv", _scaled_column(1, -1.0)),
    ),
    Case(
        "record-speed-scaled",
        14,
        "`crank estimate battery` a record whose speed column is 1000 times too large",
        estimate_battery(),
        "rec.csv: column 'speed [rpm]': median speed 175500 rpm over the 1211 cranking samples "
        "252…1462 (t = 0.252 … 1.462 s) is orders of magnitude off a cranking's 50–400 rpm",
        "Neither rpm nor rad/s: a scaled column is refused, also by the battery stage that "
        "does not fit the speed (the record is broken).",
        write_file("rec.csv", _scaled_column(3, 1e3)),
    ),
    # 15 ------------------------------------------------------------------------------------
    Case(
        "fmi3-model-exchange-only",
        15,
        "`python -m orchestrator run Feedthrough.fmu`, an FMI 3.0 FMU with Model Exchange only",
        ("run", "Feedthrough.fmu", "--stop", "1"),
        "'Feedthrough' is an FMI 3.0 FMU without Co-Simulation (ModelExchange only); this "
        "master runs Co-Simulation FMUs (FMI 2.0 or 3.0)",
        "The master steps FMUs that bring their own solver (Co-Simulation); a Model Exchange "
        "FMU needs an integrator in the importer (fmpy.simulate_fmu has one).",
        reference_fmu(3, "Feedthrough", _without_co_simulation),
        program="orchestrator",
    ),
    Case(
        "fmi3-invalid-model-description",
        15,
        "`python -m orchestrator run Feedthrough.fmu` whose FMI 3.0 modelDescription.xml names "
        "two variables Int8_input",
        ("run", "Feedthrough.fmu", "--stop", "1"),
        'modelDescription.xml breaks an FMI 3.0 rule: The variable name "Int8_input" (line '
        "55) is not unique; --no-validate (MasterOptions.validate=False) runs it anyway",
        "fmpy validates FMI 3.0 model descriptions against the FMI 3.0 schema and rules as it "
        "does FMI 2.0 ones; the first rule broken is named.",
        reference_fmu(
            3, "Feedthrough", lambda text: text.replace('name="Int8_output"', 'name="Int8_input"')
        ),
        program="orchestrator",
    ),
    Case(
        "fmi3-whole-array-parameter",
        15,
        "`python -m orchestrator run StateSpace.fmu --param u=5` (FMI 3.0, u is an array)",
        ("run", "StateSpace.fmu", "--stop", "1", "--param", "u=5"),
        "StateSpace.u is an array variable (FMI 3.0 Dimension): the master couples, records "
        "and sets its elements (u[1], ...)",
        "An FMI 3.0 array appears as its elements u[1], u[2], ... (A[1,2] for a matrix); "
        "the array's own name is no single value.",
        reference_fmu(3, "StateSpace"),
        program="orchestrator",
    ),
    Case(
        "fmi3-structural-parameter",
        15,
        "`python -m orchestrator run StateSpace.fmu --param n=5` (a structural parameter)",
        ("run", "StateSpace.fmu", "--stop", "1", "--param", "n=5"),
        "StateSpace.n (causality structuralParameter, variability tunable) cannot be set "
        "before initialization",
        "Structural parameters (array sizes) change only in Configuration Mode, which the "
        "master does not use: the sizes stay those of the model description.",
        reference_fmu(3, "StateSpace"),
        program="orchestrator",
    ),
    Case(
        "fmi3-int8-parameter",
        15,
        "`python -m orchestrator run Feedthrough.fmu --param Int8_input=128` (FMI 3.0 Int8)",
        ("run", "Feedthrough.fmu", "--stop", "1", "--param", "Int8_input=128"),
        "Feedthrough.Int8_input is Int8: 128 does not fit an fmi3Int8 (8 bits: -128 ... 127)",
        "Each FMI 3.0 integer type is checked against its own range (ctypes would have passed "
        "-128 silently); the same for start values in an SSP and values from --input.",
        reference_fmu(3, "Feedthrough"),
        program="orchestrator",
    ),
    Case(
        "fmi3-uint64-parameter",
        15,
        "`python -m orchestrator run Feedthrough.fmu --param UInt64_input=18446744073709551616`",
        ("run", "Feedthrough.fmu", "--stop", "1", "--param", "UInt64_input=18446744073709551616"),
        "Feedthrough.UInt64_input is UInt64: 18446744073709551616 does not fit an fmi3UInt64 "
        "(64 bits: 0 ... 18446744073709551615)",
        "2**64 is one more than a UInt64 holds (it would have become 0).",
        reference_fmu(3, "Feedthrough"),
        program="orchestrator",
    ),
    Case(
        "fmi3-uint8-input",
        15,
        "`python -m orchestrator run Feedthrough.fmu --input in.csv`, a UInt8 column with 256",
        ("run", "Feedthrough.fmu", "--stop", "1", "--input", "in.csv"),
        "in.csv: column 'UInt8_input': at t = 0.5 s 256.0 does not fit an fmi3UInt8 (8 bits: "
        "0 ... 255)",
        "An input table is checked against each input's type before the first step.",
        all_of(
            reference_fmu(3, "Feedthrough"),
            write_file("in.csv", "time,UInt8_input\n0,255\n0.5,256\n"),
        ),
        program="orchestrator",
    ),
    Case(
        "fmi3-int64-input-beyond-float64",
        15,
        "`python -m orchestrator run Feedthrough.fmu --input Feedthrough_in.csv`, the "
        "Reference-FMUs' own input file (Int64 and UInt64 extremes)",
        ("run", "Feedthrough.fmu", "--stop", "2", "--input", "Feedthrough_in.csv"),
        "Feedthrough_in.csv: column 'Int64_input': at t = 0 s -9.223372036854776e+18 is beyond "
        "2**53, the integers an input table (float64) holds exactly",
        "An input table holds float64 values; an Int64 or UInt64 beyond 2**53 would reach the "
        "FMU rounded. Such a value goes exactly as --param or an SSP binding.",
        all_of(reference_fmu(3, "Feedthrough"), reference_file("results/Feedthrough_in.csv")),
        program="orchestrator",
    ),
    Case(
        "fmi3-int32-into-int8",
        15,
        "`python -m orchestrator run mixed.ssp`: an FMI 2 Integer output (300) drives an FMI 3 "
        "Int8 input",
        ("run", "mixed.ssp", "--stop", "1"),
        "FT3.Int8_input is Int8 at t = 0 s: 300 does not fit an fmi3Int8 (8 bits: -128 ... 127)",
        "Integer connections join any two integer types (as SSP joins Integers); a value the "
        "input's type cannot hold stops the run at the time it occurs.",
        int32_into_int8,
        program="orchestrator",
    ),
    # 16 ------------------------------------------------------------------------------------
    Case(
        "diagnose-temperature-contradicts-record",
        16,
        "`crank diagnose --temperature 30` on a record taken at −10 °C",
        diagnose("--temperature", "30"),
        "--temperature +30 °C: the record rec.csv was taken at -10.0 °C (metadata 'T_amb [K]'), "
        "40 K apart (at most 10 K)",
        'Was a diagnosis "SOC −50 % … will not start, 0 rpm" from a fit at the wrong '
        "temperature. The option may correct the record's reading by a few kelvin; more "
        "contradicts it (the record's T_amb metadata, else its T_amb channel).",
        all_of(write_file("rec.csv", RECORD_M10.read_bytes()), CAL),
    ),
    Case(
        "diagnose-fit-implausible",
        16,
        "the same on a record that does not state its temperature",
        diagnose("--temperature", "30"),
        "rec.csv: rpm: the model fits the measured rpm only to 45 % (at least 50 % needed) at "
        "+30 °C",
        "Nothing to check the option against before the fit: after the least squares a fit "
        "below 50 % (the fleet's fit 96–98 %) means the record does not match the calibration "
        "at that operating point, and no diagnosis is given.",
        all_of(
            write_file("rec.csv", RECORD_M10.read_bytes()),
            edited_record_into("rec.csv", "# T_amb [K]: 263.15\n", ""),
            CAL,
        ),
    ),
    # 17 ------------------------------------------------------------------------------------
    Case(
        "disk-full-simulate",
        17,
        "the disk fills up while `crank simulate` writes its results",
        (*SIM, "--duration", "10", "--out", "run"),
        "run/result.csv: File too large",
        'The message names the file that did not fit (ENOSPC: "No space left on device"); '
        "an output folder the run made is removed, and an earlier result stays as it was.",
        fsize=800_000,
        absent=("run",),
    ),
    Case(
        "disk-full-campaign",
        17,
        "the disk fills up while `crank campaign` writes a record",
        cli("campaign", "--temperatures=20", max_per_temperature="2", jobs="1", out="camp"),
        "camp/crank_+20C_01.csv: File too large",
        "Half-written records are removed, and the campaign folder the run made with them; in "
        "an earlier campaign's folder the complete records stay and the same command resumes.",
        fsize=50_000,
        absent=("camp",),
    ),
    Case(
        "disk-full-estimate",
        17,
        "the disk fills up while `crank estimate battery` extracts its FMU",
        estimate_battery("--workers", "1", "--starts", "1"),
        "Battery.fmu cannot be extracted there: File too large",
        "A full disk ends the stage, with the folder it could not write: it used to be a "
        "penalised trial point, then the record's fit FAILED and exit 0; a checkpoint that "
        "does not fit is named the same way (…/checkpoints/rec.evals).",
        BUNDLED,
        fsize=20_000,
        absent=("est",),
    ),
    Case(
        "disk-full-fleet",
        17,
        "the disk fills up while `crank diagnose --records` extracts its FMUs",
        cli(
            "diagnose", records="fleet", calibration="cal.json", samples="0", workers="1", out="out"
        ),
        "File too large",
        "A full disk ends the batch (it used to be one more failed record, exit 0: every later "
        "record would fail the same way); the folder the run made is removed.",
        all_of(write_file("fleet/a.csv", with_vehicle(RECORD.read_text())), CAL),
        fsize=64_000,
        absent=("out",),
    ),
    Case(
        "disk-full-orchestrator",
        17,
        "the disk fills up while `python -m orchestrator run … --out r.csv` writes",
        cli("run", M2, stop="8", out="r.csv"),
        "r.csv: File too large",
        'Was "[Errno 27] File too large" without the file; nothing is left of r.csv.',
        fsize=800_000,
        absent=("r.csv",),
        program="orchestrator",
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
        "after Ctrl-C, 143 after SIGTERM, 129 after SIGHUP). Nothing of yours is overwritten "
        "and no temporary folder is left behind. The cases below are the ones the test suite "
        "runs (`tests/test_errors.py`); the message column shows the part of the line that "
        "names the cause.",
        "",
        "A stop signal ends a command at any moment with one line (`crank <command>: "
        "interrupted`, or `crank: interrupted` while it is still starting up; `python -m "
        "orchestrator: interrupted` likewise) and 128 + the "
        "signal: also while it imports, just before its workers start and after its last "
        "result (then the files written after that are not). A signal the command was "
        "started with ignored stays ignored for the whole run: `nohup crank …` keeps running "
        "when the terminal closes, and a background job of a script (`crank … &`, SIGINT "
        "ignored by the shell) is not ended by a Ctrl-C meant for the script; end those with "
        "SIGTERM (`kill`).",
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
