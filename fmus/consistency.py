"""Parameters each inside its range but unphysical together: checked before a crank starts.

The range checks of ``fmus.spec`` judge one parameter at a time.  Some combinations pass them
and still describe no battery: ``K_E = 1 V/K`` (inside [0, 1]) makes the EMF of (B1)
negative at −20 °C and SOC 0.9, and the simulated crank then runs on a negative current with
exit status 0.  These checks need the operating point (T_amb, SOC), so they run at
initialization — in the Battery and Engine FMUs (``fmus.slaves``), in the monolithic
reference (``cranking.reference``) and, over the whole SOC range of a campaign, in
``testcell.campaign``.  Each problem is one line naming the parameters, their values and the
equation.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

from .physics import battery


def battery_problems(p: Any, SOC: float | None = None) -> Iterator[str]:
    """Why the battery ``p`` (attribute access) cannot drive a starter at ``SOC`` (default
    its SOC_0) and its T_amb: the EMF (B1), the terminal resistance (B7) and, with the
    charge-transfer term on, the exchange current of (B12) must be > 0."""
    soc = p.SOC_0 if SOC is None else SOC
    E_m = battery.emf(soc, p.T_amb, p)
    if not E_m > 0.0:
        yield (
            f"parameters E_m0 = {p.E_m0:g} V, K_E = {p.K_E:g} V/K at T_amb = {p.T_amb:.6g} K, "
            f"SOC = {soc:.4g}: EMF E_m = E_m0 - K_E·T·(1 - SOC) = {E_m:.4g} V is not > 0 "
            "(B1): the battery cannot drive the starter"
        )
    R_0 = battery.R_0(soc, p)
    if not R_0 > 0.0:
        yield (
            f"parameters R_00 = {p.R_00:g} Ohm, A_0 = {p.A_0:g} at SOC = {soc:.4g}: terminal "
            f"resistance R_0 = R_00·(1 + A_0·(1 - SOC)) = {R_0:.4g} Ohm is not > 0 (B7)"
        )
    if p.charge_transfer:
        I_k = battery.exchange_current(soc, p)
        if not I_k > 0.0:
            power = f"·SOC^gamma_k, gamma_k = {p.gamma_k:g}" if p.gamma_k != 0.0 else ""
            yield (
                f"parameters I_k0 = {p.I_k0:g} A, A_k = {p.A_k:g} at SOC = {soc:.4g}: exchange "
                f"current I_k = I_k0·(1 - A_k·(1 - SOC)){power} = {I_k:.4g} A is not > 0 (B12)"
            )


def engine_problems(p: Any, J: float) -> Iterator[str]:
    """Why the engine ``p`` with inertia ``J`` (J_e of Model 1, J of Model 2) is no engine:
    slider-crank geometry (§3.2), valve timing, and the (E1) denominator of the thesis form."""
    if p.l <= 0.5 * p.S:
        yield f"parameter l = {p.l!r} m must exceed the crank radius S/2 = {p.S / 2:g} m"
    if p.theta_ivc >= p.theta_evo:
        yield (
            f"parameters theta_ivc = {p.theta_ivc!r} rad and theta_evo = "
            f"{p.theta_evo!r} rad: the inlet must close before the exhaust opens"
        )
    if p.thesis_literal:
        # Denominator J - C_r·M_r·Σ H of eq. 3.42/3.44 must stay positive at every angle.
        worst = p.n_cyl * 0.5 * p.S * (1.0 + 0.5 * p.S / p.l)
        if J - abs(p.C_r) * p.M_r * worst <= 0.0:
            yield "thesis_literal: J - C_r·M_r·ΣH can reach 0 with these parameters"
