# cython: language_level=3, boundscheck=False, wraparound=False, initializedcheck=False
# cython: cdivision=True
"""The master's fixed-step hot path: the same step as `CommunicationStep.step`, in C.

`orchestrator.compiled_step` flattens a master's `Plan` (the Gauss-Seidel/Jacobi stages, the
communication-point schedule, the loops, the recording plan) into integer arrays and hands
them to `Stepper`, together with the FMUs' fmi2SetReal/fmi2GetReal/fmi2DoStep function
pointers and component pointers and the addresses of the `Slave` value buffers (the same
ctypes arrays the Python path uses). `Stepper.advance` then runs `FixedStepping.advance`
(fixed_step.py): per step the prediction (`CommunicationStep.predict`), the pass (`run_pass`),
the communication point (`CommunicationPoint.execute`, `solve_loop` on one torn connection:
`loops._newton_scalar`, `fixed_point`, `single_pass`) and the recording
(`Recording.read_record`), with the same input and output caches as `Slave.set_real`/`get_real` (a
value the FMU holds is not sent again, a read is answered from its buffer while it is fresh),
so it makes the same FMI calls with the same arguments in the same order, and the results are
bit for bit those of the Python path.

Every operation below names the Python it mirrors; the arithmetic is written in the same order
(compiled with -ffp-contract=off, no fused multiply-add). What needs Python stays Python and is
rare: the progress callback, a loop that does not converge (`on_loop`, which raises or warns
like `RunState.not_converged`), and an FMI status above fmi2Warning, which ends `advance` with
`FMI_ERROR` and the failing call in `error`, for the caller to raise the same `FMUError` after
it has copied the caches back. FMI calls are timed with CLOCK_MONOTONIC (perf_counter's clock)
into per-slave totals, so the run summary's master share keeps meaning wall time outside FMI
calls.
"""

from cpython.exc cimport PyErr_CheckSignals
from libc.math cimport fabs, isnan, INFINITY
from posix.time cimport clock_gettime, timespec, CLOCK_MONOTONIC

ctypedef int (*SetReal)(void*, const unsigned int*, size_t, const double*) noexcept nogil
ctypedef int (*GetReal)(void*, const unsigned int*, size_t, double*) noexcept nogil
ctypedef int (*DoStep)(void*, double, double, int) noexcept nogil

cpdef enum Outcome:  # of advance()
    DONE = 0
    OFF_GRID = 1  # stopped before an off-grid stop time of a fixed-step system (caller notes it)
    FMI_ERROR = 2  # an FMI call returned a status above fmi2Warning: see `error`
    FULL = 3  # the recording arrays are full: flush them and call again

cdef enum:
    SET = 0  # columns of the per-slave call statistics `calls` and `seconds`
    GET = 1
    STEP = 2
    OP_SET = 0  # operation kinds: plan.SET, GET, LOOP
    OP_GET = 1
    OP_LOOP = 2
    STEPS = 0  # entries of `counters`
    LOOP_SOLVES = 1
    LOOP_ITERATIONS = 2
    LOOP_EVALUATIONS = 3
    MAX_LOOP_ITERATIONS = 4
    FMI2_WARNING = 1
    FAILED = -1  # internal: an FMI call failed, unwind to advance()
    NEWTON = 0  # loop solvers: MasterOptions.loop_solver (compiled_step.SOLVERS)
    FIXED_POINT = 1
    NONE = 2


cdef inline double now() noexcept nogil:
    cdef timespec ts
    clock_gettime(CLOCK_MONOTONIC, &ts)
    return <double>ts.tv_sec + 1e-9 * <double>ts.tv_nsec


cdef inline double py_max(double a, double b) noexcept nogil:
    """Python's max(a, b): a unless b > a (so a NaN first argument is kept)."""
    return b if b > a else a


cdef inline double scaled_error(double r, double x, double rtol, double atol) noexcept nogil:
    """`loops.Tolerance.error` of one residual."""
    cdef double magnitude = fabs(r)
    cdef double scale, ratio
    if magnitude == 0.0:
        return 0.0
    scale = atol + rtol * fabs(x)
    ratio = magnitude / scale if scale > 0.0 else INFINITY
    if isnan(ratio):
        return INFINITY
    return py_max(0.0, ratio)


cdef class Stepper:
    # slaves
    cdef int ns
    cdef size_t[::1] component, set_fn, get_fn, step_fn
    cdef tuple slaves  # the Slave objects: only their log-error count is read (before doStep)
    cdef public long[:, ::1] calls
    cdef public double[:, ::1] seconds
    cdef public double[::1] slave_time
    cdef int[::1] slave_buffers_at, slave_buffers_n  # into ix: the kernel buffers of a slave
    # buffers (the Slave's _Buffer objects: value references, values, freshness)
    cdef int[::1] b_slave, b_size, b_slots_at, b_stale_at, b_stale_n
    cdef size_t[::1] b_vrs, b_values
    cdef public unsigned char[::1] fresh
    # input cache (Slave._last_input), one slot per (slave, input value reference)
    cdef public unsigned char[::1] known
    cdef public double[::1] last
    # operations: kind, buffer (or loop), offset and length in ix
    cdef int[::1] op_kind, op_arg, op_at, op_n
    cdef int main_at, main_n
    # loops (one iteration variable each): their schedule, tear sets, torn source/connection
    cdef int[::1] loop_ops_at, loop_ops_n, loop_sets_at, loop_sets_n, loop_src, loop_conn
    cdef public double[::1] inverse  # H of `newton`, per loop
    cdef public unsigned char[::1] has_inverse
    # stages of the pass: wiring per component
    cdef int nstages
    cdef int[::1] stage_at, stage_n
    cdef int[::1] w_slave, w_in_buf, w_in_at, w_in_n, w_read_buf, w_out_at, w_out_n
    # recording
    cdef int[::1] rec_buf, rec_at, rec_n
    cdef int width
    # index pool and zeros (the positions of a scalar tear set)
    cdef int[::1] ix, zeros
    # master state
    cdef public double[::1] y, y_prev
    cdef double[::1] y0, held, y_end, used
    cdef public double t, t_prev, start_time, h
    cdef public long k
    cdef public bint has_prev
    cdef public long[::1] counters
    cdef bint fixed_grid, midpoint
    cdef int extrapolation, max_iterations, solver
    cdef double rtol, atol, fd_step
    # the failed FMI call: slave index, function (SET/GET/STEP), status, t, h, errors logged before
    cdef public tuple error
    cdef public int written  # rows written by the last advance (also when it raised)
    cdef object on_loop  # Python: (loop, error, iterations, x, fx, t) -> None or raises

    def __init__(self, dict plan, tuple slaves):
        a = plan
        self.slaves = slaves
        self.ns = len(slaves)
        self.component, self.set_fn = a["component"], a["set_fn"]
        self.get_fn, self.step_fn = a["get_fn"], a["step_fn"]
        self.calls, self.seconds, self.slave_time = a["calls"], a["seconds"], a["slave_time"]
        self.slave_buffers_at, self.slave_buffers_n = a["slave_buffers_at"], a["slave_buffers_n"]
        self.b_slave, self.b_size, self.b_slots_at = a["b_slave"], a["b_size"], a["b_slots_at"]
        self.b_stale_at, self.b_stale_n = a["b_stale_at"], a["b_stale_n"]
        self.b_vrs, self.b_values, self.fresh = a["b_vrs"], a["b_values"], a["fresh"]
        self.known, self.last = a["known"], a["last"]
        self.op_kind, self.op_arg, self.op_at, self.op_n = (
            a["op_kind"], a["op_arg"], a["op_at"], a["op_n"]
        )
        self.main_at, self.main_n = a["main_at"], a["main_n"]
        self.loop_ops_at, self.loop_ops_n = a["loop_ops_at"], a["loop_ops_n"]
        self.loop_sets_at, self.loop_sets_n = a["loop_sets_at"], a["loop_sets_n"]
        self.loop_src, self.loop_conn = a["loop_src"], a["loop_conn"]
        self.inverse, self.has_inverse = a["inverse"], a["has_inverse"]
        self.nstages = len(a["stage_at"])
        self.stage_at, self.stage_n = a["stage_at"], a["stage_n"]
        self.w_slave, self.w_in_buf = a["w_slave"], a["w_in_buf"]
        self.w_in_at, self.w_in_n = a["w_in_at"], a["w_in_n"]
        self.w_read_buf, self.w_out_at, self.w_out_n = a["w_read_buf"], a["w_out_at"], a["w_out_n"]
        self.rec_buf, self.rec_at, self.rec_n = a["rec_buf"], a["rec_at"], a["rec_n"]
        self.width = a["width"]
        self.ix, self.zeros = a["ix"], a["zeros"]
        self.y, self.y_prev = a["y"], a["y_prev"]
        self.y0, self.held, self.y_end, self.used = a["y0"], a["held"], a["y_end"], a["used"]
        self.counters = a["counters"]
        self.fixed_grid = a["fixed_grid"]
        self.extrapolation = a["extrapolation"]
        self.midpoint = self.extrapolation == 1
        self.max_iterations = a["max_iterations"]
        self.solver = a["solver"]
        self.rtol, self.atol, self.fd_step = a["rtol"], a["atol"], a["fd_step"]
        self.error = None

    # -- Slave.set_real / get_real / do_step ----------------------------------------------

    cdef int set_real(self, int b, const double* source, const int* index) except -2:
        """`Slave.set_real` of buffer b with values source[index[j]]: none if all are held."""
        cdef int n = self.b_size[b], s = self.b_slave[b], j, slot
        cdef int* slots = &self.ix[self.b_slots_at[b]] if n else NULL
        cdef double* values = <double*>self.b_values[b]
        cdef double v, start
        cdef int status
        for j in range(n):
            v = source[index[j]]
            if not (self.known[slots[j]] and self.last[slots[j]] == v):
                break
        else:
            return 0
        for j in range(n):
            values[j] = source[index[j]]
        start = now()
        status = (<SetReal>self.set_fn[s])(
            <void*>self.component[s], <unsigned int*>self.b_vrs[b], n, values
        )
        self.seconds[s, SET] += now() - start
        self.calls[s, SET] += 1
        if status > FMI2_WARNING:
            self.error = (s, SET, status, 0.0, 0.0, 0)
            return FAILED
        for j in range(n):
            slot = slots[j]
            self.known[slot] = 1
            self.last[slot] = values[j]
        for j in range(self.b_stale_n[b]):
            self.fresh[self.ix[self.b_stale_at[b] + j]] = 0
        return 0

    cdef int get_real(self, int b) except -2:
        """`Slave.get_real` of buffer b: the values are in its array afterwards."""
        cdef int s
        cdef double start
        cdef int status
        if self.fresh[b]:
            return 0
        s = self.b_slave[b]
        start = now()
        status = (<GetReal>self.get_fn[s])(
            <void*>self.component[s], <unsigned int*>self.b_vrs[b], self.b_size[b],
            <double*>self.b_values[b]
        )
        self.seconds[s, GET] += now() - start
        self.calls[s, GET] += 1
        if status > FMI2_WARNING:
            self.error = (s, GET, status, 0.0, 0.0, 0)
            return FAILED
        self.fresh[b] = 1
        return 0

    cdef int do_step(self, int s, double t, double h) except -2:
        """`Slave.do_step` with one step per master step (substeps == 1)."""
        cdef int j, status
        cdef double start
        self.slave_time[s] = t
        for j in range(self.slave_buffers_n[s]):
            self.fresh[self.ix[self.slave_buffers_at[s] + j]] = 0
        errors = self.slaves[s]._errors_logged
        start = now()
        status = (<DoStep>self.step_fn[s])(<void*>self.component[s], t, h, 1)
        self.seconds[s, STEP] += now() - start
        self.calls[s, STEP] += 1
        if status > FMI2_WARNING:
            self.error = (s, STEP, status, t, h, errors)
            return FAILED
        self.slave_time[s] = t + h
        return 0

    # -- CommunicationPoint.execute / solve_loop ---------------------------------------------

    cdef int execute(self, int at, int n) except -2:
        """`CommunicationPoint.execute` of the operations at..at+n."""
        cdef int o, kind, b, j, m
        cdef int* index
        cdef double* values
        cdef double* y = &self.y[0] if self.y.shape[0] else NULL
        for o in range(at, at + n):
            kind, b, m = self.op_kind[o], self.op_arg[o], self.op_n[o]
            index = &self.ix[self.op_at[o]]
            if kind == OP_SET:
                if self.set_real(b, y, index) == FAILED:
                    return FAILED
            elif kind == OP_GET:
                if self.get_real(b) == FAILED:
                    return FAILED
                values = <double*>self.b_values[b]
                for j in range(m):  # (position, source index) pairs
                    y[index[2 * j + 1]] = values[index[2 * j]]
            elif self.solve_loop(b) == FAILED:
                return FAILED
        return 0

    cdef int evaluate(self, int k, double x, double* fx) except -2:
        """`evaluate` of `CommunicationPoint.solve_loop`: torn inputs := x, run the loop, read."""
        cdef int j
        for j in range(self.loop_sets_n[k]):
            if self.set_real(self.ix[self.loop_sets_at[k] + j], &x, &self.zeros[0]) == FAILED:
                return FAILED
        if self.execute(self.loop_ops_at[k], self.loop_ops_n[k]) == FAILED:
            return FAILED
        fx[0] = self.y[self.loop_src[k]]
        return 0

    cdef int solve_loop(self, int k) except -2:
        """`CommunicationPoint.solve_loop` on one torn connection: Newton and fixed point
        from the values held over the step, "none" from the sources' current values (one
        evaluation)."""
        cdef double x, fx, error
        cdef int iterations = 0, evaluations = 1
        if self.solver == NONE:  # loops.single_pass
            x = self.y[self.loop_src[k]]
            if self.evaluate(k, x, &fx) == FAILED:
                return FAILED
        else:
            x = self.used[self.loop_conn[k]]
            if self.evaluate(k, x, &fx) == FAILED:
                return FAILED
            if self.solver == NEWTON:
                if self.newton(k, &x, &fx, &iterations, &evaluations) == FAILED:
                    return FAILED
            elif self.fixed_point(k, &x, &fx, &iterations, &evaluations) == FAILED:
                return FAILED
        self.counters[LOOP_SOLVES] += 1
        self.counters[LOOP_ITERATIONS] += iterations
        self.counters[LOOP_EVALUATIONS] += evaluations
        if iterations > self.counters[MAX_LOOP_ITERATIONS]:
            self.counters[MAX_LOOP_ITERATIONS] = iterations
        if self.solver != NONE:
            error = scaled_error(fx - x, x, self.rtol, self.atol)
            if not error <= 1.0:
                self.on_loop(k, error, iterations, x, fx, self.t)
        return 0

    cdef int newton(
        self, int k, double* x_io, double* fx_io, int* iterations, int* evaluations
    ) except -2:
        """`loops._newton_scalar` from x, F(x), operation for operation; leaves the last
        point and its value in x_io, fx_io and the updated inverse Jacobian in `inverse`."""
        cdef double x = x_io[0], fx = fx_io[0]
        cdef double fj, r, error, H, J, delta, x_new, r_new, error_new
        cdef double step, h_change, denominator
        cdef bint has_H = self.has_inverse[k]
        r = fx - x
        error = scaled_error(r, x, self.rtol, self.atol)
        H = self.inverse[k]
        while error > 1.0 and iterations[0] < self.max_iterations:
            if not has_H:  # finite_difference_jacobian on n = 1, then its inverse
                delta = self.fd_step * py_max(fabs(x), 1.0)
                if self.evaluate(k, x + delta, &fj) == FAILED:
                    return FAILED
                evaluations[0] += 1
                J = (fj - fx) / delta - 1.0
                H = 0.0 if J == 0.0 else 1.0 / J  # pinv of a singular 1 x 1 is 0
                has_H = True
            x_new = x - H * r
            if self.evaluate(k, x_new, &fx) == FAILED:
                return FAILED
            evaluations[0] += 1
            iterations[0] += 1
            r_new = fx - x_new
            error_new = scaled_error(r_new, x_new, self.rtol, self.atol)
            if error_new > 0.5 * error:
                has_H = False
            else:  # Broyden's update on 1 x 1: the secant slope
                step = x_new - x
                h_change = H * (r_new - r)
                denominator = step * h_change
                if denominator != 0.0:
                    H = H + (step - h_change) / denominator * (step * H)
            x, r, error = x_new, r_new, error_new
        self.inverse[k] = H
        self.has_inverse[k] = has_H
        x_io[0], fx_io[0] = x, fx
        return 0

    cdef int fixed_point(
        self, int k, double* x_io, double* fx_io, int* iterations, int* evaluations
    ) except -2:
        """`loops.fixed_point` (Aitken) on one variable from x, F(x). Its `_dot` of one pair
        is sum() of one product: 0 + a·b, which turns -0.0 into 0.0; so here."""
        cdef double x = x_io[0], fx = fx_io[0]
        cdef double r, error, omega = 1.0, x_new, r_new, dr, denominator
        r = fx - x
        error = scaled_error(r, x, self.rtol, self.atol)
        while error > 1.0 and iterations[0] < self.max_iterations:
            x_new = x + omega * r
            if self.evaluate(k, x_new, &fx) == FAILED:
                return FAILED
            evaluations[0] += 1
            iterations[0] += 1
            r_new = fx - x_new
            dr = r_new - r
            denominator = 0.0 + dr * dr
            if denominator > 0.0:
                omega = -omega * (0.0 + r * dr) / denominator
            x, r = x_new, r_new
            error = scaled_error(r, x, self.rtol, self.atol)
        x_io[0], fx_io[0] = x, fx
        return 0

    # -- CommunicationStep.step ------------------------------------------------------------

    cdef int step(self, double t, double t_new) except -2:
        """`CommunicationStep.step` without strong coupling and input tables (`predict`,
        `run_pass`, the communication point from the held inputs)."""
        cdef double h = t_new - t
        cdef double factor
        cdef int i, g, wi, j, s, b, n
        cdef int nsrc = self.y.shape[0]
        cdef double* values
        cdef int* out
        cdef int* inputs
        for i in range(nsrc):
            self.y0[i] = self.y[i]
        if self.extrapolation == 0 or not self.has_prev:  # predict
            for i in range(nsrc):
                self.held[i] = self.y[i]
        else:
            factor = 0.5 * h / (self.t - self.t_prev)
            for i in range(nsrc):
                self.held[i] = self.y[i] + (self.y[i] - self.y_prev[i]) * factor
        for i in range(nsrc):  # run_pass: y_end = list(y0)
            self.y_end[i] = self.y0[i]
        for g in range(self.nstages):
            for wi in range(self.stage_at[g], self.stage_at[g] + self.stage_n[g]):
                b = self.w_in_buf[wi]
                if b >= 0:
                    n = self.w_in_n[wi]
                    inputs = &self.ix[self.w_in_at[wi]]  # n source, then n connection indices
                    for j in range(n):  # used[in_conn] = held[in_src]
                        self.used[inputs[n + j]] = self.held[inputs[j]]
                    if self.set_real(b, &self.held[0], &self.ix[self.w_in_at[wi]]) == FAILED:
                        return FAILED
            for wi in range(self.stage_at[g], self.stage_at[g] + self.stage_n[g]):
                s = self.w_slave[wi]
                if self.do_step(s, t, h) == FAILED:
                    return FAILED
                b = self.w_read_buf[wi]
                if b >= 0:
                    if self.get_real(b) == FAILED:
                        return FAILED
                    values = <double*>self.b_values[b]
                    out = &self.ix[self.w_out_at[wi]]
                    for j in range(self.w_out_n[wi]):
                        self.y_end[out[j]] = values[j]
            if self.nstages > 1:
                for wi in range(self.stage_at[g], self.stage_at[g] + self.stage_n[g]):
                    out = &self.ix[self.w_out_at[wi]]
                    for j in range(self.w_out_n[wi]):
                        i = out[j]
                        if self.midpoint:
                            self.held[i] = 0.5 * (self.y0[i] + self.y_end[i])
                        else:
                            self.held[i] = self.y_end[i]
        self.t = t_new
        for i in range(nsrc):
            self.y[i] = self.y_end[i]
        if self.execute(self.main_at, self.main_n) == FAILED:
            return FAILED
        self.t_prev = t
        for i in range(nsrc):
            self.y_prev[i] = self.y0[i]
        self.has_prev = True
        return 0

    cdef int record(self, double* row) except -2:
        """`Recording.read_record` into row."""
        cdef int e, j, b, column = 0
        cdef double* values
        for e in range(self.rec_buf.shape[0]):
            b = self.rec_buf[e]
            if self.get_real(b) == FAILED:
                return FAILED
            values = <double*>self.b_values[b]
            for j in range(self.rec_n[e]):
                row[column] = values[self.ix[self.rec_at[e] + j]]
                column += 1
        return 0

    # -- FixedStepping.advance -------------------------------------------------------------

    def advance(
        self, double stop_time, progress, on_loop, double[::1] times, double[:, ::1] rows
    ):
        """Steps to `stop_time` as `FixedStepping.advance`; accepted points go to times/rows.

        Returns DONE, OFF_GRID, FMI_ERROR or FULL; `written` rows of times/rows are filled.
        """
        cdef double h = self.h
        cdef double snap = 1e-9 * h
        cdef double grid, t_new
        cdef bint on_grid
        cdef int m = 0
        if rows.shape[0] < times.shape[0] or rows.shape[1] != self.width:
            raise ValueError(  # record() writes `width` doubles per row, unchecked
                f"rows {rows.shape[0]}x{rows.shape[1]}: need >= {times.shape[0]}x{self.width}"
            )
        self.on_loop = on_loop
        self.error = None
        self.written = 0
        while stop_time - self.t > snap:
            if m == times.shape[0]:
                return FULL
            grid = self.start_time + self.k * h
            on_grid = grid - stop_time <= snap
            if not on_grid and self.fixed_grid:
                return OFF_GRID
            t_new = stop_time if fabs(grid - stop_time) <= snap or not on_grid else grid
            if self.step(self.t, t_new) == FAILED:
                return FMI_ERROR
            if on_grid:
                self.k += 1
            self.counters[STEPS] += 1  # _accept
            # recording nothing (rows of width 0): no row to point into
            if self.record(&rows[m, 0] if rows.shape[1] else NULL) == FAILED:
                return FMI_ERROR
            times[m] = self.t
            m += 1
            self.written = m
            if progress is not None:
                progress(self.t, stop_time)
            PyErr_CheckSignals()
        return DONE
