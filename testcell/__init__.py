"""The virtual test cell: measured-looking cranking records from known ("true") parameters.

A data *source* for the estimation, not part of it: :mod:`testcell.cell` makes one cold start
(thesis §2.4) and :mod:`testcell.campaign` the thesis's series of cold starts at several
temperatures (``crank campaign``).  Both write records in the formats of :mod:`estimation.formats`.
"""
