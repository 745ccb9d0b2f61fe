# Cython declarations that compile battery.py with C types (pure-Python mode, see
# fmus/packaging/cythonize.py); the .py file stays the one implementation. The parameter
# object `p` stays a Python object (a slave, a SimpleNamespace, ...); arguments, results and
# the algebraic quantities are C doubles. `math` is C's libm here.
cimport cython
from libc cimport math


@cython.locals(j=Py_ssize_t, x_a=double, x_b=double, y_a=double, y_b=double)
cpdef double interpolate_kt(double T_bat, object table)
cpdef double K_t(double T_bat, object p)
@cython.locals(K_c=double, C_0=double, I_star=double, delta=double, full=double)
cpdef double capacity(double I, double T_bat, object p)
cpdef double initial_charge(object p)
cpdef double state_of_charge(double Q_e, double T_bat, object p)
cpdef double depth_of_charge(double Q_e, double I_avg, double T_bat, object p)
cpdef double emf_temperature(double T_bat, object p)
cpdef double emf(double SOC, double T_bat, object p)
cpdef double R_0(double SOC, object p)
@cython.locals(r=double)
cpdef double R_1(double DOC, object p)

cpdef double lag_time_constant(object p)
@cython.locals(I_k=double)
cpdef double exchange_current(double SOC, object p)
cpdef double overpotential(double I, double SOC, double T_bat, object p)
cpdef double tafel_slope(double T_bat, object p)
@cython.locals(I_k=double)
cpdef double overpotential_slope(double I, double SOC, double T_bat, object p)

# Attributes are readonly: Python reads them, only the compiled code writes them (no setters
# in the twin, 4 kB less per copy).
cdef class BatteryState:
    cdef readonly double DOC, E_m, R_0, R_1, SOC, U_b, V_c, eta_ct

cpdef tuple derivatives(
    double Q_e, double I_avg, double V_c, double T_bat, double I_1, double I, object p
)
