"""The cranking application: system wiring, monolithic reference, commands (``crank``).

``fmus`` holds the physics and the FMUs, ``orchestrator`` a master that knows nothing about
batteries; this package knows both and puts them together for the user.
"""
