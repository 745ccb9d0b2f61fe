# Cython declarations that compile integrator.py with C types (pure-Python mode, see
# fmus/packaging/cythonize.py); the .py file stays the one implementation. The Butcher
# tableau becomes C doubles, the substep arithmetic runs on C doubles in the order the .py
# writes it (same bits); the states stay Python lists, the right-hand side a Python callable.
cimport cython

cdef double _C2, _C3, _C4, _C5, _A21, _A31, _A32, _A41, _A42, _A43, _A51, _A52, _A53, _A54
cdef double _A61, _A62, _A63, _A64, _A65, _B1, _B3, _B4, _B5, _B6
cdef double _E1, _E3, _E4, _E5, _E6, _E7
cdef tuple _A2, _A3, _A4, _A5, _A6, _B

cdef double _error_sum(double k1, double k3, double k4, double k5, double k6, double k7)

@cython.locals(m=Py_ssize_t, i=Py_ssize_t, j=Py_ssize_t, s=double, ki=double, aj=double, out=list)
cdef list _axpy(object x, double h, tuple a, list k)

@cython.locals(t=double, h_next=double, n=long, h=double, last=bint, err=double, e=double,
               r=double, scale=double, factor=double, i=Py_ssize_t)
cpdef tuple integrate(object f, object x, double duration, double h_try, double rtol,
                      object atol, object max_step)
