# Cython declarations that compile geometry.py with C types (pure-Python mode, see
# fmus/packaging/compiled.py); the .py file stays the one implementation. `math` is C's
# libm there (same functions; a domain error gives NaN instead of ValueError).
from libc cimport math
# Attributes are readonly: Python reads them, only the compiled code writes them (no setters
# in the twin, 4 kB less per copy).
cdef class CrankGeometry:
    cdef readonly double A_p, V_cl, V_d, a, a2, a4, l, l2, lam

cpdef (double, double, double, double, double, double) kinematics(double theta, CrankGeometry g)
cpdef double y(double theta, CrankGeometry g)
cpdef double H(double theta, CrankGeometry g)
cpdef double G1(double theta, CrankGeometry g)
cpdef double G3_abs(double theta, CrankGeometry g)
cpdef double phi_dot(double cos_theta, double root, CrankGeometry g)
cpdef double G4(double theta, CrankGeometry g)
cpdef double G5(double theta, CrankGeometry g)
cpdef double volume(double theta, CrankGeometry g)
