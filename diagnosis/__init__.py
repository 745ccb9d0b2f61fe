"""Battery condition from one cranking record (issue #12): ``crank diagnose``.

A truck has no battery sensors, but its engine speed tells how the battery cranks.  With the
engine and starter calibrated (``crank estimate cranking``) and a new battery as reference
(``crank estimate battery``), one cranking record is fitted through the co-simulation for the
battery's condition only — state of charge SOC_0, resistance growth R_00/R_00,new and capacity
fade C_0/C_0,new where the data can tell it — and the estimate is cranked again at colder
temperatures to forecast whether the engine will still start.

Modules: ``calibration`` (what is fixed: engine, starter, new battery), ``condition`` (the
fit and its uncertainty), ``forecast`` (colder starts with a band), ``report``
(diagnosis.json, summary.txt, the figure).
"""

SENSORS: dict[str, tuple[str, ...]] = {
    "speed": ("rpm",),
    "speed+voltage": ("rpm", "U_b"),
    "speed+voltage+current": ("rpm", "U_b", "I"),
}
"""Sensor cases → outputs fitted (a truck has speed; a test cell also voltage and current)."""

SENSOR_WORDS = {
    "speed": "engine speed only",
    "speed+voltage": "engine speed and battery voltage",
    "speed+voltage+current": "engine speed, battery voltage and current",
}

DEFAULT_FORECAST_TEMPERATURES_C = (-20.0, -25.0)
"""Forecast temperatures [°C] when none are given (issue #12)."""

DEFAULT_SAMPLES = 8
"""Forecast draws per temperature when none are given: 8 scrambled-Sobol draws
(``forecast.draw_conditions``) have no larger Monte-Carlo error than the 16 independent ones
that were the default before (issue 24, benchmarks/README.md): p_start RMS error 0.05–0.10
against 0.07–0.13 at p = 0.5–0.9, the spread's σ 16–17 % against 18 %; only p ≈ 0.97 is
resolved worse (0.053 against 0.042: steps of 1/8).  Half the forecast's simulations.
They are cranked only at the temperatures where the start margin's surface through the axis
runs cannot decide p_start (``start_margin``: the boundary within ≈ 2.6σ)."""
