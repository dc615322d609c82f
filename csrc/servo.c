/* The servo thread: the whole cycle of N axes on M CAN buses in C (see servo_cdef.h). */
#include <errno.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <string.h>
#include <sys/mman.h>
#include <sys/socket.h>
#include <time.h>

#include "canlink.h"
#include "rtthread.h"

#define NS_PER_S 1000000000LL
#define SYNC_COB 0x080u
#define EMCY_COB 0x080u     /* + node-ID */


static inline uint32_t ld_acq(const uint32_t *p) { return __atomic_load_n(p, __ATOMIC_ACQUIRE); }
static inline void st_rel(uint32_t *p, uint32_t v) { __atomic_store_n(p, v, __ATOMIC_RELEASE); }

int srt_servo_init(srt_servo *S, double period_s, int32_t policy)
{
    if (!S || !(isfinite(period_s) && period_s > 0.0)) return SRT_E_ARG;
    memset(S, 0, sizeof *S);
    S->period_s = period_s;
    S->cpu = -1;
    const int rc = srt_rtloop_init(&S->loop, (int64_t)llround(period_s * 1e9), policy, 1000);
    if (rc != SRT_OK) return rc;
    if (srt_hist_init(&S->compute_hist, 10) != SRT_OK) return SRT_E_ARG;
    S->ahead_ns = S->loop.period_ns / 2;
    return srt_hist_init(&S->sync_hist, 1000);
}

int srt_servo_add_bus(srt_servo *S, int32_t fd, uint32_t sync_overflow, uint32_t sync_index)
{
    if (!S || fd < 0 || S->started || S->n_buses >= SRT_SERVO_MAX_BUSES) return SRT_E_ARG;
    if (sync_overflow == 1 || sync_overflow > 240) return SRT_E_ARG;
    if (sync_overflow >= 2 ? sync_index >= sync_overflow : sync_index != 0) return SRT_E_ARG;
    srt_servo_bus *b = &S->bus[S->n_buses];
    memset(b, 0, sizeof *b);
    b->fd = fd;
    b->transport = SRT_CAN_TR_RAW;
    b->sync_overflow = sync_overflow;
    b->sync_index = sync_index;
    /* arrival times of the frames (drain_bus); without them a frame counts as come after the
     * last SYNC, as it does in a cycle that reads at its deadline */
    const int on = 1;
    (void)setsockopt(fd, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on);
    return S->n_buses++;
}

int srt_servo_bus_set_udp(srt_servo *S, int32_t bus, int32_t family, const uint8_t *addr,
                          uint32_t addr_len, uint32_t port)
{
    if (!S || bus < 0 || bus >= S->n_buses || S->started) return SRT_E_ARG;
    srt_servo_bus *b = &S->bus[bus];
    const int rc = srt_link_make_dest(family, addr, addr_len, port, b->dest, &b->dest_len);
    if (rc != SRT_OK) return rc;
    b->transport = SRT_CAN_TR_UDPMC;
    return SRT_OK;
}

int srt_servo_add_axis(srt_servo *S, srt_canio *io, srt_axis *ax, int32_t bus, int32_t group)
{
    if (!S || !io || !ax || S->started || S->n_axes >= SRT_SERVO_MAX_AXES) return SRT_E_ARG;
    if (bus < 0 || bus >= S->n_buses || group < 0 || !io->configured) return SRT_E_ARG;
    for (int32_t i = 0; i < S->n_axes; ++i) {
        const srt_servo_axis *o = &S->axis[i];
        if (o->io == io || o->ax == ax) return SRT_E_ARG;
        if (o->bus != bus) continue;
        for (uint32_t k = 0; k < io->n_rpdo; ++k)
            if (srt_canio_is_rpdo(o->io, io->rpdo[k].cob_id)) return SRT_E_ARG;
    }
    srt_servo_axis *A = &S->axis[S->n_axes];
    memset(A, 0, sizeof *A);
    A->io = io;
    A->ax = ax;
    A->bus = bus;
    A->group = group;
    A->stop_acc = 1.0;
    A->stop_jerk = INFINITY;
    A->q_min = -INFINITY;
    A->q_max = INFINITY;
    A->mode = SRT_AX_OFF;
    A->fault_axis = -1;
    A->cw_prev = SRT_CWV_SHUTDOWN;
    return S->n_axes++;
}

int srt_servo_axis_set_stop(srt_servo *S, int32_t i, double acc, double jerk, double q_min,
                            double q_max)
{
    if (!S || i < 0 || i >= S->n_axes) return SRT_E_ARG;
    if (!(isfinite(acc) && acc > 0.0) || !(jerk > 0.0) || isnan(q_min) || isnan(q_max) ||
        !(q_min <= q_max))
        return SRT_E_ARG;
    srt_servo_axis *A = &S->axis[i];
    A->stop_acc = acc;
    A->stop_jerk = jerk;
    A->q_min = q_min;
    A->q_max = q_max;
    return SRT_OK;
}

int srt_servo_set_rt(srt_servo *S, int32_t priority, int32_t cpu, int32_t mlock,
                     int32_t overrun_fault_after, int64_t wait_ns)
{
    if (!S || S->started || priority < 0 || priority > 99 || cpu < -1 || overrun_fault_after < 0 ||
        wait_ns < 0)
        return SRT_E_ARG;
    S->rt_priority = priority;
    S->cpu = cpu;
    S->mlock = mlock ? 1 : 0;
    S->overrun_fault_after = overrun_fault_after;
    S->wait_ns = wait_ns;
    return SRT_OK;
}

int srt_servo_set_ahead(srt_servo *S, int64_t ahead_ns)
{
    if (!S || S->started || ahead_ns < 0 || ahead_ns >= S->loop.period_ns) return SRT_E_ARG;
    S->ahead_ns = ahead_ns;
    return SRT_OK;
}

int srt_servo_set_buffers(srt_servo *S, int64_t *sync_out, uint64_t cap)
{
    if (!S || S->started) return SRT_E_ARG;
    S->buf_sync = cap ? sync_out : NULL;
    S->buf_cap = sync_out ? cap : 0;
    return SRT_OK;
}

/* ------------------------------------------------------------------------------ the stop */
int srt_servo_plan_stop(const srt_state *from, double t0, double acc, double jerk,
                        double q_min, double q_max, double t_min, srt_segment *out)
{
    if (!from || !out || !isfinite(t0) || !(isfinite(acc) && acc > 0.0) || !(jerk > 0.0) ||
        !(t_min >= 0.0))
        return SRT_E_ARG;
    const double q = from->q, v = from->v, a = from->a, j = from->j;
    if (!isfinite(q) || !isfinite(v) || !isfinite(a) || !isfinite(j)) return SRT_E_ARG;
    double T = fmax(0.05, 4.4 * fabs(v) / acc);
    if (isfinite(jerk)) T = fmax(T, 4.0 * fabs(a) / jerk);
    T = fmin(fmax(T, t_min), 5.0);
    double qf = q + v * T / 2.0 + a * T * T / 10.0;
    qf = fmin(fmax(qf, q_min), q_max);
    /* Hermite septic in x = (t - t0)/T: c0..c3 from the start state, c4..c7 from rest at qf */
    double c[10] = {0};
    c[0] = q;
    c[1] = v * T;
    c[2] = a * T * T / 2.0;
    c[3] = j * T * T * T / 6.0;
    double M[4][5] = {
        {1, 1, 1, 1, qf - (c[0] + c[1] + c[2] + c[3])},
        {4, 5, 6, 7, -(c[1] + 2 * c[2] + 3 * c[3])},
        {12, 20, 30, 42, -(2 * c[2] + 6 * c[3])},
        {24, 60, 120, 210, -(6 * c[3])},
    };
    for (int p = 0; p < 4; ++p) {           /* Gauss-Jordan; the matrix is fixed and regular */
        int piv = p;
        for (int r = p + 1; r < 4; ++r)
            if (fabs(M[r][p]) > fabs(M[piv][p])) piv = r;
        if (piv != p)
            for (int k = 0; k < 5; ++k) {
                const double tmp = M[p][k];
                M[p][k] = M[piv][k];
                M[piv][k] = tmp;
            }
        for (int r = 0; r < 4; ++r) {
            if (r == p) continue;
            const double f = M[r][p] / M[p][p];
            for (int k = p; k < 5; ++k) M[r][k] -= f * M[p][k];
        }
    }
    for (int k = 0; k < 4; ++k) c[4 + k] = M[k][4] / M[k][k];
    memset(out, 0, sizeof *out);
    out->t0 = t0;
    out->T = T;
    memcpy(out->c, c, sizeof c);
    out->degree = 7;
    out->tag = -1;
    return srt_segment_check(out);
}

/* ------------------------------------------------------------------------------ the cycle */
static void latch(srt_servo *S, int32_t i, int32_t reason, int32_t origin)
{
    srt_servo_axis *A = &S->axis[i];
    if (A->mode == SRT_AX_FAULT) return;
    A->mode = SRT_AX_FAULT;
    A->fault = reason;
    A->fault_axis = origin;
    A->fault_tick = S->tick_cycle;
    A->engaged = 0;
    switch (reason) {
    case SRT_CAN_GUARD_FEEDBACK: A->fault_value = A->io->missing; break;
    case SRT_CAN_GUARD_FOLLOWING: A->fault_value = A->out.error; break;
    case SRT_CAN_GUARD_SATURATED: A->fault_value = A->io->saturated; break;
    case SRT_CAN_GUARD_DRIVE_FAULT: A->fault_value = A->io->fb.statusword; break;
    case SRT_FAULT_OVERRUN: A->fault_value = S->overrun_streak; break;
    default: A->fault_value = 0.0; break;
    }
}

static void hold_here(srt_servo_axis *A)
{
    const srt_state h = {.q = A->out.ref.q};
    srt_queue_reset(&A->ax->queue, A->res.t, &h);
}

/* One command for one axis (c->arg of a STOP: its minimum duration, s). */
static void apply_one(srt_servo_axis *A, const srt_servo_cmd *c)
{
    switch (c->kind) {
    case SRT_CMD_ENABLE:
        if (A->mode == SRT_AX_OFF) {
            A->mode = SRT_AX_RUN;
            A->engaged = 0;
        }
        break;
    case SRT_CMD_DISABLE:
        if (A->mode != SRT_AX_FAULT) {
            A->mode = SRT_AX_OFF;
            A->engaged = 0;
        }
        break;
    case SRT_CMD_STOP:
        if (A->mode == SRT_AX_RUN && A->engaged) {
            srt_segment seg;
            const srt_state from = A->out.ref;
            const double t0 = A->res.t;    /* the last tick's time and reference */
            hold_here(A);
            if (fabs(from.v) >= 1e-9 || fabs(from.a) >= 1e-9) {
                const double t_min = isfinite(c->arg) && c->arg > 0.0 ? c->arg : 0.0;
                if (srt_servo_plan_stop(&from, t0, A->stop_acc, A->stop_jerk, A->q_min, A->q_max,
                                        t_min, &seg) == SRT_OK)
                    srt_queue_push(&A->ax->queue, &seg);
            }
            A->mode = SRT_AX_STOPPING;
        }
        break;
    case SRT_CMD_QUICK_STOP:
        if (A->mode == SRT_AX_RUN || A->mode == SRT_AX_STOPPING) {
            A->mode = SRT_AX_QUICKSTOP;
            A->engaged = 0;
        }
        break;
    case SRT_CMD_FAULT_RESET:
        if (A->mode == SRT_AX_FAULT) {
            A->mode = SRT_AX_OFF;
            A->fault = SRT_FAULT_NONE;
            A->fault_axis = -1;
            A->pending_fault = 0;
            A->io->missing = 0;
            A->io->saturated = 0;
        }
        break;
    case SRT_CMD_FAULT:
        if (A->mode != SRT_AX_FAULT && !A->pending_fault)
            A->pending_fault = c->arg_i > 0 ? c->arg_i : SRT_FAULT_EXTERNAL;
        break;
    case SRT_CMD_FEEDFORWARD:
        A->ax->ff_enabled = c->arg_i ? 1 : 0;
        break;
    case SRT_CMD_HOLD:
        if (A->engaged) hold_here(A);
        break;
    default:
        break;
    }
}

/* Take axis i's excitation request (its slot was filled before the command was posted). */
static void take_excite(srt_servo *S, int32_t i)
{
    srt_servo_axis *A = &S->axis[i];
    A->exc = S->exc_req[i];
    A->exc_state = A->exc.n ? SRT_EXC_ARMED : SRT_EXC_IDLE;
    A->exc_limit = SRT_EXC_LIMIT_NONE;
    A->exc_first = A->exc_index = 0;
    A->exc_value = 0.0;
    __atomic_store_n(&S->exc_req_busy[i], 0, __ATOMIC_RELEASE);
}

static void apply_commands(srt_servo *S)
{
    uint32_t head = S->cmd_head;
    const uint32_t tail = ld_acq(&S->cmd_tail);
    while (head != tail) {
        const srt_servo_cmd *c = &S->cmd[head & (SRT_SERVO_CMD_CAP - 1)];
        if (c->kind == SRT_CMD_EXCITE) {
            if (c->axis >= 0 && c->axis < S->n_axes) take_excite(S, c->axis);
        } else if (c->axis < 0) {
            for (int32_t i = 0; i < S->n_axes; ++i) apply_one(&S->axis[i], c);
        } else if (c->axis < S->n_axes) {
            apply_one(&S->axis[c->axis], c);
        }
        S->cmd_gen = c->gen;
        ++S->cmds;
        ++head;
    }
    st_rel(&S->cmd_head, head);
}

static void push_frame(srt_servo *S, int32_t bus, const srt_rx_frame *f, int64_t stamp)
{
    const uint32_t tail = S->frm_tail;
    ++S->frames_rx;
    if (tail - ld_acq(&S->frm_head) >= SRT_SERVO_FRAME_CAP) {
        ++S->frames_lost;
        return;
    }
    srt_servo_frame *o = &S->frm[tail & (SRT_SERVO_FRAME_CAP - 1)];
    o->bus = bus;
    o->can_id = f->id;
    o->len = f->len;
    memcpy(o->data, f->data, 8);
    o->stamp_ns = stamp;
    st_rel(&S->frm_tail, tail + 1);
}

/* One received frame of bus b: a TPDO to its axis, our own looped back, or the frame ring.
 * An EMCY of an axis' drive (error code != 0: not "error reset") also faults the axis in this
 * cycle; the frame ring gives its code to the Python side. */
static void take_frame(srt_servo *S, int32_t b, const srt_rx_frame *f, int64_t stamp)
{
    srt_servo_bus *B = &S->bus[b];
    ++B->frames_in;
    if (f->eff || f->rtr || f->err) return;   /* not CANopen's */
    for (int32_t i = 0; i < S->n_axes; ++i) {
        srt_servo_axis *A = &S->axis[i];
        if (A->bus != b) continue;
        const int k = srt_canio_tpdo_index(A->io, f->id);
        if (k >= 0) {
            srt_canio_take(A->io, (uint32_t)k, f, stamp, &S->got[i]);
            return;
        }
        if (f->id == EMCY_COB + (uint32_t)A->io->node_id && f->len == 8
            && (f->data[0] | f->data[1]) && A->mode != SRT_AX_FAULT && !A->pending_fault)
            A->pending_fault = SRT_FAULT_EMCY;
        if (B->transport == SRT_CAN_TR_UDPMC && srt_canio_is_rpdo(A->io, f->id)) {
            ++B->own;
            return;
        }
    }
    if (B->transport == SRT_CAN_TR_UDPMC && f->id == SYNC_COB) {
        ++B->own;
        return;
    }
    push_frame(S, b, f, stamp);
}

/* The SYNC that went out on bus b counts from now on: each of its axes owes one more TPDO1. */
static void sync_counts(srt_servo *S, int32_t b)
{
    srt_servo_bus *B = &S->bus[b];
    if (!B->sync_pending) return;
    B->sync_pending = 0;
    for (int32_t i = 0; i < S->n_axes; ++i)
        if (S->axis[i].bus == b) srt_canio_sync_sent(S->axis[i].io);
}

/* Drain bus b into S->got, a batch per system call: 0, or -1 with errno on a receive error.
 * A frame that arrived before the last SYNC went out (its kernel timestamp says so; a tick
 * computed ahead reads the bus only after the SYNC) is weighed against the SYNCs before it:
 * a late or repeated answer is not taken for the answer to that SYNC. */
static int drain_bus(srt_servo *S, int32_t b)
{
    srt_servo_bus *B = &S->bus[b];
    const srt_link l = {B->fd, B->transport, B->dest_len, B->dest};
    srt_rx_frame f[SRT_LINK_BATCH];
    int32_t kind[SRT_LINK_BATCH];
    int64_t rt[SRT_LINK_BATCH];
    for (;;) {
        const int n = srt_link_rx_batch(&l, f, kind, rt, SRT_LINK_BATCH);
        if (n < 0) return -1;
        const int64_t stamp = srt_rt_now_ns();
        for (int k = 0; k < n; ++k) {
            if (B->sync_pending && (rt[k] == 0 || rt[k] >= B->sync_rt_ns)) sync_counts(S, b);
            if (kind[k] == 2) ++B->dropped;
            else take_frame(S, b, &f[k], stamp);
        }
        if (n < SRT_LINK_BATCH) {
            sync_counts(S, b);          /* what comes from now on came after it */
            return 0;
        }
    }
}

/* A TPDO1 owed by an axis (the cycle waits for it up to wait_ns); with `all` (what
 * srt_servo_prepare waits for), also the first answer of a drive and the other TPDOs sent
 * after every SYNC of one that has answered before. */
static int waiting_for(const srt_servo *S, int all)
{
    for (int32_t i = 0; i < S->n_axes; ++i) {
        const srt_canio *io = S->axis[i].io;
        if (srt_canio_owed(io)) return 1;
        if (!all) continue;
        if (io->answers < io->syncs) return 1;
        if (io->feedback_seen && (S->got[i] & io->tpdo_sync_mask) != io->tpdo_sync_mask)
            return 1;
    }
    return 0;
}

static void bus_failed(srt_servo *S, int32_t b)
{
    S->bus_err[b] = errno ? errno : EIO;
    S->bus[b].last_errno = S->bus_err[b];
}

/* Drain every bus into S->got; then, while waiting_for(S, all), poll them until `until`. */
static void receive(srt_servo *S, int64_t until, int all)
{
    for (int32_t b = 0; b < S->n_buses; ++b)
        if (drain_bus(S, b) < 0) bus_failed(S, b);
    struct pollfd pfd[SRT_SERVO_MAX_BUSES];
    while (waiting_for(S, all)) {
        const int64_t left = until - srt_rt_now_ns();
        if (left <= 0) return;
        for (int32_t b = 0; b < S->n_buses; ++b)
            pfd[b] = (struct pollfd){.fd = S->bus[b].fd, .events = POLLIN};
        const struct timespec ts = {.tv_sec = left / NS_PER_S, .tv_nsec = left % NS_PER_S};
        const int r = ppoll(pfd, (nfds_t)S->n_buses, &ts, NULL);
        if (r < 0 && errno == EINTR) continue;
        if (r <= 0) return;
        for (int32_t b = 0; b < S->n_buses; ++b) {
            if (pfd[b].revents & (POLLERR | POLLHUP | POLLNVAL)) return;
            if ((pfd[b].revents & POLLIN) && drain_bus(S, b) < 0) {
                bus_failed(S, b);
                return;
            }
        }
    }
}

/* Before the tick: an armed excitation starts at its tick (its gains first). */
static void excite_begin(srt_servo_axis *A, uint64_t index)
{
    if (A->exc_state != SRT_EXC_ARMED || index < A->exc.start_index) return;
    if (index > A->exc.start_index) {
        A->exc_state = SRT_EXC_LATE;
        return;
    }
    if (A->exc.set_pid) A->ax->pid.p = A->exc.pid;
    A->exc_state = SRT_EXC_ACTIVE;
    A->exc_first = index;
}

/* After the tick: the limits, then this tick's excitation added to the command. */
static void excite_end(srt_servo_axis *A, uint64_t index)
{
    A->exc_tau = 0.0;
    if (A->exc_state != SRT_EXC_ACTIVE) return;
    srt_servo_excite *E = &A->exc;
    const uint64_t k = index - E->start_index;
    A->exc_index = index;
    srt_can_result *r = &A->res;
    if (k >= E->n) {
        A->exc_state = SRT_EXC_DONE;
        return;
    }
    /* a torque table: only a CST axis sends torque (the drive closes the loops otherwise) */
    if (A->mode != SRT_AX_RUN || !r->ticked || r->tick_rc < 0 || r->guard ||
        A->io->mode != SRT_MODE_CST) {
        A->exc_state = SRT_EXC_ABORTED;
        return;
    }
    const double q = A->io->meas, exc = E->table[k];
    const double cmd = A->out.tau + exc;
    int32_t limit = SRT_EXC_LIMIT_NONE;
    double value = 0.0;
    if (!(fabs(q - E->center) <= E->window)) {
        limit = SRT_EXC_LIMIT_WINDOW;
        value = q - E->center;
    } else if (!(fabs(A->v_meas) <= E->v_max)) {
        limit = SRT_EXC_LIMIT_VELOCITY;
        value = A->v_meas;
    } else if (!(fabs(cmd) <= E->tau_max)) {
        limit = SRT_EXC_LIMIT_TORQUE;
        value = cmd;
    }
    if (limit != SRT_EXC_LIMIT_NONE) {
        /* this tick sends no torque; from the next one the loop holds where the axis is */
        const srt_state h = {.q = q};
        srt_queue_reset(&A->ax->queue, r->t, &h);
        A->out.tau = 0.0;
        r->torque_permille = 0;
        A->exc_state = SRT_EXC_STOPPED;
        A->exc_limit = limit;
        A->exc_value = value;
        return;
    }
    int32_t permille = 0;
    if (srt_canio_permille(A->io, cmd, &permille) != SRT_OK) {
        A->exc_state = SRT_EXC_ABORTED;
        return;
    }
    A->out.tau = cmd;
    A->exc_tau = exc;
    r->torque_permille = permille;
    if (k + 1 == E->n) A->exc_state = SRT_EXC_DONE;
}

static void step_axis(srt_servo *S, int32_t i, double t, uint32_t got)
{
    srt_servo_axis *A = &S->axis[i];
    srt_canio *io = A->io;
    if (A->pending_fault) {
        latch(S, i, A->pending_fault, i);
        A->pending_fault = 0;
    }
    const int32_t ds = srt_cia402_state(io->fb.statusword);
    const int run = A->mode == SRT_AX_RUN || A->mode == SRT_AX_STOPPING;
    uint32_t cw_idle = SRT_CWV_SHUTDOWN;
    if (run)
        srt_cia402_controlword(ds, SRT_DS_OPERATION_ENABLED, A->cw_prev, &cw_idle);
    else if (A->mode == SRT_AX_OFF)
        srt_cia402_controlword(ds, SRT_DS_READY_TO_SWITCH_ON, A->cw_prev, &cw_idle);
    else if (A->mode == SRT_AX_QUICKSTOP)
        cw_idle = SRT_CWV_QUICK_STOP;
    memset(&A->res, 0, sizeof A->res);
    A->res.t = t;
    const uint64_t index = (uint64_t)llround(t / S->period_s);
    excite_begin(A, index);
    srt_canio_step(io, A->ax, &A->out, t, run, A->engaged, cw_idle, got, &A->res);
    A->v_meas = (double)io->fb.velocity * io->rad_per_count / (io->link_side ? io->gear_ratio : 1.0);
    excite_end(A, index);
    const srt_can_result *r = &A->res;
    A->engaged = r->ticked && r->tick_rc >= 0;
    if (r->ticked) ++A->ticks;
    if (r->stale) ++A->stale_ticks;
    if (r->guard != SRT_CAN_GUARD_NONE) {
        latch(S, i, r->guard, i);
    } else if (A->mode == SRT_AX_STOPPING && r->ticked && r->tick_rc == SRT_HOLD &&
               srt_queue_depth(&A->ax->queue) == 0) {
        A->mode = SRT_AX_RUN;
    } else if (A->mode == SRT_AX_QUICKSTOP &&
               (ds == SRT_DS_SWITCH_ON_DISABLED || ds == SRT_DS_READY_TO_SWITCH_ON)) {
        A->mode = SRT_AX_OFF;
    }
}

/* Every axis of bus b takes synchronous RPDOs only: they may go out before the SYNC. */
static int rpdos_ahead(const srt_servo *S, int32_t b)
{
    for (int32_t i = 0; i < S->n_axes; ++i)
        if (S->axis[i].bus == b && !S->axis[i].io->rpdo_sync) return 0;
    return 1;
}

enum { SEND_RPDOS = 1, SEND_SYNC = 2 };

/* The RPDOs of bus b's axes and/or its SYNC, in that order (one system call per
 * SRT_LINK_BATCH frames). */
static void send_bus(srt_servo *S, int32_t b, int final, int what)
{
    srt_servo_bus *B = &S->bus[b];
    const srt_link l = {B->fd, B->transport, B->dest_len, B->dest};
    enum { CAP = SRT_SERVO_MAX_AXES * SRT_CAN_MAX_RPDO + 1 };
    uint32_t cob[CAP], len[CAP];
    uint8_t data[CAP][8];
    uint32_t n = 0;
    for (int32_t i = 0; i < S->n_axes && (what & SEND_RPDOS); ++i) {
        srt_servo_axis *A = &S->axis[i];
        if (A->bus != b) continue;
        n += srt_canio_rpdos(A->io, &A->res, final, cob + n, len + n, data + n);
        A->cw_prev = final ? SRT_CWV_SHUTDOWN : (uint16_t)A->res.controlword;
    }
    if (what & SEND_SYNC) {
        uint8_t counter = 0;
        if (B->sync_overflow >= 2) counter = (uint8_t)(B->sync_index + 1);
        cob[n] = SYNC_COB;
        len[n] = counter ? 1 : 0;
        memset(data[n], 0, 8);
        data[n][0] = counter;
        ++n;
    }
    if (!n) return;
    if (what & SEND_SYNC) {
        sync_counts(S, b);              /* the one before, if no frame came since */
        struct timespec now;
        clock_gettime(CLOCK_REALTIME, &now);
        B->sync_rt_ns = (int64_t)now.tv_sec * NS_PER_S + now.tv_nsec;
    }
    int sent = 0;                       /* in batches of SRT_LINK_BATCH, in order */
    for (uint32_t k = 0; k < n; k += SRT_LINK_BATCH) {
        const uint32_t m = n - k < SRT_LINK_BATCH ? n - k : SRT_LINK_BATCH;
        const int w = srt_link_send_batch(&l, cob + k, len + k, (const uint8_t(*)[8])(data + k), m);
        if (w > 0) sent += w;
        if (w < (int)m) break;
    }
    if (sent == 0 && n) sent = -1;
    if (sent < (int)n) {
        B->send_errors += n - (uint32_t)(sent > 0 ? sent : 0);
        B->last_errno = errno;
    }
    if (sent > 0) B->frames_out += (uint64_t)sent;
    if (!(what & SEND_SYNC)) return;
    if (sent == (int)n) B->sync_pending = 1;   /* counted by the next drain (sync_counts) */
    if (B->sync_overflow >= 2) B->sync_index = (B->sync_index + 1) % B->sync_overflow;
}

static void publish(srt_servo *S, const srt_tick_timing *tm, double t, int64_t sync_ns,
                    int64_t work_ns)
{
    srt_servo_status *st = &S->status;
    const uint32_t seq = st->seq;
    __atomic_store_n(&st->seq, seq + 1, __ATOMIC_RELAXED);
    __atomic_thread_fence(__ATOMIC_RELEASE);
    st->running = __atomic_load_n(&S->running, __ATOMIC_RELAXED);
    st->cycles = S->cycles;
    st->index = tm->index;
    st->t = t;
    st->cmd_gen = S->cmd_gen;
    st->cmds = S->cmds;
    st->overruns = S->loop.overruns;
    st->missed = S->loop.missed;
    st->overrun_streak = S->overrun_streak;
    st->rt_warn = S->rt_warn;
    st->thread_errno = S->thread_errno;
    st->n_axes = S->n_axes;
    st->latency_ns = tm->latency_ns;
    st->sync_out_ns = sync_ns;
    st->work_ns = work_ns;
    st->ahead_ticks = S->ahead_ticks;
    st->early_late = S->loop.early_late;
    st->tel_lost = S->tel_lost;
    st->frames_lost = S->frames_lost;
    st->frames_rx = S->frames_rx;
    uint64_t se = 0;
    for (int32_t b = 0; b < S->n_buses; ++b) se += S->bus[b].send_errors;
    st->send_errors = se;
    for (int32_t i = 0; i < S->n_axes; ++i) {
        const srt_servo_axis *A = &S->axis[i];
        const srt_canio *io = A->io;
        srt_servo_axis_status *a = &st->ax[i];
        a->ref = A->out.ref;
        a->meas = io->meas;
        a->error = A->out.error;
        a->tau = A->res.ticked && !A->res.guard ? A->out.tau : 0.0;
        a->tau_ff = A->out.tau_ff;
        a->link_q = io->fb.link_q;
        a->link_acc = io->fb.link_acc;
        a->t_end = A->ax->queue.tail_t_end;
        a->statusword = io->fb.statusword;
        a->controlword = A->cw_prev;
        a->mode = A->mode;
        a->drive_state = srt_cia402_state(io->fb.statusword);
        a->fault = A->fault;
        a->fault_axis = A->fault_axis;
        a->fault_tick = A->fault_tick;
        a->fault_value = A->fault_value;
        a->engaged = A->engaged;
        a->tick_status = A->res.ticked ? A->res.tick_rc : SRT_HOLD;
        a->depth = srt_queue_depth(&A->ax->queue);
        a->missing = io->missing;
        a->fresh = A->res.fresh;
        a->ff_enabled = A->ax->ff_enabled;
        a->guard = A->res.guard;
        a->torque_permille = A->res.torque_permille;
        a->stale_ticks = A->stale_ticks;
        a->ticks = A->ticks;
        a->tpdos = io->stats.tpdos;
        a->incomplete = io->stats.incomplete;
        a->v_meas = A->v_meas;
        a->exc_state = A->exc_state;
        a->exc_limit = A->exc_limit;
        a->exc_first = A->exc_first;
        a->exc_index = A->exc_index;
        a->exc_value = A->exc_value;
    }
    __atomic_store_n(&st->seq, seq + 2, __ATOMIC_RELEASE);
}

static void record(srt_servo *S, const srt_tick_timing *tm, int64_t sync_ns)
{
    uint32_t tail = S->tel_tail;
    const uint32_t head = ld_acq(&S->tel_head);
    for (int32_t i = 0; i < S->n_axes; ++i) {
        if (tail - head >= SRT_SERVO_TEL_CAP) {
            S->tel_lost += (uint64_t)(S->n_axes - i);
            break;
        }
        const srt_servo_axis *A = &S->axis[i];
        srt_servo_sample *o = &S->tel[tail & (SRT_SERVO_TEL_CAP - 1)];
        o->index = tm->index;
        o->ref_q = A->out.ref.q;
        o->ref_v = A->out.ref.v;
        o->ref_a = A->out.ref.a;
        o->ref_j = A->out.ref.j;
        o->ref_s = A->out.ref.s;
        o->q_cmp = A->out.q_cmp;
        o->tau_p = A->out.tau_p;
        o->tau_i = A->out.tau_i;
        o->tau_d = A->out.tau_d;
        o->meas = A->io->meas;
        o->error = A->out.error;
        o->tau = A->res.ticked && !A->res.guard ? A->out.tau : 0.0;
        o->tau_ff = A->out.tau_ff;
        o->link_q = A->io->fb.link_q;
        o->link_acc = A->io->fb.link_acc;
        o->latency_ns = tm->latency_ns;
        o->sync_ns = sync_ns;
        o->axis = i;
        o->mode = A->mode;
        o->tick_status = A->res.ticked ? A->res.tick_rc : SRT_HOLD;
        o->fresh = A->res.fresh;
        o->stale = A->res.stale;
        o->guard = A->res.guard;
        o->v_meas = A->v_meas;
        o->tau_exc = A->exc_tau;
        o->torque_permille = A->res.torque_permille;
        o->exc_state = A->exc_state;
        ++tail;
    }
    st_rel(&S->tel_tail, tail);
}

static void fault_groups(srt_servo *S);

/* Steps 3-4 of the tick of time t on what receive() read (S->got, S->bus_err, then cleared). */
static void compute(srt_servo *S, double t)
{
    const int64_t c0 = srt_rt_now_ns();
    for (int32_t i = 0; i < S->n_axes; ++i) {
        if (S->bus_err[S->axis[i].bus]) S->axis[i].pending_fault = SRT_FAULT_SYS;
        step_axis(S, i, t, S->got[i]);
    }
    memset(S->got, 0, sizeof S->got);
    memset(S->bus_err, 0, sizeof S->bus_err);
    fault_groups(S);
    srt_hist_add(&S->compute_hist, srt_rt_now_ns() - c0);
}

/* Fault groups: every axis of a faulted axis' group stops in this same cycle; a faulted
 * axis sends no torque and the fault controlword. */
static void fault_groups(srt_servo *S)
{
    for (int32_t i = 0; i < S->n_axes; ++i) {
        const srt_servo_axis *A = &S->axis[i];
        if (A->mode != SRT_AX_FAULT || A->fault == SRT_FAULT_GROUP) continue;
        for (int32_t k = 0; k < S->n_axes; ++k)
            if (k != i && S->axis[k].group == A->group) latch(S, k, SRT_FAULT_GROUP, i);
    }
    for (int32_t i = 0; i < S->n_axes; ++i) {
        srt_servo_axis *A = &S->axis[i];
        if (A->mode == SRT_AX_FAULT) {
            A->res.controlword = A->io->cw_fault;
            A->res.torque_permille = 0;
        }
    }
}

/* Overruns in a row: FAULT on every axis after overrun_fault_after of them. */
static int count_overrun(srt_servo *S, const srt_tick_timing *tm)
{
    if (!tm->overrun) {
        S->overrun_streak = 0;
        return 0;
    }
    ++S->overrun_streak;
    if (!S->overrun_fault_after || S->overrun_streak < (uint32_t)S->overrun_fault_after)
        return 0;
    for (int32_t i = 0; i < S->n_axes; ++i) latch(S, i, SRT_FAULT_OVERRUN, -1);
    return 1;
}

int srt_servo_cycle(srt_servo *S, const srt_tick_timing *tm)
{
    if (!S || !tm) return SRT_E_ARG;
    const int64_t start = srt_rt_now_ns();
    const double t = (double)tm->index * S->period_s;
    ++S->cycles;
    S->tick_cycle = S->cycles;
    const int ahead = S->ahead_ready && S->ahead_index == tm->index;
    if (!ahead) S->rpdos_sent = 0;   /* a skipped deadline's: this tick's go out */
    if (S->ahead_ready && !ahead) {
        /* computed for a deadline that was skipped: its TPDOs are the newest, as fresh for
         * this tick as they would have been without computing ahead */
        for (int32_t i = 0; i < S->n_axes; ++i) S->got[i] |= S->ahead_got[i];
    }
    S->ahead_ready = 0;
    if (ahead) {
        /* computed by srt_servo_prepare: only an overrun run can still stop it (its RPDOs
         * go again, with no torque, before the SYNC); what comes in meanwhile (a late TPDO,
         * an EMCY) is read after the SYNC, by the next tick, by its arrival time */
        ++S->ahead_ticks;
        if (count_overrun(S, tm)) {
            fault_groups(S);
            S->rpdos_sent = 0;
        }
    } else {
        apply_commands(S);
        count_overrun(S, tm);
        receive(S, start + S->wait_ns, 0);
        compute(S, t);
    }
    for (int32_t b = 0; b < S->n_buses; ++b)
        send_bus(S, b, 0, S->rpdos_sent & (1u << b) ? SEND_SYNC : SEND_RPDOS | SEND_SYNC);
    S->rpdos_sent = 0;
    const int64_t done = srt_rt_now_ns();
    const int64_t sync_ns = done - tm->deadline_ns;
    srt_hist_add(&S->sync_hist, sync_ns);
    if (S->buf_sync && S->buf_cap) S->buf_sync[(S->cycles - 1) % S->buf_cap] = sync_ns;
    record(S, tm, sync_ns);
    publish(S, tm, t, sync_ns, srt_rt_now_ns() - start);
    return SRT_OK;
}

int srt_servo_prepare(srt_servo *S, uint64_t index, int64_t deadline_ns)
{
    if (!S) return SRT_E_ARG;
    S->ahead_ready = 0;
    if (S->ahead_ns <= 0) return 0;
    S->tick_cycle = S->cycles + 1;
    apply_commands(S);
    receive(S, deadline_ns - S->ahead_ns, 1);
    if (waiting_for(S, 0)) return 0;     /* the cycle reads on and decides at the deadline */
    memcpy(S->ahead_got, S->got, sizeof S->got);
    compute(S, (double)index * S->period_s);
    S->ahead_index = index;
    S->ahead_ready = 1;
    for (int32_t b = 0; b < S->n_buses; ++b)
        if (rpdos_ahead(S, b)) {
            send_bus(S, b, 0, SEND_RPDOS);
            S->rpdos_sent |= 1u << b;
        }
    return 1;
}

/* ------------------------------------------------------------------------------ the thread */
static void *servo_main(void *arg)
{
    srt_servo *S = arg;
    pthread_setname_np(pthread_self(), "srt-servo");
    if (S->cpu >= 0) {
        cpu_set_t set;
        CPU_ZERO(&set);
        CPU_SET(S->cpu, &set);
        if (pthread_setaffinity_np(pthread_self(), sizeof set, &set) != 0)
            S->rt_warn |= SRT_SV_WARN_AFFINITY;
    }
    if (S->mlock && mlockall(MCL_CURRENT | MCL_FUTURE) != 0) S->rt_warn |= SRT_SV_WARN_MLOCK;
    srt_rt_prefault_stack(65536);
    srt_rtloop_start(&S->loop);
    __atomic_store_n(&S->running, 1, __ATOMIC_RELEASE);
    srt_tick_timing tm;
    memset(&tm, 0, sizeof tm);
    while (!__atomic_load_n(&S->stop_flag, __ATOMIC_ACQUIRE)) {
        if (srt_rtloop_wait(&S->loop, 0, &tm) != SRT_OK) {
            S->thread_errno = errno ? errno : EINVAL;
            break;
        }
        srt_servo_cycle(S, &tm);
        srt_servo_prepare(S, tm.index + 1, tm.deadline_ns + S->loop.period_ns);
    }
    /* the last frames: no torque, shutdown, to every axis */
    for (int32_t b = 0; b < S->n_buses; ++b) send_bus(S, b, 1, SEND_RPDOS | SEND_SYNC);
    srt_rtloop_finish(&S->loop, 0);
    __atomic_store_n(&S->running, 0, __ATOMIC_RELEASE);
    publish(S, &tm, (double)tm.index * S->period_s, S->status.sync_out_ns, 0);
    __atomic_store_n(&S->ended, 1, __ATOMIC_RELEASE);
    return NULL;
}

int srt_servo_start(srt_servo *S)
{
    if (!S) return SRT_E_ARG;
    if (S->started) return SRT_E_STATE;
    int32_t refused = 0;
    /* the stack: more than srt_rt_prefault_stack's 256 KiB buffer */
    const int rc = srt_rt_thread_start(servo_main, S, S->rt_priority, 1u << 20, &refused,
                                       &S->thread);
    if (refused) S->rt_warn |= SRT_SV_WARN_FIFO;
    if (rc != SRT_OK) return rc;
    S->started = 1;
    return SRT_OK;
}

int srt_servo_stop(srt_servo *S)
{
    if (!S) return SRT_E_ARG;
    if (S->started != 1) return SRT_OK;
    __atomic_store_n(&S->stop_flag, 1, __ATOMIC_RELEASE);
    srt_rt_thread_join(&S->thread);
    S->started = 2;
    return SRT_OK;
}

/* ------------------------------------------------------------------------------ the rings */
static int post_cmd(srt_servo *S, const srt_servo_cmd *cmd)
{
    const uint32_t tail = S->cmd_tail;
    if (tail - ld_acq(&S->cmd_head) >= SRT_SERVO_CMD_CAP) return SRT_E_FULL;
    S->cmd[tail & (SRT_SERVO_CMD_CAP - 1)] = *cmd;
    st_rel(&S->cmd_tail, tail + 1);
    return SRT_OK;
}

int srt_servo_post(srt_servo *S, const srt_servo_cmd *cmd)
{
    /* SRT_CMD_EXCITE only through srt_servo_post_excite (it fills the request slot) */
    if (!S || !cmd || cmd->kind < SRT_CMD_ENABLE || cmd->kind > SRT_CMD_HOLD) return SRT_E_ARG;
    if (cmd->axis < -1 || cmd->axis >= S->n_axes) return SRT_E_ARG;
    return post_cmd(S, cmd);
}

int srt_servo_post_excite(srt_servo *S, int32_t i, const srt_servo_excite *e, uint64_t gen)
{
    if (!S || !e || i < 0 || i >= S->n_axes) return SRT_E_ARG;
    if (e->n) {
        srt_pid check;
        if (!e->table) return SRT_E_ARG;
        if (!(isfinite(e->center) && e->window > 0.0 && e->v_max > 0.0 && e->tau_max > 0.0) ||
            isnan(e->window) || isnan(e->v_max) || isnan(e->tau_max))
            return SRT_E_ARG;
        if (e->set_pid && srt_pid_init(&check, &e->pid) != SRT_OK) return SRT_E_ARG;
        for (uint32_t k = 0; k < e->n; ++k)
            if (!isfinite(e->table[k])) return SRT_E_ARG;
    }
    if (__atomic_load_n(&S->exc_req_busy[i], __ATOMIC_ACQUIRE)) return SRT_E_FULL;
    S->exc_req[i] = *e;
    __atomic_store_n(&S->exc_req_busy[i], 1, __ATOMIC_RELAXED);
    const srt_servo_cmd c = {.gen = gen, .kind = SRT_CMD_EXCITE, .axis = i};
    const int rc = post_cmd(S, &c);
    if (rc != SRT_OK) __atomic_store_n(&S->exc_req_busy[i], 0, __ATOMIC_RELAXED);
    return rc;
}

int srt_servo_read_status(const srt_servo *S, srt_servo_status *out)
{
    if (!S || !out) return SRT_E_ARG;
    for (int tries = 0;; ++tries) {
        const uint32_t s1 = __atomic_load_n(&S->status.seq, __ATOMIC_ACQUIRE);
        if (s1 & 1u) {
            sched_yield();
            continue;
        }
        memcpy(out, &S->status, sizeof *out);
        __atomic_thread_fence(__ATOMIC_ACQUIRE);
        const uint32_t s2 = __atomic_load_n(&S->status.seq, __ATOMIC_RELAXED);
        if (s1 == s2) return tries;
    }
}

uint32_t srt_servo_read_samples(srt_servo *S, srt_servo_sample *out, uint32_t cap)
{
    if (!S || !out) return 0;
    const uint32_t head = S->tel_head;
    const uint32_t tail = ld_acq(&S->tel_tail);
    uint32_t n = tail - head;
    if (n > cap) n = cap;
    for (uint32_t k = 0; k < n; ++k) out[k] = S->tel[(head + k) & (SRT_SERVO_TEL_CAP - 1)];
    st_rel(&S->tel_head, head + n);
    return n;
}

uint32_t srt_servo_read_frames(srt_servo *S, srt_servo_frame *out, uint32_t cap)
{
    if (!S || !out) return 0;
    const uint32_t head = S->frm_head;
    const uint32_t tail = ld_acq(&S->frm_tail);
    uint32_t n = tail - head;
    if (n > cap) n = cap;
    for (uint32_t k = 0; k < n; ++k) out[k] = S->frm[(head + k) & (SRT_SERVO_FRAME_CAP - 1)];
    st_rel(&S->frm_head, head + n);
    return n;
}
