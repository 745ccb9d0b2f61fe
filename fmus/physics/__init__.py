"""Physics of the cranking model (MODEL.md §1-3, thesis chapter 3), SI units throughout.

Every function takes plain floats and a parameter object whose attributes carry the FMU
variable names (``p.K_E``, ``p.R_00`` ...), so the FMU slaves, the monolithic reference and
the estimation all evaluate exactly the same code.
"""
