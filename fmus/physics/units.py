"""The two conversions of the package's edges; everything inside is SI (K, rad/s).

Temperatures in °C and speeds in rpm appear only in data files, on the command line, in
plots and in the thesis's correlations (the oil viscosity of eq. 3.39 and the K_t table are
written in °C).
"""

import math

T_ZERO_CELSIUS = 273.15
"""0 °C in kelvin."""
RPM_PER_RAD_S = 60.0 / (2.0 * math.pi)
"""Revolutions per minute per rad/s."""
