"""FMI cross-check artefacts (issue Interoperability): format, content and reproducibility.

``fmus.packaging.crosscheck.write_crosscheck`` writes ``<Model>_in.csv``, ``<Model>_ref.csv``
and ``<Model>_ref.opt`` per FMU.  The tests check them against the rules of
https://github.com/modelica/fmi-cross-check (FMI-CROSS-CHECK-RULES.md §9.1.4 and appendix B),
also through fmpy's own validator of a cross-check vendor repository, and re-simulate each FMU
the way an importer would (inputs read back from ``_in.csv``, settings from ``_ref.opt``).
"""

from __future__ import annotations

import math
import re
import shutil
from itertools import pairwise
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("fmpy")

from fmpy import read_model_description, simulate_fmu
from fmpy.cross_check.validate_vendor_repo import validate_test_fmu
from fmpy.util import read_csv, read_ref_opt_file

from fmus.packaging.build import build_all
from fmus.packaging.crosscheck import INPUT_PROFILES, MAX_CSV_BYTES, write_crosscheck
from fmus.spec import SPECS

MODELS = list(SPECS)
NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
"""A C floating-point literal without suffix (cross-check appendix B)."""


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    fmus = build_all(tmp_path_factory.mktemp("xc_fmus"))
    return {p.stem: p for p in fmus}


@pytest.fixture(scope="module")
def written(built: dict[str, Path], tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("crosscheck")
    return out, {name: write_crosscheck(path, out) for name, path in built.items()}


def _variables(fmu: Path, causality: str) -> list[str]:
    return [
        v.name for v in read_model_description(str(fmu)).modelVariables if v.causality == causality
    ]


def _check_csv(path: Path, expected_columns: list[str]) -> list[list[float]]:
    """Appendix B of the cross-check rules, checked line by line; returns the numbers."""
    text = path.read_text(encoding="ascii")
    assert len(text.encode()) < MAX_CSV_BYTES, f"{path.name}: {len(text)} bytes"
    lines = text.splitlines()
    header = lines[0].split(",")
    assert all(h.startswith('"') and h.endswith('"') for h in header), header
    assert [h.strip('"') for h in header] == ["time", *expected_columns]
    rows = []
    for i, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        assert len(cells) == len(header), f"{path.name}:{i}: {line!r}"
        assert all(NUMBER.match(c) for c in cells), f"{path.name}:{i}: {line!r}"
        rows.append([float(c) for c in cells])
    times = [r[0] for r in rows]
    assert all(b >= a for a, b in pairwise(times)), "time not monotonic"
    assert text.endswith("\n") and not any(line.endswith(",") for line in lines)
    return rows


def test_returns_the_three_files(written) -> None:
    out, files = written
    assert sorted(files) == sorted(MODELS)
    for model, paths in files.items():
        assert [p.name for p in paths] == [
            f"{model}_in.csv",
            f"{model}_ref.csv",
            f"{model}_ref.opt",
        ]
        assert all(p.parent == out / model and p.is_file() for p in paths)


@pytest.mark.parametrize("model", MODELS)
def test_ref_opt_format(model: str, written) -> None:
    out, _ = written
    path = out / model / f"{model}_ref.opt"
    lines = path.read_text().splitlines()
    pairs = dict(line.split(",") for line in lines)
    assert list(pairs) == ["StartTime", "StopTime", "StepSize", "RelTol", "OutputIntervalLength"]
    opts = read_ref_opt_file(str(path))  # fmpy's reader: required elements and consistency
    spec = SPECS[model]
    assert opts["StartTime"] == 0.0
    assert opts["StopTime"] == spec.stop_time
    assert opts["StepSize"] == spec.step_size == opts["OutputIntervalLength"]
    assert opts["RelTol"] == 1e-6


@pytest.mark.parametrize("model", MODELS)
def test_csv_format(model: str, written, built: dict[str, Path]) -> None:
    out, _ = written
    inputs = _variables(built[model], "input")
    outputs = _variables(built[model], "output")
    spec = SPECS[model]

    in_rows = _check_csv(out / model / f"{model}_in.csv", inputs)
    assert in_rows[0][0] == 0.0 and in_rows[-1][0] == spec.stop_time
    # Breakpoints on the communication grid, so sampling at communication points is exact.
    for t, *_ in in_rows:
        assert abs(t / spec.step_size - round(t / spec.step_size)) < 1e-9

    ref_rows = _check_csv(out / model / f"{model}_ref.csv", outputs)
    n = round((spec.stop_time - 0.0) / spec.step_size)
    assert len(ref_rows) == n + 1
    assert ref_rows[0][0] == 0.0 and math.isclose(ref_rows[-1][0], spec.stop_time)
    assert all(math.isfinite(x) for row in ref_rows for x in row)


def test_fmpy_cross_check_validator_accepts_the_layout(
    written, built: dict[str, Path], tmp_path: Path
) -> None:
    """fmpy's validator of a vendor repository: fmus/2.0/cs/linux64/<tool>/<version>/<Model>."""
    _, files = written
    for model, paths in files.items():
        model_dir = tmp_path / "fmus" / "2.0" / "cs" / "linux64" / "crank-cosim" / "0.1.0" / model
        model_dir.mkdir(parents=True)
        shutil.copy(built[model], model_dir / f"{model}.fmu")
        for p in paths:
            shutil.copy(p, model_dir / p.name)
        assert validate_test_fmu(str(model_dir)) == [], model


@pytest.mark.parametrize("model", MODELS)
def test_reference_is_reproduced_from_the_files(
    model: str, written, built: dict[str, Path]
) -> None:
    """An importer's run: inputs from _in.csv, settings from _ref.opt, compare with _ref.csv."""
    out, _ = written
    folder = out / model
    opts = read_ref_opt_file(str(folder / f"{model}_ref.opt"))
    signals = read_csv(str(folder / f"{model}_in.csv"))
    reference = read_csv(str(folder / f"{model}_ref.csv"))
    names = list(reference.dtype.names[1:])
    result = simulate_fmu(
        str(built[model]),
        start_time=opts["StartTime"],
        stop_time=opts["StopTime"],
        output_interval=opts["StepSize"],
        relative_tolerance=opts["RelTol"],
        input=signals,
        output=names,
    )
    assert len(result) == len(reference)
    np.testing.assert_allclose(result["time"], reference["time"], rtol=1e-12, atol=0)
    worst = 0.0
    for name in names:
        np.testing.assert_allclose(result[name], reference[name], rtol=1e-9, atol=0, err_msg=name)
        scale = np.maximum(np.abs(reference[name]), np.abs(result[name]))
        nonzero = scale > 0
        if nonzero.any():
            rel = np.abs(result[name] - reference[name])[nonzero] / scale[nonzero]
            worst = max(worst, float(rel.max()))
    print(f"{model}: max relative difference to _ref.csv {worst:.3g}")


def test_input_files_hold_the_profiles(written) -> None:
    out, _ = written
    for model, profiles in INPUT_PROFILES.items():
        signals = read_csv(str(out / model / f"{model}_in.csv"))
        for name, points in profiles.items():
            ts, ys = zip(*points, strict=True)
            assert list(np.interp(ts, signals["time"], signals[name])) == pytest.approx(ys)


def test_references_are_cranking_events(written) -> None:
    """The trajectories do what their docstrings claim, with the physical defaults."""
    out, _ = written

    def ref(model: str) -> np.ndarray:
        return read_csv(str(out / model / f"{model}_ref.csv"))

    battery = ref("Battery")
    assert battery["U_b"][0] == pytest.approx(25.39, abs=0.01)  # open circuit at SOC 0.9
    assert 12.0 < battery["U_b"].min() < 18.0  # sag under the 1.8 kA inrush
    assert battery["SOC"][-1] < battery["SOC"][0]
    for model in ("Engine1", "Engine2"):
        engine = ref(model)
        assert engine["theta"][-1] > 5 * 4 * math.pi  # more than five engine cycles (4π each)
        late = engine["rpm"][engine["time"] > 1.5]
        assert 150.0 < late.mean() < 600.0, (model, late.mean())
    for model in ("StarterMotor1", "StarterMotor2"):
        starter = ref(model)
        assert starter["I"].max() > 1000.0  # inrush at standstill
        assert starter["T_em"][-1] > 0.0


def test_same_fmu_many_times_in_one_process(built: dict[str, Path]) -> None:
    """Repeated instantiation in one process (pythonfmu's namespace crash is fixed in our build)."""
    from fmus.packaging.crosscheck import input_signals

    runs = [
        simulate_fmu(
            str(built["StarterMotor2"]),
            stop_time=0.2,
            output_interval=1e-3,
            input=input_signals("StarterMotor2"),
        )
        for _ in range(8)
    ]
    for r in runs[1:]:
        assert np.array_equal(r["I"], runs[0]["I"])


def _held_inputs(folder: Path, model: str, names: list[str]) -> tuple[np.ndarray, dict]:
    """Reference times and, per input, the value fmpy held over the step that ends there.

    fmpy's simulate_fmu sets the inputs at t_k, steps to t_k+1 and records there, so the
    outputs at t_k+1 come from the inputs of t_k (a one-row lag against _in.csv).
    """
    signals = read_csv(str(folder / f"{model}_in.csv"))
    t = read_csv(str(folder / f"{model}_ref.csv"))["time"]
    t_held = np.concatenate([[t[0]], t[:-1]])
    return t, {n: np.interp(t_held, signals["time"], signals[n]) for n in names}


def test_reference_files_agree_with_the_independent_model(written) -> None:
    """_ref.csv against ``independent_model`` (MODEL.md re-derived, no package code) driven by
    _in.csv: the references are not only reproducible by the FMU that made them but right.

    StarterMotor2 is algebraic: exact.  The battery's states under a held current have closed
    forms (charge: sum; I_avg: exponential lag).  The engines are integrated here with RK4 at
    h/4 over the first half second.
    """
    import independent_model as im

    out, _ = written
    # StarterMotor2: I = U_b/(R_em + κ·K_g·ω), T_em = K_g·(κ·I² − T_fric·tanh(ω/ω_s))
    folder = out / "StarterMotor2"
    t, u = _held_inputs(folder, "StarterMotor2", ["U_b", "omega"])
    ref = read_csv(str(folder / "StarterMotor2_ref.csv"))
    I = u["U_b"] / (im.R_EM + im.KAPPA * im.K_G * u["omega"])
    T_em = im.K_G * (im.KAPPA * I**2 - im.T_FRIC_EM * np.tanh(u["omega"] / im.OMEGA_S))
    np.testing.assert_allclose(ref["I"], I, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(ref["T_em"], T_em, rtol=1e-12, atol=1e-9)

    # Battery at 20 °C, SOC_0 0.9 (the FMU's start values)
    folder = out / "Battery"
    t, u = _held_inputs(folder, "Battery", ["I"])
    ref = read_csv(str(folder / "Battery_ref.csv"))
    T_amb = 293.15
    h = np.diff(t, prepend=t[0])
    Q_e = (1 - 0.9) * im.K_C * im.C_0 * float(im.kt(T_amb)) + np.cumsum(u["I"] * h)
    I_avg = np.zeros_like(t)
    T_bat = np.full_like(t, T_amb)
    for k in range(1, t.size):
        decay = np.exp(-h[k] / im.TAU_1)
        I_avg[k] = u["I"][k] + (I_avg[k - 1] - u["I"][k]) * decay
        x = np.array([[Q_e[k - 1]], [I_avg[k - 1]], [T_bat[k - 1]], [0.0], [0.0], [0.0]])
        R_0 = im.battery_algebra(x, None)["R_0"][0]
        heat = R_0 * u["I"][k] ** 2 - (T_bat[k - 1] - T_amb) / im.R_THETA
        T_bat[k] = T_bat[k - 1] + h[k] * heat / im.C_THETA
    alg = im.battery_algebra(np.array([Q_e, I_avg, T_bat, 0 * t, 0 * t, 0 * t]), None)
    U_b = alg["E_m"] - u["I"] * alg["R_0"] - alg["V_c"]
    np.testing.assert_allclose(ref["SOC"], alg["SOC"], rtol=1e-9)
    np.testing.assert_allclose(ref["U_b"], U_b, rtol=2e-6)

    # Engines at 20 °C from rest: θ'' of (E1) with the held T_em
    for model, number in (("Engine1", 1), ("Engine2", 2)):
        folder = out / model
        t, u = _held_inputs(folder, model, ["T_em"])
        ref = read_csv(str(folder / f"{model}_ref.csv"))
        n = int(np.searchsorted(t, 0.5)) + 1  # the inrush, breakaway and first compressions
        theta, omega = 0.0, 0.0
        rpm = [0.0]

        def accel(th: float, w: float, T_em: float, model: int = number) -> float:
            f = im.friction_terms(np.array(th), np.array(w), np.array(20.0))
            T_f = im.friction(np.array(th), np.array(w), 20.0, model)
            num = T_em + im.gas_torque(np.array(th)) - T_f * np.tanh(w / im.OMEGA_S)
            num -= im.M_R * f["sum_HG1"] * w**2
            return float(num / (im.J_TOTAL + im.M_R * f["sum_H2"]))

        for k in range(1, n):
            dt = (t[k] - t[k - 1]) / 4
            T_em = u["T_em"][k]
            for _ in range(4):
                k1 = (omega, accel(theta, omega, T_em))
                k2 = (
                    omega + dt / 2 * k1[1],
                    accel(theta + dt / 2 * k1[0], omega + dt / 2 * k1[1], T_em),
                )
                k3 = (
                    omega + dt / 2 * k2[1],
                    accel(theta + dt / 2 * k2[0], omega + dt / 2 * k2[1], T_em),
                )
                k4 = (omega + dt * k3[1], accel(theta + dt * k3[0], omega + dt * k3[1], T_em))
                theta += dt / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
                omega += dt / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            rpm.append(omega * im.RPM)
        # measured: <= 1.9e-4 (RK4 across the friction-window jumps)
        np.testing.assert_allclose(ref["rpm"][:n], rpm, rtol=5e-4, atol=1e-3, err_msg=model)
