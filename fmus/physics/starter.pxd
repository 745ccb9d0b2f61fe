# Cython declarations that compile starter.py with C types (pure-Python mode, see
# fmus/packaging/cythonize.py); the .py file stays the one implementation. `p` stays a
# Python object; `math` is C's libm here.
from libc cimport math

cpdef double current_derivative_model1(double I, double U_b, double omega, object p)
cpdef double torque_model1(double I, object p)
cpdef double circuit_resistance_model2(double omega, object p)
cpdef double current_model2(double U_b, double omega, object p)
cpdef double torque_model2(double I, double omega, object p)
