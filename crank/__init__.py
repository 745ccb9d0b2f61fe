"""The ``crank`` command line: ``crank simulate|campaign|estimate|diagnose`` (``python -m crank``).

The top layer: it parses and checks the options (`options`), turns errors into one line
(`cli_errors`) and calls the packages below it: ``cranking`` (the cranking system),
``estimation``, ``testcell`` and ``diagnosis``.  Nothing below imports it.
"""
