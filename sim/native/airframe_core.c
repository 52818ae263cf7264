/* The simulator's hot path in C: the same code as sim/airframe_core.py's PyAirframeCore
 * (read that file first: it is the reference and documents units and frames). Each
 * expression below performs the same double operations in the same order as its Python
 * twin, so both give the same flight bit for bit; keep it that way when changing either
 * (tests/sim/test_native_core.py checks it). Built by sim/native/__init__.py with
 * -ffp-contract=off (no fused multiply-add, which would change rounding).
 *
 * MuJoCo is reached through pointers the Python bindings hand over (mjModel*, mjData*,
 * the qpos/qvel/ctrl arrays and mj_step from libmujoco), so this file links against
 * nothing; it includes the wheel's mjmodel.h only to reach opt.disableflags. The object
 * keeps references to the Python model and data so the memory outlives it.
 *
 * One thing here has no Python twin: contact culling. Before each mj_step, when the drone's
 * bounding sphere is clear of every static collider, the step runs with contacts disabled.
 * No contact can be found then, so the step is the same bit for bit (the identity test
 * flies the C core with culling against the Python reference without it); it saves
 * MuJoCo's collision pass, ~20% of a step in the open.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <mujoco/mjmodel.h>  /* the wheel's own header: only for opt.disableflags (contact culling) */

#define CULL_MAX 64

typedef void (*mj_step_fn)(const void *m, void *d);

typedef struct {
    PyObject_HEAD
    PyObject *model, *data;        /* kept alive */
    const void *m; void *d; mj_step_fn mj_step;
    double *qpos, *qvel, *ctrl;
    /* physics */
    double t, dt, half_dt, lin, quad;
    double tmax, vref, k, cmt, avionics, voltage;
    /* contact culling: the drone's bounding sphere (m) against planes and boxes */
    int cull, n_planes, n_boxes;
    double cull_radius;
    double planes[CULL_MAX][4];          /* unit normal n, offset: n.p - offset = distance */
    double boxes[CULL_MAX][15];          /* centre(3), rotation row-major(9), half sizes(3) */
    long long culled_steps;
    long long steps;
    double motor[4];
    /* rate loop: gains, then state */
    double kp_att, max_rate, kp, ki, kd, kp_yaw, ki_yaw, lim, idle;
    double ii[3], prev_p, prev_q;
    int has_prev;
    /* FC loop: config, input, state (the Python FC reads and writes these as attributes) */
    double dt0, fs_timeout, fs_disarm_after, fs_throttle;
    int fs_cut, require_low_first;
    PyObject *fc_queue, *fc_on_input;
    int armed, failsafe, flag_failsafe, switch_seen_low;
    long long failsafe_events;
    double failsafe_since, last_valid_t, fc_last_t;
    int has_failsafe_since, has_last_valid_t, has_fc_last_t;
    double roll_sp, pitch_sp, yaw_rate_sp, throttle;
    /* the FC's SBUS intake for the common case (sim/flight_controller.py "wire"): a lone, whole,
     * valid 25-byte chunk while the Python parser is locked with nothing buffered is decoded
     * here, as SbusParser.feed and FlightController._on_frame would; anything else goes to the
     * Python path (on_input), which first folds what C took into the parser (wire_take) */
    PyObject *fc_popleft;          /* the input queue's popleft */
    int wire_on, parser_idle;
    int arm_ch, ch_roll, ch_pitch, ch_thr, ch_yaw;
    double arm_thr_us, disarm_thr_us, thr_arm_max_us, max_angle, max_yaw_rate, byte_time_s;
    long long wire_frames;         /* frames taken in C since the last wire_take() */
    double wire_last_end_t;        /* s, the parser's estimate of the last byte's arrival */
    int wire_slots;                /* SBUS2 telemetry slots that may follow the last frame */
    PyObject *wire_last_raw;       /* bytes of the last frame taken in C, or NULL */
} Core;

static void core_reset_fc(Core *self);

static int as_doubles(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, double *out, const char *fn) {
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", fn, want, nargs);
        return -1;
    }
    for (Py_ssize_t i = 0; i < nargs; i++) {
        out[i] = PyFloat_AsDouble(args[i]);
        if (out[i] == -1.0 && PyErr_Occurred()) return -1;
    }
    return 0;
}

/* exactly n floats from a sequence into out (out untouched on error) */
static int seq_as_doubles(PyObject *seq, Py_ssize_t n, double *out, const char *what) {
    PyObject *fast = PySequence_Fast(seq, what);
    if (!fast) return -1;
    if (PySequence_Fast_GET_SIZE(fast) != n) {
        Py_DECREF(fast);
        PyErr_Format(PyExc_ValueError, "%s: exactly %zd values needed", what, n);
        return -1;
    }
    double v[16];
    for (Py_ssize_t i = 0; i < n; i++) {
        v[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fast, i));
        if (v[i] == -1.0 && PyErr_Occurred()) { Py_DECREF(fast); return -1; }
    }
    Py_DECREF(fast);
    for (Py_ssize_t i = 0; i < n; i++) out[i] = v[i];
    return 0;
}

static void *as_pointer(PyObject *o, const char *what) {
    void *p = PyLong_AsVoidPtr(o);
    if (p == NULL && !PyErr_Occurred())
        PyErr_Format(PyExc_ValueError, "%s is a null pointer", what);
    return p;
}

/* Core(model, data, model_ptr, data_ptr, qpos_ptr, qvel_ptr, ctrl_ptr, mj_step_ptr, timestep) */
static int Core_init(Core *self, PyObject *args, PyObject *kw) {
    PyObject *model, *data, *pm, *pd, *pqpos, *pqvel, *pctrl, *pstep;
    double dt;
    if (!PyArg_ParseTuple(args, "OOOOOOOOd", &model, &data, &pm, &pd, &pqpos, &pqvel, &pctrl, &pstep, &dt))
        return -1;
    if (!(dt > 0)) { PyErr_SetString(PyExc_ValueError, "timestep must be positive"); return -1; }
    self->m = as_pointer(pm, "mjModel"); if (!self->m) return -1;
    self->d = as_pointer(pd, "mjData"); if (!self->d) return -1;
    self->qpos = as_pointer(pqpos, "qpos"); if (!self->qpos) return -1;
    self->qvel = as_pointer(pqvel, "qvel"); if (!self->qvel) return -1;
    self->ctrl = as_pointer(pctrl, "ctrl"); if (!self->ctrl) return -1;
    self->mj_step = (mj_step_fn)as_pointer(pstep, "mj_step"); if (!self->mj_step) return -1;
    Py_INCREF(model); Py_XSETREF(self->model, model);
    Py_INCREF(data); Py_XSETREF(self->data, data);
    self->dt = dt; self->half_dt = 0.5 * dt;
    self->t = 0.0; self->steps = 0;
    for (int i = 0; i < 4; i++) self->motor[i] = 0.0;
    self->lin = self->quad = 0.0;
    self->tmax = self->vref = 1.0; self->k = self->cmt = self->avionics = 0.0; self->voltage = 1.0;
    self->cull = self->n_planes = self->n_boxes = 0; self->cull_radius = 0.0; self->culled_steps = 0;
    self->kp_att = self->max_rate = self->kp = self->ki = self->kd = 0.0;
    self->kp_yaw = self->ki_yaw = self->lim = self->idle = 0.0;
    self->ii[0] = self->ii[1] = self->ii[2] = 0.0;
    self->has_prev = 0;
    self->dt0 = 0.002; self->fs_timeout = 0.2; self->fs_cut = 0; self->fs_disarm_after = 10.0;
    self->fs_throttle = 0.0; self->require_low_first = 1;
    Py_CLEAR(self->fc_queue);
    Py_CLEAR(self->fc_on_input);
    Py_CLEAR(self->fc_popleft);
    Py_CLEAR(self->wire_last_raw);
    self->wire_on = self->parser_idle = 0;
    self->wire_frames = 0; self->wire_last_end_t = 0.0; self->wire_slots = 0;
    self->arm_ch = 4; self->ch_roll = 0; self->ch_pitch = 1; self->ch_thr = 2; self->ch_yaw = 3;
    self->arm_thr_us = 1800.0; self->disarm_thr_us = 1200.0; self->thr_arm_max_us = 1050.0;
    self->max_angle = self->max_yaw_rate = 0.0; self->byte_time_s = 120e-6;
    core_reset_fc(self);
    return 0;
}

static int Core_traverse(Core *self, visitproc visit, void *arg) {
    Py_VISIT(self->model);
    Py_VISIT(self->data);
    Py_VISIT(self->fc_queue);
    Py_VISIT(self->fc_on_input);
    Py_VISIT(self->fc_popleft);
    Py_VISIT(self->wire_last_raw);
    return 0;
}

static int Core_clear(Core *self) {
    Py_CLEAR(self->fc_queue);
    Py_CLEAR(self->fc_on_input);
    Py_CLEAR(self->fc_popleft);
    Py_CLEAR(self->wire_last_raw);
    Py_CLEAR(self->model);
    Py_CLEAR(self->data);
    return 0;
}

static void Core_dealloc(Core *self) {
    PyObject_GC_UnTrack(self);
    Core_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* --- motors and physics ------------------------------------------------------------- */

static PyObject *Core_get_motor(Core *self, PyObject *unused) {
    return Py_BuildValue("[dddd]", self->motor[0], self->motor[1], self->motor[2], self->motor[3]);
}

static PyObject *Core_set_motor(Core *self, PyObject *seq) {
    if (seq_as_doubles(seq, 4, self->motor, "set_motor() takes the 4 motor commands") < 0) return NULL;
    Py_RETURN_NONE;
}

static void core_set_voltage(Core *self, double v) {
    self->voltage = v;
    double r = v / self->vref;
    double s = self->tmax * r * r;
    self->lin = s * (1.0 - self->k);
    self->quad = s * self->k;
}

static double core_current_a(const Core *self) {
    double tmax = self->tmax, total = 0.0;
    for (int i = 0; i < 4; i++) {
        double f = self->ctrl[i] / tmax;
        if (f > 0) total += f * sqrt(f);
    }
    return self->avionics + self->cmt * 0.25 * total;
}

static PyObject *Core_configure_motors(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    double a[5];
    if (as_doubles(args, nargs, 5, a, "configure_motors") < 0) return NULL;
    if (!(a[0] > 0) || !(a[1] > 0)) {
        PyErr_SetString(PyExc_ValueError, "thrust_max_n and voltage_ref_v must be positive");
        return NULL;
    }
    self->tmax = a[0]; self->vref = a[1]; self->k = a[2]; self->cmt = a[3]; self->avionics = a[4];
    core_set_voltage(self, self->vref);
    Py_RETURN_NONE;
}

static PyObject *Core_set_voltage(Core *self, PyObject *v_obj) {
    double v = PyFloat_AsDouble(v_obj);
    if (v == -1.0 && PyErr_Occurred()) return NULL;
    core_set_voltage(self, v);
    Py_RETURN_NONE;
}

static PyObject *Core_current_a(Core *self, PyObject *unused) {
    return PyFloat_FromDouble(core_current_a(self));
}

/* is the drone's bounding sphere, at qpos[0:3], clear of every static collider? */
static int core_clear_of_colliders(const Core *self) {
    const double *p = self->qpos, r = self->cull_radius;
    for (int i = 0; i < self->n_planes; i++) {
        const double *pl = self->planes[i];
        if (pl[0] * p[0] + pl[1] * p[1] + pl[2] * p[2] - pl[3] <= r) return 0;
    }
    for (int i = 0; i < self->n_boxes; i++) {
        const double *b = self->boxes[i], *R = b + 3, *h = b + 12;
        double dx = p[0] - b[0], dy = p[1] - b[1], dz = p[2] - b[2], out2 = 0.0;
        for (int a = 0; a < 3; a++) {  /* the point in the box frame: R^T (p - c) */
            double l = R[a] * dx + R[3 + a] * dy + R[6 + a] * dz;
            double q = fabs(l) - h[a];
            if (q > 0) out2 += q * q;
        }
        if (out2 <= r * r) return 0;  /* inside or within r of the box */
    }
    return 1;
}

static PyObject *Core_configure_contact_culling(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    /* (radius, planes, boxes): planes rows (nx, ny, nz, offset), boxes rows of 15; radius <= 0: off */
    if (nargs != 3) { PyErr_SetString(PyExc_TypeError, "configure_contact_culling() takes 3 arguments"); return NULL; }
    double r = PyFloat_AsDouble(args[0]);
    if (r == -1.0 && PyErr_Occurred()) return NULL;
    PyObject *sets[2] = {args[1], args[2]};
    int widths[2] = {4, 15}, counts[2] = {0, 0};
    for (int k = 0; k < 2; k++) {
        PyObject *rows = PySequence_Fast(sets[k], "planes and boxes must be sequences of rows");
        if (!rows) return NULL;
        Py_ssize_t n = PySequence_Fast_GET_SIZE(rows);
        if (n > CULL_MAX) { Py_DECREF(rows); PyErr_Format(PyExc_ValueError, "at most %d planes and boxes", CULL_MAX); return NULL; }
        for (Py_ssize_t i = 0; i < n; i++) {
            PyObject *row = PySequence_Fast(PySequence_Fast_GET_ITEM(rows, i), "a plane or box must be a sequence");
            if (!row) { Py_DECREF(rows); return NULL; }
            if (PySequence_Fast_GET_SIZE(row) != widths[k]) {
                Py_DECREF(row); Py_DECREF(rows);
                PyErr_Format(PyExc_ValueError, "a %s row needs %d numbers", k ? "box" : "plane", widths[k]);
                return NULL;
            }
            for (int j = 0; j < widths[k]; j++) {
                double v = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(row, j));
                if (k) self->boxes[i][j] = v; else self->planes[i][j] = v;
            }
            Py_DECREF(row);
            if (PyErr_Occurred()) { Py_DECREF(rows); return NULL; }
        }
        counts[k] = (int)n;
        Py_DECREF(rows);
    }
    self->n_planes = counts[0]; self->n_boxes = counts[1];
    self->cull_radius = r;
    self->cull = r > 0;
    Py_RETURN_NONE;
}

static PyObject *Core_physics_step(Core *self, PyObject *now_obj) {
    double now = PyFloat_AsDouble(now_obj);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    double t = self->t, half = self->half_dt;
    if (now <= t + half) Py_RETURN_NONE;
    double lin = self->lin, quad = self->quad, *u = self->motor, *ctrl = self->ctrl;
    ctrl[0] = lin * u[0] + quad * u[0] * u[0];
    ctrl[1] = lin * u[1] + quad * u[1] * u[1];
    ctrl[2] = lin * u[2] + quad * u[2] * u[2];
    ctrl[3] = lin * u[3] + quad * u[3] * u[3];
    double dt = self->dt;
    t += dt;
    long long n = 1;
    while (now > t + half) { t += dt; n++; }
    for (long long k = 0; k < n; k++) {
        if (self->cull && core_clear_of_colliders(self)) {
            mjModel *mm = (mjModel *)self->m;
            int flags = mm->opt.disableflags;
            mm->opt.disableflags = flags | mjDSBL_CONTACT;
            self->mj_step(self->m, self->d);
            mm->opt.disableflags = flags;
            self->culled_steps++;
        } else {
            self->mj_step(self->m, self->d);
        }
    }
    self->steps += n;
    self->t = t;
    Py_RETURN_NONE;
}

/* --- the flight controller's rate loop ---------------------------------------------- */

static PyObject *Core_reset_rate_loop(Core *self, PyObject *unused) {
    self->ii[0] = self->ii[1] = self->ii[2] = 0.0;
    self->has_prev = 0;
    Py_RETURN_NONE;
}

static PyObject *Core_reset_integrators(Core *self, PyObject *unused) {
    self->ii[0] = self->ii[1] = self->ii[2] = 0.0;
    Py_RETURN_NONE;
}

static PyObject *Core_configure_rate_loop(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    double g[9];
    if (as_doubles(args, nargs, 9, g, "configure_rate_loop") < 0) return NULL;
    self->kp_att = g[0]; self->max_rate = g[1]; self->kp = g[2]; self->ki = g[3]; self->kd = g[4];
    self->kp_yaw = g[5]; self->ki_yaw = g[6]; self->lim = g[7]; self->idle = g[8];
    return Core_reset_rate_loop(self, NULL);
}

static inline double clamp_idle_1(double m, double idle) {
    return m < idle ? idle : (m > 1.0 ? 1.0 : m);
}

static void core_rate_loop(Core *self, double dt, double roll_sp, double pitch_sp, double yaw_rate_sp, double thr) {
    const double *qp = self->qpos, *qv = self->qvel;
    double w = qp[3], x = qp[4], y = qp[5], z = qp[6];
    double p = qv[3], q = qv[4], r = qv[5];
    double roll = atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y));
    double s = 2.0 * (w * y - z * x);
    double pitch = asin(s > 1.0 ? 1.0 : (s < -1.0 ? -1.0 : s));

    double mr = self->max_rate, kp_att = self->kp_att;
    double p_sp = kp_att * (roll_sp - roll);
    double q_sp = kp_att * (pitch_sp - pitch);
    p_sp = p_sp > mr ? mr : (p_sp < -mr ? -mr : p_sp);
    q_sp = q_sp > mr ? mr : (q_sp < -mr ? -mr : q_sp);
    double ep = p_sp - p, eq = q_sp - q, er = yaw_rate_sp - r;

    double *ii = self->ii;
    if (thr > 0.05) {  /* no wind-up on the ground */
        double lim = self->lim, nlim = -lim, ki = self->ki, v;
        v = ii[0] + ki * ep * dt;
        v = v > nlim ? v : nlim;
        ii[0] = v < lim ? v : lim;
        v = ii[1] + ki * eq * dt;
        v = v > nlim ? v : nlim;
        ii[1] = v < lim ? v : lim;
        v = ii[2] + self->ki_yaw * er * dt;
        v = v > nlim ? v : nlim;
        ii[2] = v < lim ? v : lim;
    }
    double dp, dq;
    if (!self->has_prev || dt <= 0) {
        dp = dq = 0.0;
    } else {
        dp = (p - self->prev_p) / dt;
        dq = (q - self->prev_q) / dt;
    }
    self->prev_p = p; self->prev_q = q; self->has_prev = 1;
    double kp = self->kp, kd = self->kd;
    double ur = kp * ep + ii[0] - kd * dp;
    double up = kp * eq + ii[1] - kd * dq;
    double uy = self->kp_yaw * er + ii[2];

    double m1 = thr - ur - up - uy;
    double m2 = thr + ur + up - uy;
    double m3 = thr + ur - up + uy;
    double m4 = thr - ur + up + uy;
    double hi = m1;
    if (m2 > hi) hi = m2;
    if (m3 > hi) hi = m3;
    if (m4 > hi) hi = m4;
    if (hi > 1.0) {
        double d = hi - 1.0;
        m1 -= d; m2 -= d; m3 -= d; m4 -= d;
    }
    double idle = self->idle, *out = self->motor;
    out[0] = clamp_idle_1(m1, idle);
    out[1] = clamp_idle_1(m2, idle);
    out[2] = clamp_idle_1(m3, idle);
    out[3] = clamp_idle_1(m4, idle);
}

static PyObject *Core_rate_loop(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    double a[5];
    if (as_doubles(args, nargs, 5, a, "rate_loop") < 0) return NULL;
    core_rate_loop(self, a[0], a[1], a[2], a[3], a[4]);
    Py_RETURN_NONE;
}

/* --- the flight controller's loop --------------------------------------------------- */

static void core_fc_disarm(Core *self) {
    self->armed = 0;
    if (self->require_low_first) self->switch_seen_low = 0;
    for (int i = 0; i < 4; i++) self->motor[i] = 0.0;
}

static void core_reset_fc(Core *self) {
    self->armed = self->failsafe = self->flag_failsafe = 0;
    self->has_failsafe_since = self->has_last_valid_t = self->has_fc_last_t = 0;
    self->failsafe_since = self->last_valid_t = self->fc_last_t = 0.0;
    self->failsafe_events = 0;
    self->switch_seen_low = !self->require_low_first;
    self->roll_sp = self->pitch_sp = self->yaw_rate_sp = self->throttle = 0.0;
    self->ii[0] = self->ii[1] = self->ii[2] = 0.0;
    self->has_prev = 0;
    for (int i = 0; i < 4; i++) self->motor[i] = 0.0;
}

static PyObject *Core_configure_fc(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 6) {
        PyErr_Format(PyExc_TypeError, "configure_fc() takes 6 arguments (%zd given)", nargs);
        return NULL;
    }
    double rate = PyFloat_AsDouble(args[0]), timeout = PyFloat_AsDouble(args[1]);
    int cut = PyObject_IsTrue(args[2]);
    double after = PyFloat_AsDouble(args[3]), thr = PyFloat_AsDouble(args[4]);
    int low_first = PyObject_IsTrue(args[5]);
    if (PyErr_Occurred()) return NULL;
    if (!(rate > 0)) { PyErr_SetString(PyExc_ValueError, "rate_hz must be positive"); return NULL; }
    self->dt0 = 1.0 / rate;
    self->fs_timeout = timeout; self->fs_cut = cut; self->fs_disarm_after = after; self->fs_throttle = thr;
    self->require_low_first = low_first;
    core_reset_fc(self);
    Py_RETURN_NONE;
}

static PyObject *Core_reset_fc(Core *self, PyObject *unused) {
    core_reset_fc(self);
    Py_RETURN_NONE;
}

static PyObject *Core_fc_disarm(Core *self, PyObject *unused) {
    core_fc_disarm(self);
    Py_RETURN_NONE;
}

static PyObject *Core_set_fc_input(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 2) {
        PyErr_Format(PyExc_TypeError, "set_fc_input() takes 2 arguments (%zd given)", nargs);
        return NULL;
    }
    PyObject *q = args[0] == Py_None ? NULL : args[0], *cb = args[1] == Py_None ? NULL : args[1];
    if (q && !PySequence_Check(q)) { PyErr_SetString(PyExc_TypeError, "the input queue must be a sequence (a deque)"); return NULL; }
    if (q && !cb) { PyErr_SetString(PyExc_ValueError, "an input queue needs its on_input callback"); return NULL; }
    if (cb && !PyCallable_Check(cb)) { PyErr_SetString(PyExc_TypeError, "on_input must be callable"); return NULL; }
    PyObject *popleft = NULL;
    if (q && PyObject_HasAttrString(q, "popleft")) {
        popleft = PyObject_GetAttrString(q, "popleft");
        if (!popleft) return NULL;
    }
    Py_XINCREF(q); Py_XSETREF(self->fc_queue, q);
    Py_XINCREF(cb); Py_XSETREF(self->fc_on_input, cb);
    Py_XSETREF(self->fc_popleft, popleft);
    Py_RETURN_NONE;
}

/* is the queue's first entry, (available_t, ...), due at now? -1 on error */
static int queue_head_due(PyObject *q, double now) {
    Py_ssize_t n = PySequence_Size(q);
    if (n < 0) return -1;
    if (n == 0) return 0;
    PyObject *head = PySequence_GetItem(q, 0);
    if (!head) return -1;
    PyObject *t = PySequence_GetItem(head, 0);
    Py_DECREF(head);
    if (!t) return -1;
    double at = PyFloat_AsDouble(t);
    Py_DECREF(t);
    if (at == -1.0 && PyErr_Occurred()) return -1;
    return at <= now;
}

/* SBUS (pilot/rc/sbus.py): header, footer (0x00 or SBUS2) and the reserved flag bits */
static inline int sbus_footer_is_sbus2(unsigned char f) { return f == 0x04 || f == 0x14 || f == 0x24 || f == 0x34; }
static inline int sbus_valid(const unsigned char *b) {
    return b[0] == 0x0F && (b[24] == 0x00 || sbus_footer_is_sbus2(b[24])) && !(b[23] & 0xF0);
}

static inline double clip1(double v) { return v > 1.0 ? 1.0 : (v < -1.0 ? -1.0 : v); }

/* FlightController._on_frame for a decoded frame: channels us, the failsafe flag, t (s) */
static void core_on_frame(Core *self, const double *ch, int failsafe_flag, double t) {
    self->flag_failsafe = failsafe_flag;
    if (failsafe_flag) return;  /* a "hold" receiver's failsafe frame: its values are not pilot input */
    self->last_valid_t = t; self->has_last_valid_t = 1;
    double aux = ch[self->arm_ch], thr_us = ch[self->ch_thr];
    if (aux < self->disarm_thr_us) {
        if (self->armed) core_fc_disarm(self);
        self->switch_seen_low = 1;
    } else if (aux > self->arm_thr_us && !self->armed && self->switch_seen_low && !self->failsafe) {
        if (thr_us < self->thr_arm_max_us) {
            self->armed = 1;
            self->ii[0] = self->ii[1] = self->ii[2] = 0.0;
        }
    }
    if (self->failsafe) {
        self->failsafe = 0;
        self->has_failsafe_since = 0;
    }
    const double k = 1.0 / 512.0;  /* 1 / US_HALF_RANGE */
    self->roll_sp = clip1((ch[self->ch_roll] - 1500.0) * k) * self->max_angle;
    self->pitch_sp = clip1((ch[self->ch_pitch] - 1500.0) * k) * self->max_angle;
    self->yaw_rate_sp = -clip1((ch[self->ch_yaw] - 1500.0) * k) * self->max_yaw_rate;
    self->throttle = 0.5 * (clip1((thr_us - 1500.0) * k) + 1.0);
}

/* The queue's head, if C can take it: a (available_t, first_byte_t, data) entry due at now
 * with data one valid frame. 1: taken (popped and applied), 0: not for C, -1: error. */
static int core_wire_take_head(Core *self, double now) {
    PyObject *head = PySequence_GetItem(self->fc_queue, 0);
    if (!head) return -1;
    int ok = PyTuple_Check(head) && PyTuple_GET_SIZE(head) == 3 && PyBytes_Check(PyTuple_GET_ITEM(head, 2))
             && PyBytes_GET_SIZE(PyTuple_GET_ITEM(head, 2)) == 25;
    if (ok) ok = sbus_valid((const unsigned char *)PyBytes_AS_STRING(PyTuple_GET_ITEM(head, 2)));
    double t = now;
    if (ok) {
        PyObject *first = PyTuple_GET_ITEM(head, 1);
        if (first != Py_None) {
            if (!PyFloat_Check(first)) ok = 0;
            else t = PyFloat_AS_DOUBLE(first);
        }
    }
    if (!ok) { Py_DECREF(head); return 0; }
    PyObject *data = PyTuple_GET_ITEM(head, 2);
    Py_INCREF(data);
    Py_DECREF(head);
    PyObject *popped = PyObject_CallNoArgs(self->fc_popleft);
    if (!popped) { Py_DECREF(data); return -1; }
    Py_DECREF(popped);
    const unsigned char *b = (const unsigned char *)PyBytes_AS_STRING(data);
    /* SbusParser.feed(data, t): a gap before it only ends an empty buffer (nothing to drop) */
    self->wire_last_end_t = t + 24.0 * self->byte_time_s;  /* t + (len(data) - 1) * BYTE_TIME_S */
    self->wire_slots = sbus_footer_is_sbus2(b[24]) ? 8 : 0;
    self->wire_frames++;
    Py_XSETREF(self->wire_last_raw, data);
    /* decode: 16 x 11 bits, least significant first; us = raw * 5/8 + 880 */
    double ch[16];
    unsigned int acc = 0; int bits = 0, byte = 1;
    for (int i = 0; i < 16; i++) {
        while (bits < 11) { acc |= (unsigned int)b[byte++] << bits; bits += 8; }
        ch[i] = (double)(acc & 0x7FF) * 0.625 + 880.0;
        acc >>= 11; bits -= 11;
    }
    core_on_frame(self, ch, (b[23] & 0x08) != 0, t);
    return 1;
}

static PyObject *Core_fc_step(Core *self, PyObject *now_obj) {
    double now = PyFloat_AsDouble(now_obj);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    int call = 0;
    if (self->fc_queue) {
        for (;;) {
            call = queue_head_due(self->fc_queue, now);
            if (call < 0) return NULL;
            if (!call || !self->wire_on || !self->parser_idle || !self->fc_popleft) break;
            int took = core_wire_take_head(self, now);
            if (took < 0) return NULL;
            if (!took) break;  /* the Python path reads this chunk and the rest */
            call = 0;
        }
    } else if (self->fc_on_input) {
        call = 1;
    }
    if (call) {  /* frames decoded here may arm, disarm or set the setpoints */
        PyObject *r = PyObject_CallOneArg(self->fc_on_input, now_obj);
        if (!r) return NULL;
        Py_DECREF(r);
    }
    double dt = self->has_fc_last_t ? now - self->fc_last_t : self->dt0;
    self->fc_last_t = now; self->has_fc_last_t = 1;
    if (self->armed && (!self->has_last_valid_t || now - self->last_valid_t > self->fs_timeout || self->flag_failsafe)) {
        if (!self->failsafe) {
            self->failsafe = 1;
            self->failsafe_since = now; self->has_failsafe_since = 1;
            self->failsafe_events++;
        }
        if (self->fs_cut || now - self->failsafe_since >= self->fs_disarm_after) core_fc_disarm(self);
    }
    if (!self->armed) Py_RETURN_NONE;
    if (self->failsafe)
        core_rate_loop(self, dt, 0.0, 0.0, 0.0, self->fs_throttle);
    else
        core_rate_loop(self, dt, self->roll_sp, self->pitch_sp, self->yaw_rate_sp, self->throttle);
    Py_RETURN_NONE;
}

/* configure_frames(arm_channel, roll, pitch, throttle, yaw, arm_us, disarm_us, throttle_arm_max_us,
 *                  max_angle_rad, max_yaw_rate_rad_s, byte_time_s): what the C intake needs */
static PyObject *Core_configure_frames(Core *self, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 11) {
        PyErr_Format(PyExc_TypeError, "configure_frames() takes 11 arguments (%zd given)", nargs);
        return NULL;
    }
    long idx[5];
    for (int i = 0; i < 5; i++) {
        idx[i] = PyLong_AsLong(args[i]);
        if (idx[i] == -1 && PyErr_Occurred()) return NULL;
        if (idx[i] < 0 || idx[i] > 15) { PyErr_SetString(PyExc_ValueError, "channel indices must be 0..15"); return NULL; }
    }
    double a[6];
    if (as_doubles(args + 5, 6, 6, a, "configure_frames") < 0) return NULL;
    self->arm_ch = (int)idx[0]; self->ch_roll = (int)idx[1]; self->ch_pitch = (int)idx[2];
    self->ch_thr = (int)idx[3]; self->ch_yaw = (int)idx[4];
    self->arm_thr_us = a[0]; self->disarm_thr_us = a[1]; self->thr_arm_max_us = a[2];
    self->max_angle = a[3]; self->max_yaw_rate = a[4]; self->byte_time_s = a[5];
    Py_RETURN_NONE;
}

/* wire_take() -> None, or (frames, last_end_t, slots_left, last_raw) taken in C since the last call */
static PyObject *Core_wire_take(Core *self, PyObject *unused) {
    if (!self->wire_frames) Py_RETURN_NONE;
    PyObject *r = Py_BuildValue("(LdiO)", self->wire_frames, self->wire_last_end_t, self->wire_slots,
                                self->wire_last_raw);
    if (!r) return NULL;
    self->wire_frames = 0;
    Py_CLEAR(self->wire_last_raw);
    return r;
}

/* --- attributes ----------------------------------------------------------------------- */

static PyObject *Core_get_integrators(Core *self, void *c) {
    return Py_BuildValue("(ddd)", self->ii[0], self->ii[1], self->ii[2]);
}

static PyObject *Core_get_t(Core *self, void *c) { return PyFloat_FromDouble(self->t); }
static int Core_set_t(Core *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete t"); return -1; }
    double t = PyFloat_AsDouble(v);
    if (t == -1.0 && PyErr_Occurred()) return -1;
    self->t = t;
    return 0;
}
static PyObject *Core_get_steps(Core *self, void *c) { return PyLong_FromLongLong(self->steps); }
static int Core_set_steps(Core *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete steps"); return -1; }
    long long n = PyLong_AsLongLong(v);
    if (n == -1 && PyErr_Occurred()) return -1;
    self->steps = n;
    return 0;
}
static PyObject *Core_get_dt(Core *self, void *c) { return PyFloat_FromDouble(self->dt); }
static PyObject *Core_get_culled_steps(Core *self, void *c) { return PyLong_FromLongLong(self->culled_steps); }
static PyObject *Core_get_voltage(Core *self, void *c) { return PyFloat_FromDouble(self->voltage); }
static PyObject *Core_get_kind(Core *self, void *c) { return PyUnicode_FromString("native"); }
static PyObject *Core_get_model(Core *self, void *c) { Py_INCREF(self->model); return self->model; }
static PyObject *Core_get_data(Core *self, void *c) { Py_INCREF(self->data); return self->data; }

#define CORE_DOUBLE(name)                                                             \
    static PyObject *Core_get_##name(Core *self, void *c) { return PyFloat_FromDouble(self->name); } \
    static int Core_set_##name(Core *self, PyObject *v, void *c) {                    \
        if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete " #name); return -1; } \
        double x = PyFloat_AsDouble(v);                                               \
        if (x == -1.0 && PyErr_Occurred()) return -1;                                 \
        self->name = x;                                                               \
        return 0;                                                                     \
    }
#define CORE_OPTIONAL(name)  /* a double or None */                                   \
    static PyObject *Core_get_##name(Core *self, void *c) {                           \
        if (!self->has_##name) Py_RETURN_NONE;                                        \
        return PyFloat_FromDouble(self->name);                                        \
    }                                                                                 \
    static int Core_set_##name(Core *self, PyObject *v, void *c) {                    \
        if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete " #name); return -1; } \
        if (v == Py_None) { self->has_##name = 0; return 0; }                         \
        double x = PyFloat_AsDouble(v);                                               \
        if (x == -1.0 && PyErr_Occurred()) return -1;                                 \
        self->name = x; self->has_##name = 1;                                         \
        return 0;                                                                     \
    }
#define CORE_BOOL(name)                                                               \
    static PyObject *Core_get_##name(Core *self, void *c) { return PyBool_FromLong(self->name); } \
    static int Core_set_##name(Core *self, PyObject *v, void *c) {                    \
        if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete " #name); return -1; } \
        int b = PyObject_IsTrue(v);                                                   \
        if (b < 0) return -1;                                                         \
        self->name = b;                                                               \
        return 0;                                                                     \
    }
CORE_DOUBLE(roll_sp)
CORE_DOUBLE(pitch_sp)
CORE_DOUBLE(yaw_rate_sp)
CORE_DOUBLE(throttle)
CORE_OPTIONAL(failsafe_since)
CORE_OPTIONAL(last_valid_t)
CORE_OPTIONAL(fc_last_t)
CORE_BOOL(armed)
CORE_BOOL(failsafe)
CORE_BOOL(flag_failsafe)
CORE_BOOL(switch_seen_low)
CORE_BOOL(wire_on)
CORE_BOOL(parser_idle)

static PyObject *Core_get_failsafe_events(Core *self, void *c) { return PyLong_FromLongLong(self->failsafe_events); }
static int Core_set_failsafe_events(Core *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete failsafe_events"); return -1; }
    long long n = PyLong_AsLongLong(v);
    if (n == -1 && PyErr_Occurred()) return -1;
    self->failsafe_events = n;
    return 0;
}

#define GETSET(name, doc) {#name, (getter)Core_get_##name, (setter)Core_set_##name, doc, NULL}

static PyGetSetDef Core_getset[] = {
    GETSET(roll_sp, "rad"), GETSET(pitch_sp, "rad"), GETSET(yaw_rate_sp, "rad/s, FLU"), GETSET(throttle, "0..1"),
    GETSET(failsafe_since, "s or None"), GETSET(last_valid_t, "s or None"), GETSET(fc_last_t, "s or None"),
    GETSET(armed, "bool"), GETSET(failsafe, "bool"), GETSET(flag_failsafe, "bool"),
    GETSET(switch_seen_low, "bool"), GETSET(failsafe_events, "count"),
    GETSET(wire_on, "bool: lone whole frames on the input queue are decoded in C"),
    GETSET(parser_idle, "bool: the Python parser is locked with nothing buffered (C may take frames)"),
    {"integrators", (getter)Core_get_integrators, NULL, "rate-loop integrators (roll, pitch, yaw)", NULL},
    {"t", (getter)Core_get_t, (setter)Core_set_t, "s, the physics state's time", NULL},
    {"steps", (getter)Core_get_steps, (setter)Core_set_steps, "mj_step calls so far", NULL},
    {"dt", (getter)Core_get_dt, NULL, "s, the physics timestep", NULL},
    {"culled_steps", (getter)Core_get_culled_steps, NULL, "mj_steps run with contacts culled", NULL},
    {"voltage", (getter)Core_get_voltage, NULL, "V, the motor map's battery voltage", NULL},
    {"kind", (getter)Core_get_kind, NULL, "\"native\"", NULL},
    {"model", (getter)Core_get_model, NULL, "the MjModel", NULL},
    {"data", (getter)Core_get_data, NULL, "the MjData", NULL},
    {NULL}
};

static PyMethodDef Core_methods[] = {
    {"get_motor", (PyCFunction)Core_get_motor, METH_NOARGS, "the 4 motor commands (0..1)"},
    {"set_motor", (PyCFunction)Core_set_motor, METH_O, "set the 4 motor commands (0..1)"},
    {"configure_motors", (PyCFunction)(void (*)(void))Core_configure_motors, METH_FASTCALL,
     "configure_motors(thrust_max_n, voltage_ref_v, thrust_curve_k, current_max_total_a, avionics_current_a)"},
    {"set_voltage", (PyCFunction)Core_set_voltage, METH_O, "set_voltage(v): the motor map's battery voltage"},
    {"current_a", (PyCFunction)Core_current_a, METH_NOARGS, "battery current (A)"},
    {"physics_step", (PyCFunction)Core_physics_step, METH_O, "physics_step(now)"},
    {"configure_contact_culling", (PyCFunction)(void (*)(void))Core_configure_contact_culling, METH_FASTCALL,
     "configure_contact_culling(radius, planes, boxes)"},
    {"configure_rate_loop", (PyCFunction)(void (*)(void))Core_configure_rate_loop, METH_FASTCALL,
     "configure_rate_loop(attitude_kp, max_rate, kp_rp, ki_rp, kd_rp, kp_yaw, ki_yaw, integrator_limit, idle)"},
    {"reset_rate_loop", (PyCFunction)Core_reset_rate_loop, METH_NOARGS, "zero the integrators, forget the last rates"},
    {"reset_integrators", (PyCFunction)Core_reset_integrators, METH_NOARGS, "zero the integrators"},
    {"rate_loop", (PyCFunction)(void (*)(void))Core_rate_loop, METH_FASTCALL,
     "rate_loop(dt, roll_sp, pitch_sp, yaw_rate_sp, thr)"},
    {"configure_fc", (PyCFunction)(void (*)(void))Core_configure_fc, METH_FASTCALL,
     "configure_fc(rate_hz, failsafe_timeout_s, failsafe_cut, failsafe_disarm_after_s, failsafe_throttle, require_switch_low_first)"},
    {"reset_fc", (PyCFunction)Core_reset_fc, METH_NOARGS, "disarmed, no failsafe, sticks neutral, motors off"},
    {"fc_disarm", (PyCFunction)Core_fc_disarm, METH_NOARGS, "disarm (motors off)"},
    {"set_fc_input", (PyCFunction)(void (*)(void))Core_set_fc_input, METH_FASTCALL, "set_fc_input(queue, on_input)"},
    {"fc_step", (PyCFunction)Core_fc_step, METH_O, "fc_step(now)"},
    {"configure_frames", (PyCFunction)(void (*)(void))Core_configure_frames, METH_FASTCALL,
     "configure_frames(arm_channel, roll, pitch, throttle, yaw, arm_us, disarm_us, throttle_arm_max_us, max_angle, max_yaw_rate, byte_time_s)"},
    {"wire_take", (PyCFunction)Core_wire_take, METH_NOARGS,
     "None, or (frames, last_end_t, slots_left, last_raw) of the frames C took since the last call"},
    {NULL}
};

static PyTypeObject CoreType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "airframe_core.Core",
    .tp_basicsize = sizeof(Core),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_traverse = (traverseproc)Core_traverse,
    .tp_clear = (inquiry)Core_clear,
    .tp_doc = "The simulator's hot path in C (see sim/airframe_core.py)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Core_init,
    .tp_dealloc = (destructor)Core_dealloc,
    .tp_methods = Core_methods,
    .tp_getset = Core_getset,
};

/* --- disturbances: propeller turbulence and ground effect (sim/disturbances.py) ---- */

typedef struct {
    PyObject_HEAD
    PyObject *keep;                /* objects owning the memory below, kept alive */
    PyObject *refill;              /* callable: fills the noise array with the next rows */
    const double *act, *qpos, *xmat; double *xfrc;
    const double *noise; Py_ssize_t rows, ni;
    double a, bsig[6], hover_thrust, rotor_z, radius, floor_z;
    int turbulence, ground_effect;
    double st[6];
} Disturbance;

/* Disturbance(keep, refill, act_ptr, qpos_ptr, xmat_ptr, xfrc_ptr, noise_ptr, rows,
 *             a, bsig (6-tuple), hover_thrust, rotor_z, radius, floor_z, turbulence, ground_effect) */
static int Disturbance_init(Disturbance *self, PyObject *args, PyObject *kw) {
    PyObject *keep, *refill, *pact, *pqpos, *pxmat, *pxfrc, *pnoise;
    Py_ssize_t rows;
    double b[6];
    int turb, ground;
    if (!PyArg_ParseTuple(args, "OOOOOOOnd(dddddd)ddddpp", &keep, &refill, &pact, &pqpos, &pxmat, &pxfrc, &pnoise,
                          &rows, &self->a, &b[0], &b[1], &b[2], &b[3], &b[4], &b[5], &self->hover_thrust,
                          &self->rotor_z, &self->radius, &self->floor_z, &turb, &ground))
        return -1;
    if (!PyCallable_Check(refill)) { PyErr_SetString(PyExc_TypeError, "refill must be callable"); return -1; }
    if (rows < 1) { PyErr_SetString(PyExc_ValueError, "noise rows must be >= 1"); return -1; }
    self->act = as_pointer(pact, "act"); if (!self->act) return -1;
    self->qpos = as_pointer(pqpos, "qpos"); if (!self->qpos) return -1;
    self->xmat = as_pointer(pxmat, "xmat"); if (!self->xmat) return -1;
    self->xfrc = as_pointer(pxfrc, "xfrc_applied"); if (!self->xfrc) return -1;
    self->noise = as_pointer(pnoise, "noise"); if (!self->noise) return -1;
    Py_INCREF(keep); Py_XSETREF(self->keep, keep);
    Py_INCREF(refill); Py_XSETREF(self->refill, refill);
    self->rows = rows; self->ni = rows;
    for (int i = 0; i < 6; i++) { self->bsig[i] = b[i]; self->st[i] = 0.0; }
    self->turbulence = turb; self->ground_effect = ground;
    return 0;
}

static int Disturbance_traverse(Disturbance *self, visitproc visit, void *arg) {
    Py_VISIT(self->keep);
    Py_VISIT(self->refill);
    return 0;
}

static int Disturbance_clear(Disturbance *self) {
    Py_CLEAR(self->refill);
    Py_CLEAR(self->keep);
    return 0;
}

static void Disturbance_dealloc(Disturbance *self) {
    PyObject_GC_UnTrack(self);
    Disturbance_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* reset(state): the six turbulence states; the noise rows count as used up */
static PyObject *Disturbance_reset(Disturbance *self, PyObject *seq) {
    if (seq_as_doubles(seq, 6, self->st, "reset() takes the 6 turbulence states") < 0) return NULL;
    self->ni = self->rows;
    Py_RETURN_NONE;
}

static inline double ground_effect_factor(double h, double radius) {
    if (h <= radius * 0.5) return 1.3;
    double r = radius / (4.0 * h);
    double k = 1.0 / (1.0 - r * r);
    return k < 1.3 ? k : 1.3;  /* min(1.3, k) */
}

static PyObject *Disturbance_step(Disturbance *self, PyObject *now_obj) {
    double fx = 0.0, fy = 0.0, fz = 0.0, tx = 0.0, ty = 0.0, tz = 0.0;
    const double *act = self->act;
    double thrust = act[0] + act[1] + act[2] + act[3];
    if (self->turbulence) {
        if (self->ni >= self->rows) {
            PyObject *r = PyObject_CallNoArgs(self->refill);
            if (!r) return NULL;
            Py_DECREF(r);
            self->ni = 0;
        }
        const double *w = self->noise + 6 * self->ni;
        self->ni++;
        double a = self->a, *st = self->st, *b = self->bsig;
        for (int i = 0; i < 6; i++) st[i] = a * st[i] + b[i] * w[i];
        double scale = thrust / self->hover_thrust;
        fx = st[0] * scale; fy = st[1] * scale; fz = st[2] * scale;
        tx = st[3] * scale; ty = st[4] * scale; tz = st[5] * scale;
    }
    const double *m = self->xmat;
    if (self->ground_effect && thrust > 0) {
        double h = self->qpos[2] + m[8] * self->rotor_z - self->floor_z;
        double k = ground_effect_factor(h, self->radius);
        if (k > 1.0) fz += (k - 1.0) * thrust;
    }
    double *xf = self->xfrc;
    if (fx != 0 || fy != 0 || fz != 0 || tx != 0 || ty != 0 || tz != 0) {
        xf[0] = m[0] * fx + m[1] * fy + m[2] * fz;
        xf[1] = m[3] * fx + m[4] * fy + m[5] * fz;
        xf[2] = m[6] * fx + m[7] * fy + m[8] * fz;
        xf[3] = m[0] * tx + m[1] * ty + m[2] * tz;
        xf[4] = m[3] * tx + m[4] * ty + m[5] * tz;
        xf[5] = m[6] * tx + m[7] * ty + m[8] * tz;
    } else if (self->turbulence || self->ground_effect) {
        for (int i = 0; i < 6; i++) xf[i] = 0.0;
    }
    Py_RETURN_NONE;
}

static PyObject *Disturbance_get_state(Disturbance *self, void *c) {
    double *s = self->st;
    return Py_BuildValue("(dddddd)", s[0], s[1], s[2], s[3], s[4], s[5]);
}

static PyGetSetDef Disturbance_getset[] = {
    {"state", (getter)Disturbance_get_state, NULL, "the six turbulence states (N, N m; body frame)", NULL},
    {NULL}
};

static PyMethodDef Disturbance_methods[] = {
    {"reset", (PyCFunction)Disturbance_reset, METH_O, "reset(state6)"},
    {"step", (PyCFunction)Disturbance_step, METH_O, "step(now)"},
    {NULL}
};

static PyTypeObject DisturbanceType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "airframe_core.Disturbance",
    .tp_basicsize = sizeof(Disturbance),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_traverse = (traverseproc)Disturbance_traverse,
    .tp_clear = (inquiry)Disturbance_clear,
    .tp_doc = "Turbulence and ground effect in C (see sim/disturbances.py)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Disturbance_init,
    .tp_dealloc = (destructor)Disturbance_dealloc,
    .tp_methods = Disturbance_methods,
    .tp_getset = Disturbance_getset,
};

/* --- battery: the Thevenin 4S model's step (sim/battery.py) --------------------------- */

#define OCV_MAX 64

typedef struct {
    PyObject_HEAD
    Core *core;                    /* the motors it powers (current from ctrl, voltage to the map) */
    double cells, capacity_as, rs, rp, tau;
    double ocv_soc[OCV_MAX], ocv_v[OCV_MAX]; int n_ocv;
    double soc, polarization_v, current, voltage, last_t;
    int has_last;
} Battery;

/* Battery(core, cells, capacity_ah, series_ohm, polarization_ohm, polarization_tau_s, ocv_soc, ocv_v) */
static int Battery_init(Battery *self, PyObject *args, PyObject *kw) {
    PyObject *core, *psoc, *pv;
    double cap;
    if (!PyArg_ParseTuple(args, "O!dddddOO", &CoreType, &core, &self->cells, &cap, &self->rs, &self->rp,
                          &self->tau, &psoc, &pv))
        return -1;
    PyObject *fs = PySequence_Fast(psoc, "ocv_soc must be a sequence");
    if (!fs) return -1;
    PyObject *fv = PySequence_Fast(pv, "ocv_v must be a sequence");
    if (!fv) { Py_DECREF(fs); return -1; }
    Py_ssize_t n = PySequence_Fast_GET_SIZE(fs);
    if (n < 2 || n > OCV_MAX || PySequence_Fast_GET_SIZE(fv) != n) {
        Py_DECREF(fs); Py_DECREF(fv);
        PyErr_Format(PyExc_ValueError, "the OCV table needs 2..%d (soc, v) points of equal count", OCV_MAX);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        self->ocv_soc[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fs, i));
        self->ocv_v[i] = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(fv, i));
    }
    Py_DECREF(fs); Py_DECREF(fv);
    if (PyErr_Occurred()) return -1;
    self->n_ocv = (int)n;
    self->capacity_as = cap * 3600.0;
    Py_INCREF(core); Py_XSETREF(self->core, (Core *)core);
    self->soc = 1.0; self->polarization_v = self->current = self->voltage = 0.0;
    self->has_last = 0; self->last_t = 0.0;
    return 0;
}

static int Battery_traverse(Battery *self, visitproc visit, void *arg) {
    Py_VISIT(self->core);
    return 0;
}

static int Battery_clear(Battery *self) {
    Py_CLEAR(self->core);
    return 0;
}

static void Battery_dealloc(Battery *self) {
    PyObject_GC_UnTrack(self);
    Battery_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* cells * cell_ocv(soc): clamp, bisect_right, linear interpolation */
static double battery_ocv(const Battery *self) {
    double soc = self->soc;
    soc = soc > 0.0 ? soc : 0.0;      /* max(0.0, soc) */
    soc = soc < 1.0 ? soc : 1.0;      /* min(1.0, soc) */
    int n = self->n_ocv, lo = 0, hi = n;
    while (lo < hi) {                 /* bisect_right */
        int mid = (lo + hi) / 2;
        if (soc < self->ocv_soc[mid]) hi = mid; else lo = mid + 1;
    }
    int i = lo - 1;
    double v;
    if (i >= n - 1) {
        v = self->ocv_v[n - 1];
    } else {
        double s0 = self->ocv_soc[i], v0 = self->ocv_v[i], s1 = self->ocv_soc[i + 1], v1 = self->ocv_v[i + 1];
        v = v0 + (v1 - v0) * (soc - s0) / (s1 - s0);
    }
    return self->cells * v;
}

static double battery_advance(Battery *self, double current, double dt) {
    self->current = current;
    if (dt > 0) {
        double soc = self->soc - current * dt / self->capacity_as;
        self->soc = soc > 0.0 ? soc : 0.0;  /* max(0.0, soc) */
        double a = exp(-dt / self->tau);
        self->polarization_v = self->polarization_v * a + current * self->rp * (1.0 - a);
    }
    double v = battery_ocv(self) - current * self->rs - self->polarization_v;
    self->voltage = v > 0.0 ? v : 0.0;  /* max(0.0, v) */
    return self->voltage;
}

static PyObject *Battery_step(Battery *self, PyObject *now_obj) {
    double now = PyFloat_AsDouble(now_obj);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    double dt = self->has_last ? now - self->last_t : 0.0;
    self->last_t = now; self->has_last = 1;
    battery_advance(self, core_current_a(self->core), dt);
    core_set_voltage(self->core, self->voltage);
    Py_RETURN_NONE;
}

static PyObject *Battery_advance(Battery *self, PyObject *const *args, Py_ssize_t nargs) {
    double a[2];
    if (as_doubles(args, nargs, 2, a, "advance") < 0) return NULL;
    return PyFloat_FromDouble(battery_advance(self, a[0], a[1]));
}

#define BATTERY_DOUBLE(name, doc)                                                     \
    static PyObject *Battery_get_##name(Battery *self, void *c) { return PyFloat_FromDouble(self->name); } \
    static int Battery_set_##name(Battery *self, PyObject *v, void *c) {              \
        if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete " #name); return -1; } \
        double x = PyFloat_AsDouble(v);                                               \
        if (x == -1.0 && PyErr_Occurred()) return -1;                                 \
        self->name = x;                                                               \
        return 0;                                                                     \
    }
BATTERY_DOUBLE(soc, "")
BATTERY_DOUBLE(polarization_v, "")
BATTERY_DOUBLE(current, "")
BATTERY_DOUBLE(voltage, "")

static PyObject *Battery_get_last_t(Battery *self, void *c) {
    if (!self->has_last) Py_RETURN_NONE;
    return PyFloat_FromDouble(self->last_t);
}
static int Battery_set_last_t(Battery *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete last_t"); return -1; }
    if (v == Py_None) { self->has_last = 0; return 0; }
    double x = PyFloat_AsDouble(v);
    if (x == -1.0 && PyErr_Occurred()) return -1;
    self->last_t = x; self->has_last = 1;
    return 0;
}

static PyGetSetDef Battery_getset[] = {
    {"soc", (getter)Battery_get_soc, (setter)Battery_set_soc, "state of charge 0..1", NULL},
    {"polarization_v", (getter)Battery_get_polarization_v, (setter)Battery_set_polarization_v, "V", NULL},
    {"current", (getter)Battery_get_current, (setter)Battery_set_current, "A", NULL},
    {"voltage", (getter)Battery_get_voltage, (setter)Battery_set_voltage, "V at the terminals", NULL},
    {"last_t", (getter)Battery_get_last_t, (setter)Battery_set_last_t, "s of the last step, or None", NULL},
    {NULL}
};

static PyMethodDef Battery_methods[] = {
    {"step", (PyCFunction)Battery_step, METH_O, "step(now)"},
    {"advance", (PyCFunction)(void (*)(void))Battery_advance, METH_FASTCALL, "advance(current_a, dt) -> V"},
    {NULL}
};

static PyTypeObject BatteryType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "airframe_core.Battery",
    .tp_basicsize = sizeof(Battery),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_traverse = (traverseproc)Battery_traverse,
    .tp_clear = (inquiry)Battery_clear,
    .tp_doc = "The battery's step in C (see sim/battery.py)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Battery_init,
    .tp_dealloc = (destructor)Battery_dealloc,
    .tp_methods = Battery_methods,
    .tp_getset = Battery_getset,
};

/* --- the RC receiver's step (sim/receiver.py Receiver.step) ------------------------- */

/* The common case in C: no faults, no random frame loss, a StickSource whose 16 channels (us)
 * sit in a numpy array; every other case (and a non-finite channel, which the reference
 * rejects) runs the Python reference step, which shares this object's state. */
typedef struct {
    PyObject_HEAD
    PyObject *keep;                /* objects owning the memory below, kept alive */
    PyObject *refill;              /* callable: the next jitter noise (sets noise_n, noise_i) */
    PyObject *fallback;            /* callable(now): the reference step */
    PyObject *frame_cls;           /* RcFrame: last_good is built from the channels when read */
    PyObject *out, *out_append;    /* the TimedByteChannel and its queue's append */
    const double *src;             /* the source's 16 channels (us), or NULL */
    const double *noise; Py_ssize_t noise_len, noise_n, noise_i;
    double jitter_s, jit_max, wire_time_s;
    int footer, fast;
    /* state (the Python Receiver reads and writes these as attributes) */
    long long frames_sent;
    int in_failsafe, has_lost_since;
    double lost_since;
    PyObject *last_good;           /* an RcFrame, or NULL (none, or not built yet) */
    double last_good_ch[16];
    int last_good_pending;         /* the last good frame is last_good_ch, not built yet */
} Receiver;

static PyObject *s_bytes_written;

/* Receiver(keep, refill, fallback, frame_cls, out, out_append, src_ptr or None, noise_ptr,
 *          noise_len, jitter_s, jit_max, wire_time_s, footer) */
static int Receiver_init(Receiver *self, PyObject *args, PyObject *kw) {
    PyObject *keep, *refill, *fallback, *frame_cls, *out, *append, *psrc, *pnoise;
    Py_ssize_t nlen;
    int footer;
    if (!PyArg_ParseTuple(args, "OOOOOOOOndddi", &keep, &refill, &fallback, &frame_cls, &out, &append, &psrc,
                          &pnoise, &nlen, &self->jitter_s, &self->jit_max, &self->wire_time_s, &footer))
        return -1;
    if (!PyCallable_Check(refill) || !PyCallable_Check(fallback) || !PyCallable_Check(frame_cls)
        || (append != Py_None && !PyCallable_Check(append))) {
        PyErr_SetString(PyExc_TypeError, "refill, fallback, frame_cls and out_append (or None) must be callable");
        return -1;
    }
    if ((psrc == Py_None) != (append == Py_None)) {
        PyErr_SetString(PyExc_ValueError, "the source channels and out_append come together (or neither)");
        return -1;
    }
    if (nlen < 1) { PyErr_SetString(PyExc_ValueError, "noise_len must be >= 1"); return -1; }
    if (footer < 0 || footer > 255) { PyErr_SetString(PyExc_ValueError, "footer must be a byte"); return -1; }
    self->src = NULL;
    if (psrc != Py_None) { self->src = as_pointer(psrc, "source channels"); if (!self->src) return -1; }
    self->noise = as_pointer(pnoise, "noise"); if (!self->noise) return -1;
    Py_INCREF(keep); Py_XSETREF(self->keep, keep);
    Py_INCREF(refill); Py_XSETREF(self->refill, refill);
    Py_INCREF(fallback); Py_XSETREF(self->fallback, fallback);
    Py_INCREF(frame_cls); Py_XSETREF(self->frame_cls, frame_cls);
    Py_INCREF(out); Py_XSETREF(self->out, out);
    if (append != Py_None) { Py_INCREF(append); Py_XSETREF(self->out_append, append); }
    else Py_CLEAR(self->out_append);
    self->noise_len = nlen; self->noise_n = self->noise_i = 0;
    self->footer = footer; self->fast = self->src != NULL;
    self->frames_sent = 0; self->in_failsafe = self->has_lost_since = 0; self->lost_since = 0.0;
    Py_CLEAR(self->last_good); self->last_good_pending = 0;
    return 0;
}

static int Receiver_traverse(Receiver *self, visitproc visit, void *arg) {
    Py_VISIT(self->keep); Py_VISIT(self->refill); Py_VISIT(self->fallback); Py_VISIT(self->frame_cls);
    Py_VISIT(self->out); Py_VISIT(self->out_append); Py_VISIT(self->last_good);
    return 0;
}

static int Receiver_clear(Receiver *self) {
    Py_CLEAR(self->keep); Py_CLEAR(self->refill); Py_CLEAR(self->fallback); Py_CLEAR(self->frame_cls);
    Py_CLEAR(self->out); Py_CLEAR(self->out_append); Py_CLEAR(self->last_good);
    return 0;
}

static void Receiver_dealloc(Receiver *self) {
    PyObject_GC_UnTrack(self);
    Receiver_clear(self);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* encode_frame(RcFrame(channels), footer) with no flags set: 25 SBUS bytes */
static void sbus_encode(const double *us, int footer, unsigned char *b) {
    b[0] = 0x0F;
    for (int i = 1; i < 23; i++) b[i] = 0;
    int bit = 0;
    for (int i = 0; i < 16; i++, bit += 11) {
        double v = nearbyint((us[i] - 880.0) / 0.625);  /* round(): ties to even, as Python's */
        unsigned int raw = v < 0 ? 0u : (v > 2047.0 ? 2047u : (unsigned int)v);
        int byte = 1 + bit / 8, shift = bit % 8;
        unsigned int w = raw << shift;  /* at most 3 bytes wide */
        b[byte] |= (unsigned char)(w & 0xFF);
        b[byte + 1] |= (unsigned char)((w >> 8) & 0xFF);
        if (w >> 16) b[byte + 2] |= (unsigned char)(w >> 16);
    }
    b[23] = 0;
    b[24] = (unsigned char)footer;
}

static PyObject *Receiver_step(Receiver *self, PyObject *now_obj) {
    if (!self->fast || !self->src || !self->out_append) return PyObject_CallOneArg(self->fallback, now_obj);
    const double *src = self->src;
    for (int i = 0; i < 16; i++)
        if (!isfinite(src[i])) return PyObject_CallOneArg(self->fallback, now_obj);  /* it raises */
    double now = PyFloat_AsDouble(now_obj);
    if (now == -1.0 && PyErr_Occurred()) return NULL;
    double t_send = now;
    if (self->jitter_s != 0.0) {  /* send-time jitter: gaussian, clipped to +-jit_max */
        Py_ssize_t i = self->noise_i;
        if (i >= self->noise_n) {
            PyObject *r = PyObject_CallNoArgs(self->refill);
            if (!r) return NULL;
            Py_DECREF(r);
            i = self->noise_i;
            if (i >= self->noise_n) { PyErr_SetString(PyExc_RuntimeError, "the jitter refill left no noise"); return NULL; }
        }
        self->noise_i = i + 1;
        double j = self->noise[i] * self->jitter_s, m = self->jit_max;
        t_send = now + (j > m ? m : (j < -m ? -m : j));
    }
    /* no frame lost: the loss timer stops, no failsafe; the source's frame is the last good one */
    self->has_lost_since = 0;
    self->in_failsafe = 0;
    for (int i = 0; i < 16; i++) self->last_good_ch[i] = src[i];
    Py_CLEAR(self->last_good);
    self->last_good_pending = 1;
    unsigned char b[25];
    sbus_encode(src, self->footer, b);
    PyObject *item = Py_BuildValue("(ddy#)", t_send + self->wire_time_s, t_send, (const char *)b, (Py_ssize_t)25);
    if (!item) return NULL;
    PyObject *r = PyObject_CallOneArg(self->out_append, item);
    Py_DECREF(item);
    if (!r) return NULL;
    Py_DECREF(r);
    /* out.bytes_written += 25 (TimedByteChannel.write_at's count) */
    PyObject *n = PyObject_GetAttr(self->out, s_bytes_written);
    if (!n) return NULL;
    PyObject *k = PyLong_FromLong(25);
    PyObject *n2 = k ? PyNumber_Add(n, k) : NULL;
    Py_XDECREF(k);
    Py_DECREF(n);
    if (!n2) return NULL;
    int rc = PyObject_SetAttr(self->out, s_bytes_written, n2);
    Py_DECREF(n2);
    if (rc < 0) return NULL;
    self->frames_sent++;
    Py_RETURN_NONE;
}

static PyObject *Receiver_get_last_good(Receiver *self, void *c) {
    if (!self->last_good && self->last_good_pending) {  /* build the RcFrame the C step skipped */
        PyObject *tup = PyTuple_New(16);
        if (!tup) return NULL;
        for (int i = 0; i < 16; i++) {
            PyObject *v = PyFloat_FromDouble(self->last_good_ch[i]);
            if (!v) { Py_DECREF(tup); return NULL; }
            PyTuple_SET_ITEM(tup, i, v);
        }
        PyObject *f = PyObject_CallOneArg(self->frame_cls, tup);
        Py_DECREF(tup);
        if (!f) return NULL;
        self->last_good = f;
        self->last_good_pending = 0;
    }
    if (!self->last_good) Py_RETURN_NONE;
    Py_INCREF(self->last_good);
    return self->last_good;
}
static int Receiver_set_last_good(Receiver *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete last_good"); return -1; }
    self->last_good_pending = 0;
    if (v == Py_None) { Py_CLEAR(self->last_good); return 0; }
    Py_INCREF(v); Py_XSETREF(self->last_good, v);
    return 0;
}

static PyObject *Receiver_get_lost_since(Receiver *self, void *c) {
    if (!self->has_lost_since) Py_RETURN_NONE;
    return PyFloat_FromDouble(self->lost_since);
}
static int Receiver_set_lost_since(Receiver *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete lost_since"); return -1; }
    if (v == Py_None) { self->has_lost_since = 0; return 0; }
    double x = PyFloat_AsDouble(v);
    if (x == -1.0 && PyErr_Occurred()) return -1;
    self->lost_since = x; self->has_lost_since = 1;
    return 0;
}

#define RX_INT(name, type, conv_from, conv_to)                                        \
    static PyObject *Receiver_get_##name(Receiver *self, void *c) { return conv_to(self->name); } \
    static int Receiver_set_##name(Receiver *self, PyObject *v, void *c) {            \
        if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete " #name); return -1; } \
        type x = (type)conv_from(v);                                                  \
        if (x == (type)-1 && PyErr_Occurred()) return -1;                             \
        self->name = x;                                                               \
        return 0;                                                                     \
    }
RX_INT(frames_sent, long long, PyLong_AsLongLong, PyLong_FromLongLong)
RX_INT(noise_n, Py_ssize_t, PyLong_AsSsize_t, PyLong_FromSsize_t)
RX_INT(noise_i, Py_ssize_t, PyLong_AsSsize_t, PyLong_FromSsize_t)

static PyObject *Receiver_get_in_failsafe(Receiver *self, void *c) { return PyBool_FromLong(self->in_failsafe); }
static int Receiver_set_in_failsafe(Receiver *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete in_failsafe"); return -1; }
    int b = PyObject_IsTrue(v);
    if (b < 0) return -1;
    self->in_failsafe = b;
    return 0;
}
static PyObject *Receiver_get_fast(Receiver *self, void *c) { return PyBool_FromLong(self->fast && self->src); }
static int Receiver_set_fast(Receiver *self, PyObject *v, void *c) {
    if (!v) { PyErr_SetString(PyExc_AttributeError, "cannot delete fast"); return -1; }
    int b = PyObject_IsTrue(v);
    if (b < 0) return -1;
    self->fast = b;
    return 0;
}

static PyGetSetDef Receiver_getset[] = {
    {"frames_sent", (getter)Receiver_get_frames_sent, (setter)Receiver_set_frames_sent, "frames written", NULL},
    {"noise_n", (getter)Receiver_get_noise_n, (setter)Receiver_set_noise_n, "jitter noise values held", NULL},
    {"noise_i", (getter)Receiver_get_noise_i, (setter)Receiver_set_noise_i, "the next jitter noise value", NULL},
    {"in_failsafe", (getter)Receiver_get_in_failsafe, (setter)Receiver_set_in_failsafe, "bool", NULL},
    {"lost_since", (getter)Receiver_get_lost_since, (setter)Receiver_set_lost_since, "s or None", NULL},
    {"last_good", (getter)Receiver_get_last_good, (setter)Receiver_set_last_good, "RcFrame or None", NULL},
    {"fast", (getter)Receiver_get_fast, (setter)Receiver_set_fast,
     "bool: the step runs in C (else the reference step)", NULL},
    {NULL}
};

static PyMethodDef Receiver_methods[] = {
    {"step", (PyCFunction)Receiver_step, METH_O, "step(now)"},
    {NULL}
};

static PyTypeObject ReceiverType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "airframe_core.Receiver",
    .tp_basicsize = sizeof(Receiver),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_GC,
    .tp_traverse = (traverseproc)Receiver_traverse,
    .tp_clear = (inquiry)Receiver_clear,
    .tp_doc = "The RC receiver's step in C (see sim/receiver.py)",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Receiver_init,
    .tp_dealloc = (destructor)Receiver_dealloc,
    .tp_methods = Receiver_methods,
    .tp_getset = Receiver_getset,
};

/* --- the compiled lockstep's event loop (sim/lockstep.py CompiledLockstep.run_until) -- */

/* A woken task's step is due at a poll instant `now` when it has work: a chunk at the head of
 * one of its timed channels has arrived (head[0] <= now), one of its inboxes is not empty, or
 * its own timer has come (now >= timer[0]). rule: (step, timed deques, inbox lists, [timer s]),
 * as sim.lockstep.Wake builds it. 1: due, 0: not, -1: error. */
static int wake_due(PyObject *rule, double now) {
    if (PyTuple_GET_SIZE(rule) != 4 || !PyTuple_Check(PyTuple_GET_ITEM(rule, 1))
        || !PyTuple_Check(PyTuple_GET_ITEM(rule, 2)) || !PyList_Check(PyTuple_GET_ITEM(rule, 3))
        || PyList_GET_SIZE(PyTuple_GET_ITEM(rule, 3)) != 1) {
        PyErr_SetString(PyExc_TypeError, "a woken step must be (step, (deques...), (lists...), [timer_s])");
        return -1;
    }
    PyObject *timer = PyList_GET_ITEM(PyTuple_GET_ITEM(rule, 3), 0);
    double t = PyFloat_Check(timer) ? PyFloat_AS_DOUBLE(timer) : PyFloat_AsDouble(timer);
    if (t == -1.0 && PyErr_Occurred()) return -1;
    if (now >= t) return 1;
    PyObject *inboxes = PyTuple_GET_ITEM(rule, 2);
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(inboxes); i++) {
        Py_ssize_t n = PyObject_Size(PyTuple_GET_ITEM(inboxes, i));
        if (n < 0) return -1;
        if (n > 0) return 1;
    }
    PyObject *timed = PyTuple_GET_ITEM(rule, 1);
    for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(timed); i++) {
        PyObject *q = PyTuple_GET_ITEM(timed, i);
        Py_ssize_t n = PyObject_Size(q);
        if (n < 0) return -1;
        if (n == 0) continue;
        PyObject *head = PySequence_GetItem(q, 0);  /* (available_t, ...) */
        if (!head) return -1;
        if (!PyTuple_Check(head) || PyTuple_GET_SIZE(head) < 1) {
            Py_DECREF(head);
            PyErr_SetString(PyExc_TypeError, "a timed channel's chunk must be a tuple (available_t, ...)");
            return -1;
        }
        double avail = PyFloat_AsDouble(PyTuple_GET_ITEM(head, 0));
        Py_DECREF(head);
        if (avail == -1.0 && PyErr_Occurred()) return -1;
        if (avail <= now) return 1;
    }
    return 0;
}

/* run_events(events, pos, base, hyper, end_tick, resolution) -> (pos, base)
 * events: a list of (tick, steps) over one hyperperiod, steps a tuple of callables(now) or
 * woken steps (a tuple: see wake_due, called only when due);
 * runs every event with base + tick <= end_tick, now = (base + tick) * resolution. */
static PyObject *run_events(PyObject *module, PyObject *const *args, Py_ssize_t nargs) {
    if (nargs != 6) { PyErr_SetString(PyExc_TypeError, "run_events() takes 6 arguments"); return NULL; }
    PyObject *events = args[0];
    if (!PyList_Check(events) || PyList_GET_SIZE(events) == 0) {
        PyErr_SetString(PyExc_TypeError, "events must be a non-empty list of (tick, steps)");
        return NULL;
    }
    Py_ssize_t pos = PyLong_AsSsize_t(args[1]);
    long long base = PyLong_AsLongLong(args[2]), hyper = PyLong_AsLongLong(args[3]), end = PyLong_AsLongLong(args[4]);
    double res = PyFloat_AsDouble(args[5]);
    if (PyErr_Occurred()) return NULL;
    Py_ssize_t n = PyList_GET_SIZE(events);
    if (pos < 0 || pos >= n) { PyErr_SetString(PyExc_ValueError, "pos is outside the events"); return NULL; }
    for (;;) {
        PyObject *ev = PyList_GET_ITEM(events, pos);
        if (!PyTuple_Check(ev) || PyTuple_GET_SIZE(ev) != 2 || !PyTuple_Check(PyTuple_GET_ITEM(ev, 1))) {
            PyErr_SetString(PyExc_TypeError, "an event must be (tick, tuple of steps)");
            return NULL;
        }
        long long tick = PyLong_AsLongLong(PyTuple_GET_ITEM(ev, 0));
        if (tick == -1 && PyErr_Occurred()) return NULL;
        long long abs_tick = base + tick;
        if (abs_tick > end) break;
        double now_d = (double)abs_tick * res;
        PyObject *now = NULL;  /* made when a step runs (a tick of only idle woken steps makes none) */
        PyObject *steps = PyTuple_GET_ITEM(ev, 1);
        for (Py_ssize_t i = 0; i < PyTuple_GET_SIZE(steps); i++) {
            PyObject *step = PyTuple_GET_ITEM(steps, i);
            if (PyTuple_Check(step)) {  /* a woken step: only when it has work */
                int due = wake_due(step, now_d);
                if (due < 0) { Py_XDECREF(now); return NULL; }
                if (!due) continue;
                step = PyTuple_GET_ITEM(step, 0);
            }
            if (!now && !(now = PyFloat_FromDouble(now_d))) return NULL;
            PyObject *r = PyObject_CallOneArg(step, now);
            if (!r) {  /* the task's error propagates; the caller keeps its old position */
                Py_DECREF(now);
                return NULL;
            }
            Py_DECREF(r);
        }
        Py_XDECREF(now);
        if (++pos == n) { pos = 0; base += hyper; }
    }
    return Py_BuildValue("(nL)", pos, base);
}

static PyMethodDef module_methods[] = {
    {"run_events", (PyCFunction)(void (*)(void))run_events, METH_FASTCALL,
     "run_events(events, pos, base, hyper, end_tick, resolution) -> (pos, base)"},
    {NULL}
};

static struct PyModuleDef moduledef = {
    PyModuleDef_HEAD_INIT, "airframe_core", "The simulator's hot path in C (see sim/airframe_core.py)", -1,
    module_methods
};

PyMODINIT_FUNC PyInit_airframe_core(void) {
    if (PyType_Ready(&CoreType) < 0 || PyType_Ready(&DisturbanceType) < 0 || PyType_Ready(&BatteryType) < 0
        || PyType_Ready(&ReceiverType) < 0)
        return NULL;
    s_bytes_written = PyUnicode_InternFromString("bytes_written");
    if (!s_bytes_written) return NULL;
    PyObject *mod = PyModule_Create(&moduledef);
    if (!mod) return NULL;
    Py_INCREF(&CoreType);
    if (PyModule_AddObject(mod, "Core", (PyObject *)&CoreType) < 0) {
        Py_DECREF(&CoreType);
        Py_DECREF(mod);
        return NULL;
    }
    Py_INCREF(&BatteryType);
    if (PyModule_AddObject(mod, "Battery", (PyObject *)&BatteryType) < 0) {
        Py_DECREF(&BatteryType);
        Py_DECREF(mod);
        return NULL;
    }
    Py_INCREF(&DisturbanceType);
    if (PyModule_AddObject(mod, "Disturbance", (PyObject *)&DisturbanceType) < 0) {
        Py_DECREF(&DisturbanceType);
        Py_DECREF(mod);
        return NULL;
    }
    Py_INCREF(&ReceiverType);
    if (PyModule_AddObject(mod, "Receiver", (PyObject *)&ReceiverType) < 0) {
        Py_DECREF(&ReceiverType);
        Py_DECREF(mod);
        return NULL;
    }
    return mod;
}
