"""The step criterion against the truth: co-simulation vs the monolithic reference.

For each case: the criterion's figures from the parameters before the run
(`cranking.step_check.coupling_before`: quasi-steady crank ω_c, sustained gain ε_s, first-step
overshoot ρ), its verdict, and what the co-simulation at that step actually does against
``--master reference`` (`cranking.reference`): the mean speed over the second half and the
largest and the RMS speed error after the first 0.2 s (the inrush transient excluded).  A case
"agrees" when the mean is within max(5 rpm, 5 %) and the RMS error after 0.2 s within 10 % of
the reference's mean.
Writes the table of docs/step-check.md (markdown on stdout).

    python benchmarks/step_criterion.py            # all cases (~3 min; kappa_em = 10 is slow)
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from cranking.reference import simulate_reference
from cranking.simulate import select_parameters, simulate
from cranking.step_check import coupling_before, coupling_reasons
from fmus.parameters import load
from fmus.physics.units import RPM_PER_RAD_S

PRESET = load(Path(__file__).resolve().parent.parent / "fmus" / "parameters" / "thesis_preset.json")
CASES = (
    ("R_em = 1e-5 Ω", 2, {"StarterMotor2": {"R_em": 1e-5}}),
    ("K_g = 100", 2, {"StarterMotor2": {"K_g": 100.0}}),
    ("thesis preset", 2, PRESET),
    ("thesis preset", 1, PRESET),
    ("physical defaults", 2, {}),
    ("physical defaults", 1, {}),
    ("J = 0.2 kg·m²", 2, {"Engine2": {"J": 0.2}}),
    ("J = 0.1 kg·m²", 2, {"Engine2": {"J": 0.1}}),
    ("J = 0.05 kg·m²", 2, {"Engine2": {"J": 0.05}}),
    ("J = 0.04 kg·m²", 2, {"Engine2": {"J": 0.04}}),
    ("J = 0.035 kg·m²", 2, {"Engine2": {"J": 0.035}}),
    ("J = 0.03 kg·m²", 2, {"Engine2": {"J": 0.03}}),
    ("J = 0.02 kg·m²", 2, {"Engine2": {"J": 0.02}}),
    ("J = 0.01 kg·m²", 2, {"Engine2": {"J": 0.01}}),
    ("J_e = 0.01 kg·m²", 1, {"Engine1": {"J_e": 0.01}}),
    ("J_e = 1e-3 kg·m²", 1, {"Engine1": {"J_e": 1e-3}}),
    ("kappa_em = 0.1 H", 1, {"StarterMotor1": {"kappa_em": 0.1}}),
    ("kappa_em = 1 H", 1, {"StarterMotor1": {"kappa_em": 1.0}}),
    ("kappa_em = 10 H", 1, {"StarterMotor1": {"kappa_em": 10.0}}),
    ("kappa_em = 0.03 H", 2, {"StarterMotor2": {"kappa_em": 0.03}}),
    ("T_fric_em = 300 N·m", 2, {"StarterMotor2": {"T_fric_em": 300.0}}),
    ("T_fric_em = 1000 N·m", 2, {"StarterMotor2": {"T_fric_em": 1000.0}}),
)
STEP, DURATION, T_C, SOC = 1e-3, 1.0, -20.0, 0.9


def row(label: str, model: int, overrides: dict) -> str:
    p, _ = select_parameters(model, overrides, T_C, SOC)
    c = coupling_before(model, p, STEP)
    refusals, warnings = coupling_reasons(model, c, STEP)
    verdict = "refused" if refusals else "warning" if warnings else "ok"
    ref = simulate_reference(model, p, DURATION, STEP)
    try:
        run = simulate(model, p, DURATION, STEP).columns
    except Exception as e:  # the FMU stops a diverged state: that is the answer
        facts = f"co-simulation fails |  ({str(e).splitlines()[-1][:60]})"
        agrees = "no"
    else:
        cos, rrpm = run["omega"] * RPM_PER_RAD_S, ref["rpm"]
        t = run["time"]
        late = t >= 0.5 * DURATION
        mean_c, mean_r = float(np.mean(cos[late])), float(np.mean(rrpm[late]))
        diff = (cos - rrpm)[t >= 0.2]
        err, rms = float(np.max(np.abs(diff))), float(np.sqrt(np.mean(diff**2)))
        ok = abs(mean_c - mean_r) <= max(5.0, 0.05 * abs(mean_r)) and rms <= 0.1 * abs(mean_r)
        facts = f"{mean_c:.1f} / {mean_r:.1f} | {err:.3g} / {rms:.3g}"
        agrees = "yes" if ok else "no"
    return (
        f"| Model {model}, {label} | {c.crank_speed_rad_s * RPM_PER_RAD_S:.3g} | "
        f"{c.sustained:.3g} | {c.overshoot:.3g} | {verdict} | {facts} | {agrees} |"
    )


def main() -> None:
    print(
        "| case (−20 °C, SOC 0.9, h = 1 ms, 1 s) | ω_c [rpm] | ε_s | ρ | verdict | "
        "mean rpm cosim / reference | error after 0.2 s, max / RMS [rpm] | agrees |"
    )
    print("|---|---|---|---|---|---|---|---|")
    only = sys.argv[1:]
    for label, model, overrides in CASES:
        if not only or any(o in label for o in only):
            print(row(label, model, overrides), flush=True)


if __name__ == "__main__":
    main()
