"""Build-time tools for the cranking FMUs (not copied into any FMU).

* ``fmus.packaging.shim`` -- compile the FMI 2.0 status shim and install it into a
  pythonfmu-built ``.fmu`` so that the FMU can report ``fmi2Error`` on Linux.
"""
