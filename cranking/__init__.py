"""The cranking system: the three FMUs wired as Model 1 / Model 2, and what runs them.

``fmus`` holds the physics and the FMUs, ``orchestrator`` a master that knows nothing about
batteries; this package knows both: the two coupled systems of the thesis (`systems`), the
monolithic reference of the same physics (`reference`), where the built FMUs and SSPs live
(`artifacts`), one simulated crank and its files (`simulate`, `plots`, `outputs`) and the check
of the communication step (`step_check`).  ``estimation``, ``testcell`` and ``diagnosis`` build
on it; the ``crank`` command line sits on top of them all.
"""
