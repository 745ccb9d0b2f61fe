# Cython declarations that compile engine.py with C types (pure-Python mode, see
# fmus/packaging/compiled.py); the .py file stays the one implementation. `math` is C's
# libm there (same functions; a domain error gives NaN instead of ValueError).
from libc cimport math
from .geometry cimport CrankGeometry, kinematics, phi_dot

cpdef double oil_viscosity(double T_oil)

# Attributes are readonly: Python reads them, only the compiled code writes them (no setters
# in the twin, 4 kB less per copy).
cdef class EngineConstants:
    cdef readonly CrankGeometry g
    cdef readonly tuple phases
    cdef readonly double p_amb, k_c, theta_ivc, theta_evo, V_ivc, mu, omega_floor
    cdef readonly double K_1, K_2, M_r, r_b, c_1, c_2, c_3, C_1, C_2, C_3, C_4, C_5, C_6, C_7
    cdef readonly bint model1, spread
    cdef readonly tuple V_cl_k, V_ivc_k

cpdef double chamber_pressure(double theta_k, double V, double V_ivc, EngineConstants c)
cpdef double cylinder_pressure(double theta_k, double y_k, EngineConstants c)

cdef class EngineTerms:
    cdef readonly double T_f1, T_f2, T_f5, T_f6, T_f34, T_p, sum_H, sum_H2, sum_HG1

cpdef double acceleration(EngineTerms terms, double omega, double T_em, double J, object p)
