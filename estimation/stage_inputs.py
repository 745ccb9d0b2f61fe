"""What an estimation stage starts from: its options, its records checked and split, and each
record's residuals.

* the free parameters of each stage (thesis Tables 4.2 and 4.4) and the options of a run
  (``StageOptions``), the start values (``start_set``: physical defaults, the thesis preset
  or a parameter file);
* the records (``collect_files``, ``prepare``): every record loaded, checked, windowed and
  freed of its sensors' zero readings before any fitting, with a one-line ``StageError``
  naming file, field and value; split deterministically into estimation and verification
  records (``split``);
* one record's model (``base_parameters``, ``make_residuals``): the battery stage drives
  Battery.fmu with the measured current (§4.2), the cranking stage runs the Model 1/2
  co-simulation with the battery fixed at the battery stage's result (§4.3).
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from cranking.simulate import switch_on_time
from cranking.systems import full_parameters, system
from cranking.systems import operating_point as system_operating_point
from fmus.parameters import ParameterSet, load, thesis_preset
from fmus.parameters.files import InputFileError, regular_file
from fmus.physics.units import T_ZERO_CELSIUS

from . import DataError, find_cranking_window, load_record
from .checks import require_signals
from .multistart import MultiStart
from .record import CrankingRecord
from .residuals import BatteryResiduals, CrankingResiduals, battery_key, cosim_key
from .residuals import warm_up as make_instances
from .sensors import SensorAccuracy, remaining_accuracy, remove_zero_offsets
from .sensors import sensor_accuracy as accuracy_of
from .space import ParameterSpace

BATTERY_FREE = ("Battery.K_E", "Battery.A_0", "Battery.tau_1", "Battery.R_10", "Battery.R_00")
"""Thesis Table 4.2."""


CRANKING_FREE = {
    2: (
        "StarterMotor2.kappa_em",
        "StarterMotor2.R_em",
        "StarterMotor2.T_fric_em",
        "Engine2.J",
        "Engine2.C_r",
        "Engine2.K_1",
        "Engine2.K_2",
        *(f"Engine2.C_{i}" for i in range(1, 6)),
    ),
    1: (
        "StarterMotor1.kappa_em",
        "StarterMotor1.R_em",
        "StarterMotor1.L_em",
        "Engine1.J_e",
        "Engine1.C_r",
        "Engine1.K_1",
        "Engine1.K_2",
        *(f"Engine1.C_{i}" for i in range(1, 8)),
    ),
}
"""Thesis Table 4.4: 12 parameters of Model 2, 14 of Model 1."""


OPERATING_POINT = ("Battery.T_amb", "Battery.SOC_0")


class StageError(ValueError):
    """Bad input to a stage, found before any work; the message names file, field and value."""


@dataclass
class RecordInput:
    """One record with what a stage needs from it, checked up front."""

    file: Path
    record: CrankingRecord
    t_switch: float
    """Half-way up the current's first rise: Model 2's instant inrush starts here."""
    t_end: float
    temperature_C: float
    SOC_0: float
    role: str = "estimation"
    t_onset: float | None = None
    """Where the rise begins (the window's start): Model 1's current rises with L_em/R
    (≈ 4 ms), so its t = 0 is the onset, not the half-way point."""
    accuracy: SensorAccuracy | None = None
    """The sensors' constant offsets left after the zero readings (1σ, SI): in every σ."""
    zero_offsets: dict[str, Any] = field(default_factory=dict)
    """The standstill readings subtracted from current and speed (``remove_zero_offsets``)."""

    @property
    def stem(self) -> str:
        return self.file.stem


SCREEN_RATE = 250.0
"""[Hz] Battery fits that only compare or rank are made on every n-th sample of the records,
n = rate // SCREEN_RATE (``screen_factor``): a battery simulation costs about the samples it
steps through (1 kHz → 250 Hz: 0.080 → 0.024 CPU-s on ``crank_-20C_01``, U_b within 75 µV of
the 1 kHz run on the kept samples).  Two users: the structure selection compares its
candidates there (``estimation.structure``; the richer candidates, fitted only to be
compared, were 45 % of the README job's CPU: benchmarks/README.md, issue 21), all on the same
kept samples, so their AIC and held-out Fits compare like for like, and the simplest is also
fitted at the records' rate (its result if it stays chosen), a richer winner fitted again
there from its screen optimum; and each battery fit's multi-start phase descends its short
fits there (``short_residuals``) and ranks them by their cost on every sample."""


def screen_factor(inputs: Sequence[RecordInput]) -> int:
    """Every how many samples the screened fits keep (1: all, below 2 × SCREEN_RATE)."""
    rate = min(i.record.sample_rate for i in inputs)
    return max(1, int(rate * (1 + 1e-6) // SCREEN_RATE))


SHORT_NFEV = {"battery": 8, "cranking": MultiStart.short_nfev}
"""Evaluations of each multi-start short fit, per stage.  The battery stage's are 8: with 4,
the short fits of a PyBaMM record at −10 °C ranked the start that lay in the global basin
fourth of eight (cost 15.06 after 4 evaluations, 1.54 once refined), the two refined ended
in one basin at 6.89, "reached by 2" stopped the search, and the fit ended 11.0 Fit points
below the best of 50 starts; with 8, every one of three such records ended within 0.002
points of the best of 50 (benchmarks/README.md, issue 21, 25 Dec).  They descend on the
screened samples (``SCREEN_RATE``), so at 1 kHz eight cost less than four did on every
sample.  The cranking stage keeps 4: its co-simulation costs the same at any record rate."""


@dataclass
class StageOptions:
    stage: str
    model: int | None = None
    free: tuple[str, ...] = BATTERY_FREE
    start: ParameterSet = field(default_factory=dict)
    start_label: str = "physical defaults"
    battery: ParameterSet | None = None
    outputs: tuple[str, ...] = ()
    """Fitted outputs; () means the stage's own: U_b (battery) or rpm (cranking)."""
    verify_share: float = 1.0 / 3.0
    max_nfev: int = 30
    starts: int = MultiStart.starts
    """Most starts of each fit's multi-start phase (1: local fit only; ``MultiStart``)."""
    budget_s: float | None = None
    """Wall-time budget of each fit's multi-start phase [s] (None: ``starts`` only)."""
    seed: int = 0
    fd_step: float = 1e-4
    ftol: float = 1e-8
    """least_squares' relative cost tolerance (the joint fit uses ``joint_fit.JOINT_FTOL``)."""
    joint: bool = False
    fix_undetermined: bool = False
    profile_check: bool = True
    """Hold each parameter the final fit's verdict calls determined at ±max(10 %, 2σ) and
    refit the others (``estimation.profile_check``): where the data do not exclude that value
    it is undetermined.  Runs on the joint fit, or on the one estimation record's fit."""
    margins: tuple[float, float] = (0.1, 0.3)
    step: float = 1e-3
    sensor_accuracy: dict[str, float] | None = None
    """--sensor-accuracy: 1σ offsets (SI) overriding the records' declared ones."""
    short_nfev: int | None = None
    """Evaluations of each multi-start short fit (None: the stage's ``SHORT_NFEV``)."""
    extra_starts: tuple[dict[str, float], ...] = ()
    """Further local starts of each record's fit ({"FMU.name": value} over the start set);
    the lowest-cost fit is the record's (``estimation.structure``: the kinetic term's I_k0
    has a nearly linear and a curved basin)."""

    def __post_init__(self) -> None:
        if not self.outputs:
            self.outputs = ("U_b",) if self.stage == "battery" else ("rpm",)
        if self.short_nfev is None:
            self.short_nfev = SHORT_NFEV.get(self.stage, MultiStart.short_nfev)

    def settings(self) -> dict[str, Any]:
        keys = (
            "verify_share",
            "max_nfev",
            "starts",
            "short_nfev",
            "budget_s",
            "seed",
            "fd_step",
            "joint",
            "fix_undetermined",
            "profile_check",
            "margins",
            "step",
            "start_label",
            "sensor_accuracy",
        )
        return {k: getattr(self, k) for k in keys}


def start_set(label: str | None) -> tuple[ParameterSet, str]:
    """--start: None (physical defaults), 'thesis' (Tables 4.2/4.4), or a parameter file."""
    if label is None:
        return {}, "physical defaults"
    if label == "thesis":
        return thesis_preset(), "thesis preset (Tables 4.2/4.4)"
    return load(label), label


def collect_files(paths: Sequence[Path]) -> list[Path]:
    """Record files named directly or found in folders (*.csv except manifests, *.mat)."""
    files: list[Path] = []
    for p in paths:
        if p.is_dir():
            found = sorted(
                f
                for f in p.iterdir()
                if f.suffix.lower() in (".csv", ".mat") and not f.name.startswith("manifest")
            )
            if not found:
                raise StageError(f"--data {p}: folder holds no records (*.csv, *.mat)")
            files.extend(found)
        elif p.exists():
            files.append(p)
        else:
            raise StageError(f"--data {p}: no such file or folder")
    seen: dict[str, Path] = {}
    for f in files:  # a FIFO or device named *.csv would block (or never end) the run key
        try:
            regular_file(f, "record file")
        except InputFileError as e:
            raise StageError(f"--data {e}") from None
        # The same record twice (a copy under another name) would be fitted twice and
        # shrink the weighted σ by 1/√2 as if it were a second, independent crank.
        digest = hashlib.sha256(f.read_bytes()).hexdigest()
        if digest in seen:
            raise StageError(
                f"--data {f}: the same record as {seen[digest]} (identical content); "
                "give each record once"
            )
        seen[digest] = f
    return files


def prepare(
    files: Sequence[Path],
    stage: str,
    verify_share: float,
    sensor_accuracy: dict[str, float] | None = None,
    outputs: Sequence[str] = (),
) -> list[RecordInput]:
    """Load, check and window every record; remove the zero readings of current and speed and
    take the sensors' remaining offset uncertainty (``estimation.sensors``); split them.
    StageError before any fitting.  The battery stage needs current and voltage (the current
    drives Battery.fmu); the cranking stage needs speed and whatever else ``outputs`` fits."""
    if stage == "battery":
        needed = ("I", "U_b")
    else:
        needed = ("omega", *(k for k in ("I", "U_b") if k in outputs))
    inputs = []
    samples: dict[str, Path] = {}
    for f in files:
        try:
            record = load_record(f)
            if not record.meta.source:
                record.meta.source = str(f)
            # The same samples in another file (line endings, separators, CSV and .mat):
            # the byte comparison of ``record_files`` cannot see it.
            digest = record.samples_digest()
            if digest in samples:
                raise DataError(
                    f"--data {f}: the same samples as {samples[digest]} (another file of the "
                    "same record); give each record once"
                )
            samples[digest] = f
            require_signals(record, needed, f"the {stage} stage", file=str(f))
            window = find_cranking_window(record)
            declared = accuracy_of(record, sensor_accuracy)
        except DataError as e:
            raise StageError(str(e)) from None
        meta = record.meta
        for name, value in (("T_amb", meta.T_amb), ("SOC_0", meta.SOC_0)):
            if value is None:
                raise StageError(
                    f"{f}: metadata field {name} is missing; the {stage} stage needs the "
                    "ambient temperature and the start SOC of every record"
                )
        if stage == "cranking" and not np.any(record.omega > 0):
            raise StageError(f"{f}: column speed is never > 0; the cranking stage fits rpm")
        t_switch = switch_on_time(record, window)
        record, zero = remove_zero_offsets(record, t_switch)
        inputs.append(
            RecordInput(
                f,
                record,
                t_switch,
                window.t_end,
                meta.T_amb - T_ZERO_CELSIUS,
                float(meta.SOC_0),
                t_onset=window.t_start,
                accuracy=remaining_accuracy(declared, zero),
                zero_offsets=zero,
            )
        )
    if not inputs:
        raise StageError("--data: no records given")
    engines = sorted({i.record.meta.engine for i in inputs if i.record.meta.engine})
    if len(engines) > 1:
        raise StageError(
            f"records of different engines/models cannot be fitted together: {' | '.join(engines)}"
        )
    rates = {round(i.record.sample_rate, 6): i.file for i in inputs}
    if len(rates) > 1:
        shown = ", ".join(f"{f.name} {r:g} Hz" for r, f in sorted(rates.items()))
        raise StageError(f"records of different sample rates cannot be combined: {shown}")
    stems = [i.stem for i in inputs]
    repeated = sorted({s for s in stems if stems.count(s) > 1})
    if repeated:
        raise StageError(f"--data: record name(s) given twice: {', '.join(repeated)}")
    split(inputs, verify_share)
    return inputs


def split(inputs: list[RecordInput], share: float) -> None:
    """Mark round(share·n) records per temperature as verification (at least one stays for
    estimation).  Deterministic: records sorted by falling SOC_0 (then name), and the held-out
    position rotates from one temperature to the next, so that full and drained batteries are
    both held out and both estimated from."""
    by_T: dict[float, list[RecordInput]] = {}
    for i in inputs:
        by_T.setdefault(round(i.temperature_C, 3), []).append(i)
    for g, (_, group) in enumerate(sorted(by_T.items())):
        group.sort(key=lambda i: (-i.SOC_0, i.file.name))
        n = len(group)
        v = min(round(share * n), n - 1)
        for k in range(v):
            group[(g + k * max(n // max(v, 1), 1)) % n].role = "verification"


def operating_point(model: int, rec: RecordInput) -> ParameterSet:
    """The record's own T_amb and SOC_0 as parameters of the ``model``'s FMUs."""
    return system_operating_point(model, rec.temperature_C, rec.SOC_0)


def base_parameters(options: StageOptions, rec: RecordInput) -> ParameterSet:
    """Defaults < --start < --battery < the record's operating point."""
    model = options.model or 2
    start = {k: v for k, v in options.start.items() if k in components(options)}
    if options.stage == "battery":
        full = full_parameters(model, start, operating_point(model, rec))
        return {"Battery": full["Battery"]}
    return full_parameters(model, start, options.battery or {}, operating_point(model, rec))


def components(options: StageOptions) -> tuple[str, ...]:
    """The FMUs whose parameters the stage takes from --start (Battery alone, or the model's)."""
    if options.stage == "battery":
        return ("Battery",)
    return system(options.model).components


def short_residuals(options: StageOptions, rec: RecordInput, space: ParameterSpace, paths):
    """The residuals a battery fit's multi-start short fits descend on: the record's every
    ``screen_factor``-th sample (``SCREEN_RATE``); None where that is every sample, in the
    cranking stage (a co-simulation's cost does not fall with the record's rate), or without
    a multi-start (``--starts 1``: no short fits to descend on them)."""
    factor = screen_factor([rec])
    if options.stage != "battery" or factor == 1 or options.starts <= 1:
        return None
    thinned = replace(rec, record=rec.record.decimate(factor, antialias=False))
    return make_residuals(options, thinned, space, paths)


def make_residuals(options: StageOptions, rec: RecordInput, space: ParameterSpace, paths):
    """The record's residuals: U_b of Battery.fmu driven by the measured current (battery
    stage, fitted over the window widened by ``margins``), or the co-simulation's outputs
    (cranking stage; Model 1 from the rise's onset, Model 2 from the switch-on instant)."""
    base = base_parameters(options, rec)
    if options.stage == "battery":
        lo, hi = options.margins
        return BatteryResiduals(
            rec.record,
            base,
            space,
            t_window=(rec.t_switch - lo, rec.t_end + hi),
            fmu=paths["fmu"],
            label=rec.stem,
            accuracy=rec.accuracy,
        )
    return CrankingResiduals(
        rec.record,
        options.model,
        base,
        space,
        t_switch=rec.t_switch if options.model == 2 or rec.t_onset is None else rec.t_onset,
        t_end=rec.t_end,
        ssp=paths["ssp"],
        outputs=options.outputs,
        step=options.step,
        label=rec.stem,
        accuracy=rec.accuracy,
    )


def warm_up(options: StageOptions, paths: dict[str, Path]) -> Callable[[], None]:
    """The worker-pool initializer that makes the stage's FMU instances (``make_residuals``'
    keys), so that the workers start while the records load (``execution.executor``)."""
    if options.stage == "battery":
        return partial(make_instances, battery_key(Path(paths["fmu"])))
    return partial(make_instances, cosim_key(options.model, Path(paths["ssp"]), options.step))
