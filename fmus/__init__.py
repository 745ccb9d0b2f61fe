"""The three cranking subsystems as FMI 2.0 and FMI 3.0 Co-Simulation slaves.

Layout (see docs/architecture.md):

* ``fmus.physics``  -- the equations of MODEL.md, one small module per subsystem, pure Python
  (``math`` only) so that an FMU needs nothing but a Python 3 interpreter on the importing side;
  the modules with a ``.pxd`` are also compiled where Cython and a C compiler exist at build
  time, and ``fmus.native`` loads those twins where they fit (see there);
* ``fmus.integrator`` -- the embedded Runge-Kutta method every slave uses inside ``doStep``;
* ``fmus.spec``     -- one table per FMU: every variable with causality, unit, range, description;
* ``fmus.slaves``   -- the slave classes; the FMI plumbing lives once in ``slaves/base.py``, the
  FMI 2.0 (pythonfmu) and FMI 3.0 (pythonfmu3) sides in ``slaves/fmi2.py`` and ``fmi3.py``;
* ``fmus.parameters`` -- the parameter files (physical defaults, thesis preset) and their loader;
* ``fmus.packaging`` -- build-time only: modelDescription post-processing, status shim, staging.

Nothing in this package may import numpy or other third-party code at module level except
``fmus.slaves.fmi2`` (pythonfmu), ``fmus.slaves.fmi3`` (pythonfmu3) and ``fmus.packaging``
(build tools): the physics is copied into every FMU.
"""

from pathlib import Path as _Path

from . import native as _native

_native.install(__name__, _Path(__file__).resolve().parent)  # compiled physics, if built
