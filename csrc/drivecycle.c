/* The simulated drive's cyclic path in C (see drivecycle_cdef.h). */
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>

#include "canlink.h"
#include "rtthread.h"

#define NS_PER_S 1000000000LL
#define UDP_RX_BUF 512
#define MAX_WAIT_NS 5000000LL       /* the thread looks at its stop flag at least this often */

#define COB_NMT 0x000u
#define COB_SDO_TX 0x580u
#define COB_HEARTBEAT 0x700u

#define CW_FAULT_RESET SRT_CW_FAULT_RESET        /* csrc/cia402_cdef.h: the one set */
#define CW_ENABLE_VOLTAGE SRT_CW_ENABLE_VOLTAGE
#define CW_QUICK_STOP SRT_CW_QUICK_STOP
#define SW_REMOTE SRT_SW_REMOTE
#define SW_INTERNAL_LIMIT SRT_SW_INTERNAL_LIMIT
#define SW_FOLLOWS_COMMAND SRT_SW_FOLLOWS_COMMAND

#define EMCY_COMMUNICATION 0x8100u
#define EMCY_PDO_LENGTH 0x8210u
#define EMCY_RPDO_TIMEOUT 0x8250u
#define EMCY_SYNC_LOSS 0x8700u
#define ERR_REG_GENERIC 0x01u
#define ERR_REG_COMMUNICATION 0x10u


_Static_assert(sizeof(pthread_t) <= sizeof(uint64_t), "pthread_t fits srt_drivecycle.thread");
_Static_assert(sizeof(struct can_frame) == 16, "struct can_frame is 16 bytes (CAN_MTU)");
_Static_assert(sizeof(struct sockaddr_in6) <= 28, "dest holds a sockaddr_in6");

/* CiA 402 commands (servo_rt.cia402.statemachine.Command). */
enum { CMD_SHUTDOWN, CMD_SWITCH_ON, CMD_ENABLE, CMD_DISABLE_VOLTAGE, CMD_QUICK_STOP,
       CMD_FAULT_RESET, CMD_NONE };

/* Statusword values per state (statemachine._SW_VALUE). */
static const uint32_t SW_VALUE[8] = {0x00, 0x40, 0x21, 0x23 | 0x10, 0x27 | 0x10, 0x07 | 0x10,
                                     0x0F | 0x10, 0x08};

/* ------------------------------------------------------------------ atomics, rings */
static uint32_t ld_acq(const uint32_t *p) { return __atomic_load_n(p, __ATOMIC_ACQUIRE); }
static void st_rel(uint32_t *p, uint32_t v) { __atomic_store_n(p, v, __ATOMIC_RELEASE); }

static void notify(srt_drivecycle *dc)
{
    if (dc->notify_fd >= 0) {
        const uint8_t b = 1;
        ssize_t w = write(dc->notify_fd, &b, 1);   /* a full pipe already wakes the reader */
        (void)w;
    }
}

static void publish(srt_drivecycle *dc);

static void push_rx(srt_drivecycle *dc, uint32_t cob, uint32_t len, const uint8_t *data,
                    int64_t stamp)
{
    const uint32_t head = dc->rx_head;
    if (head - ld_acq(&dc->rx_tail) >= SRT_DC_RX_CAP) {
        ++dc->stats.rx_lost;
        return;
    }
    srt_dc_rx *r = &dc->rx[head % SRT_DC_RX_CAP];
    r->can_id = cob;
    r->len = len;
    memcpy(r->data, data, 8);
    r->stamp_ns = stamp;
    publish(dc);            /* what Python reads when it handles the frame is no older */
    st_rel(&dc->rx_head, head + 1);
    ++dc->stats.to_python;
    notify(dc);
}

static void push_event(srt_drivecycle *dc, int32_t kind, int32_t reason, uint32_t code,
                       uint32_t reg, int64_t detail)
{
    const uint32_t head = dc->ev_head;
    if (head - ld_acq(&dc->ev_tail) >= SRT_DC_EV_CAP) {
        ++dc->stats.ev_lost;
        return;
    }
    srt_dc_event *e = &dc->ev[head % SRT_DC_EV_CAP];
    e->kind = kind;
    e->reason = reason;
    e->code = code;
    e->reg = reg;
    e->k = dc->k;
    e->detail = detail;
    st_rel(&dc->ev_head, head + 1);
    notify(dc);
}

int srt_dc_command(srt_drivecycle *dc, const srt_dc_cmd *c)
{
    if (!dc || !c) return SRT_E_ARG;
    const uint32_t head = dc->cmd_head;
    if (head - ld_acq(&dc->cmd_tail) >= SRT_DC_CMD_CAP) return SRT_E_FULL;
    dc->cmd[head % SRT_DC_CMD_CAP] = *c;
    st_rel(&dc->cmd_head, head + 1);
    return SRT_OK;
}

int srt_dc_pop_rx(srt_drivecycle *dc, srt_dc_rx *out)
{
    if (!dc || !out) return SRT_E_ARG;
    const uint32_t tail = dc->rx_tail;
    if (ld_acq(&dc->rx_head) == tail) return 0;
    *out = dc->rx[tail % SRT_DC_RX_CAP];
    st_rel(&dc->rx_tail, tail + 1);
    return 1;
}

int srt_dc_pop_event(srt_drivecycle *dc, srt_dc_event *out)
{
    if (!dc || !out) return SRT_E_ARG;
    const uint32_t tail = dc->ev_tail;
    if (ld_acq(&dc->ev_head) == tail) return 0;
    *out = dc->ev[tail % SRT_DC_EV_CAP];
    st_rel(&dc->ev_tail, tail + 1);
    return 1;
}

int srt_dc_pop_log(srt_drivecycle *dc, srt_dc_step *out, uint32_t cap)
{
    if (!dc || (!out && cap)) return SRT_E_ARG;
    uint32_t tail = dc->log_tail;
    const uint32_t head = ld_acq(&dc->log_head);
    uint32_t n = 0;
    while (tail != head && n < cap) out[n++] = dc->log[tail++ % SRT_DC_LOG_CAP];
    st_rel(&dc->log_tail, tail);
    return (int)n;
}

/* ------------------------------------------------------------------ set-up */
int srt_dc_init(srt_drivecycle *dc, int32_t fd, int32_t node_id)
{
    if (!dc || fd < 0 || node_id < 1 || node_id > 127) return SRT_E_ARG;
    memset(dc, 0, sizeof *dc);
    dc->fd = fd;
    dc->node_id = node_id;
    dc->notify_fd = -1;
    dc->nmt = SRT_DC_NMT_BOOTUP;
    dc->state = SRT_DC_S_SWITCH_ON_DISABLED;
    dc->last_counter = -1;
    dc->sync_ref_ns = -1;
    dc->sync_cob = 0x80;
    dc->period_us = 500;
    dc->rad_per_count = 2.0 * M_PI / 16384.0;
    dc->rated_torque = 1.0;
    dc->max_torque = 3000;
    dc->qs_option = 2;
    dc->max_wait_ns = MAX_WAIT_NS;
    dc->modes_mask = (1u << (SRT_MODE_CSP - 1)) | (1u << (SRT_MODE_CST - 1));
    const srt_dloop_gains g0 = {0.0, 0.0, 0.0};
    return srt_dloop_init(&dc->loop, &g0, 0.0);
}

int srt_dc_set_udp(srt_drivecycle *dc, int32_t family, const uint8_t *addr, uint32_t addr_len,
                   uint32_t port)
{
    if (!dc) return SRT_E_ARG;
    const int rc = srt_link_make_dest(family, addr, addr_len, port, dc->dest, &dc->dest_len);
    if (rc != SRT_OK) return rc;
    dc->transport = SRT_DC_TR_UDPMC;
    return SRT_OK;
}

static void measure(srt_drivecycle *dc)
{
    if (dc->plant_kind == SRT_DC_PLANT_RIGID) {
        const srt_dc_rigid *r = &dc->rigid;
        dc->m_q = r->q;
        dc->m_v = r->v;
        dc->m_tau = r->tau;
        dc->m_link_q = r->q / r->gear_ratio;
        dc->m_tip = r->r_acc * r->acc / r->gear_ratio;
    } else if (dc->plant_kind == SRT_DC_PLANT_C) {
        srt_plant_meas m;
        srt_plant_measure(&dc->plant, &m);
        dc->m_q = m.motor_q;
        dc->m_v = m.motor_v;
        dc->m_tau = dc->plant.tau;
        dc->m_link_q = m.link_q;
        dc->m_tip = dc->hd_tip ? m.tip_acc : 0.0;
    }
}

/* servo_rt.drive.plant_port.RigidInertia.step, operation for operation. */
static void rigid_step(srt_dc_rigid *r, double torque, double dt)
{
    const double tau = fmin(fmax(torque, -r->tau_max), r->tau_max);
    const double q0 = r->q, v0 = r->v;
    if (r->b > 0.0) {
        const double a = r->b / r->J;
        const double e = exp(-a * dt);
        const double v_inf = tau / r->b;
        r->v = v_inf + (v0 - v_inf) * e;
        r->q = q0 + v_inf * dt + (v0 - v_inf) * (1.0 - e) / a;
    } else {
        r->v = v0 + tau / r->J * dt;
        r->q = q0 + v0 * dt + 0.5 * tau / r->J * dt * dt;
    }
    r->tau = tau;
    r->acc = (tau - r->b * r->v) / r->J;
}

static void plant_reset(srt_drivecycle *dc)
{
    if (dc->plant_kind == SRT_DC_PLANT_RIGID) {
        dc->rigid.q = dc->rigid.v = dc->rigid.tau = dc->rigid.acc = 0.0;
    } else if (dc->plant_kind == SRT_DC_PLANT_C) {
        const double x[4] = {0.0, 0.0, 0.0, 0.0};
        srt_plant_set_state(&dc->plant, x, 0.0);
        dc->plant.tau = 0.0;
    }
    measure(dc);
}

static void plant_step(srt_drivecycle *dc, double tau, double dt)
{
    if (dc->plant_kind == SRT_DC_PLANT_RIGID) rigid_step(&dc->rigid, tau, dt);
    else if (dc->plant_kind == SRT_DC_PLANT_C) srt_plant_step(&dc->plant, tau, dt);
    measure(dc);
}

int srt_dc_set_plant(srt_drivecycle *dc, const srt_plant *p, int32_t hd_tip)
{
    if (!dc || !p || p->substeps < 1) return SRT_E_ARG;
    dc->plant = *p;
    dc->plant_kind = SRT_DC_PLANT_C;
    dc->hd_tip = hd_tip != 0;
    measure(dc);
    return SRT_OK;
}

int srt_dc_set_rigid(srt_drivecycle *dc, double J, double b, double gear_ratio, double r_acc,
                     double tau_max)
{
    if (!dc || !(J > 0.0) || !(b >= 0.0) || !(gear_ratio > 0.0) || !isfinite(r_acc)
        || !(tau_max > 0.0))
        return SRT_E_ARG;
    memset(&dc->rigid, 0, sizeof dc->rigid);
    dc->rigid.J = J;
    dc->rigid.b = b;
    dc->rigid.gear_ratio = gear_ratio;
    dc->rigid.r_acc = r_acc;
    dc->rigid.tau_max = tau_max;
    dc->plant_kind = SRT_DC_PLANT_RIGID;
    measure(dc);
    return SRT_OK;
}

/* ------------------------------------------------------------------ transport */
/* The frame I/O is the daemon's (canlink.h): SRT_DC_TR_* are SRT_CAN_TR_*. */
_Static_assert(SRT_DC_TR_RAW == SRT_CAN_TR_RAW && SRT_DC_TR_UDPMC == SRT_CAN_TR_UDPMC,
               "one set of transport codes");
typedef srt_rx_frame rx_frame;

static srt_link link_of(const srt_drivecycle *dc)
{
    return (srt_link){dc->fd, dc->transport, dc->dest_len, dc->dest};
}

/* 1 a frame, 0 nothing pending, 2 not a classic frame, -1 error (errno). */
static int rx_one(const srt_drivecycle *dc, rx_frame *f)
{
    memset(f->data, 0, sizeof f->data);
    const srt_link l = link_of(dc);
    return srt_link_rx(&l, f);
}

int srt_dc_send(srt_drivecycle *dc, uint32_t cob, const uint8_t *data, uint32_t len)
{
    if (!dc || cob > 0x7FF || len > 8 || (len && !data)) return SRT_E_ARG;
    if (dc->transport == SRT_DC_TR_UDPMC && !dc->dest_len) return SRT_E_STATE;
    const srt_link l = link_of(dc);
    return srt_link_send(&l, cob, len, data) == 0 ? SRT_OK : SRT_E_SYS;
}

/* ------------------------------------------------------------------ CiA 402 */
static int decode_command(uint32_t cw, uint32_t prev)
{
    if ((cw & CW_FAULT_RESET) && !(prev & CW_FAULT_RESET)) return CMD_FAULT_RESET;
    if (cw & CW_FAULT_RESET) return CMD_NONE;
    if (!(cw & CW_ENABLE_VOLTAGE)) return CMD_DISABLE_VOLTAGE;
    if (!(cw & CW_QUICK_STOP)) return CMD_QUICK_STOP;
    const uint32_t low = cw & 0x0F;
    if (low == 0x06 || low == 0x0E) return CMD_SHUTDOWN;
    if (low == 0x07) return CMD_SWITCH_ON;
    if (low == 0x0F) return CMD_ENABLE;
    return CMD_NONE;
}

static int apply_command(int s, int cmd, int qs_stays)
{
    switch (s) {
    case SRT_DC_S_FAULT:
        return cmd == CMD_FAULT_RESET ? SRT_DC_S_SWITCH_ON_DISABLED : s;
    case SRT_DC_S_SWITCH_ON_DISABLED:
        return cmd == CMD_SHUTDOWN ? SRT_DC_S_READY : s;
    case SRT_DC_S_READY:
        if (cmd == CMD_SWITCH_ON) return SRT_DC_S_SWITCHED_ON;
        if (cmd == CMD_ENABLE) return SRT_DC_S_OPERATION_ENABLED;
        if (cmd == CMD_DISABLE_VOLTAGE || cmd == CMD_QUICK_STOP) return SRT_DC_S_SWITCH_ON_DISABLED;
        return s;
    case SRT_DC_S_SWITCHED_ON:
        if (cmd == CMD_ENABLE) return SRT_DC_S_OPERATION_ENABLED;
        if (cmd == CMD_SHUTDOWN) return SRT_DC_S_READY;
        if (cmd == CMD_DISABLE_VOLTAGE || cmd == CMD_QUICK_STOP) return SRT_DC_S_SWITCH_ON_DISABLED;
        return s;
    case SRT_DC_S_OPERATION_ENABLED:
        if (cmd == CMD_SWITCH_ON) return SRT_DC_S_SWITCHED_ON;
        if (cmd == CMD_SHUTDOWN) return SRT_DC_S_READY;
        if (cmd == CMD_DISABLE_VOLTAGE) return SRT_DC_S_SWITCH_ON_DISABLED;
        if (cmd == CMD_QUICK_STOP) return SRT_DC_S_QUICK_STOP;
        return s;
    case SRT_DC_S_QUICK_STOP:
        if (cmd == CMD_DISABLE_VOLTAGE) return SRT_DC_S_SWITCH_ON_DISABLED;
        if (cmd == CMD_ENABLE && qs_stays) return SRT_DC_S_OPERATION_ENABLED;
        return s;
    default:
        return s;
    }
}

static int torque_on(const srt_drivecycle *dc)
{
    return dc->state == SRT_DC_S_OPERATION_ENABLED || dc->state == SRT_DC_S_QUICK_STOP;
}

static void update_statusword(srt_drivecycle *dc)
{
    uint32_t extra = SW_REMOTE;
    if (dc->state == SRT_DC_S_OPERATION_ENABLED
        && (dc->obj_i[SRT_DC_O_MODES_DISPLAY] != SRT_MODE_IP || (dc->prev_cw & SRT_CW_IP_ENABLE)))
        extra |= SW_FOLLOWS_COMMAND;     /* bit 12; in IP: ip mode active */
    if (dc->limited) extra |= SW_INTERNAL_LIMIT;
    dc->obj_i[SRT_DC_O_STATUSWORD] = (int64_t)(SW_VALUE[dc->state & 7] | extra);
}

/* units._sat: to nearest (ties to even, as Python's round), saturated; NaN -> 0. */
static int64_t sat_round(double x, int64_t lo, int64_t hi)
{
    if (isnan(x)) return 0;
    if (x <= (double)lo) return lo;
    if (x >= (double)hi) return hi;
    return (int64_t)nearbyint(x);
}

static void update_actuals(srt_drivecycle *dc)
{
    const double rpc = dc->rad_per_count;
    dc->obj_i[SRT_DC_O_POSITION] = sat_round(dc->m_q / rpc, INT32_MIN, INT32_MAX);
    dc->obj_i[SRT_DC_O_VELOCITY] = sat_round(dc->m_v / rpc, INT32_MIN, INT32_MAX);
    dc->obj_i[SRT_DC_O_TORQUE_ACTUAL] = sat_round(dc->m_tau * 1000.0 / dc->rated_torque,
                                                  INT16_MIN, INT16_MAX);
    dc->obj_f[SRT_DC_O_LINK_Q] = dc->m_link_q;
    dc->obj_f[SRT_DC_O_LINK_ACC] = dc->m_tip;
    update_statusword(dc);
}

static void fault(srt_drivecycle *dc, uint32_t code, int32_t reason, int64_t detail)
{
    if (dc->state == SRT_DC_S_FAULT) return;
    dc->state = SRT_DC_S_FAULT;
    dc->torque = 0.0;
    const uint32_t reg = ERR_REG_GENERIC | ((code & 0xF000u) == 0x8000u ? ERR_REG_COMMUNICATION : 0);
    dc->obj_i[SRT_DC_O_ERROR_CODE] = code;
    dc->obj_i[SRT_DC_O_ERROR_REGISTER] = reg;
    push_event(dc, SRT_DC_E_FAULT, reason, code, reg, detail);
    update_statusword(dc);
}

static void controlword(srt_drivecycle *dc, uint32_t cw)
{
    dc->obj_i[SRT_DC_O_CONTROLWORD] = cw;
    const int cmd = decode_command(cw, dc->prev_cw);
    dc->prev_cw = cw;
    const int nw = apply_command(dc->state, cmd, dc->qs_option >= 5);
    if (nw == SRT_DC_S_SWITCH_ON_DISABLED && dc->state == SRT_DC_S_FAULT) {
        dc->obj_i[SRT_DC_O_ERROR_CODE] = 0;
        dc->obj_i[SRT_DC_O_ERROR_REGISTER] = 0;
        push_event(dc, SRT_DC_E_FAULT_RESET, 0, 0, 0, 0);
    }
    if (nw == SRT_DC_S_OPERATION_ENABLED && dc->state != nw) {
        dc->missed = 0;
        dc->sync_ref_ns = -1;
        srt_dloop_reset(&dc->loop, dc->m_q);
    }
    dc->state = nw;
    update_statusword(dc);
}

static double permille_to_torque(const srt_drivecycle *dc, int64_t p)
{
    return (double)p * dc->rated_torque / 1000.0;
}

/* A mode of operation this drive runs and its 0x6502 lists. */
static int mode_ok(const srt_drivecycle *dc, int64_t m)
{
    if (m != SRT_MODE_IP && m != SRT_MODE_CSP && m != SRT_MODE_CSV && m != SRT_MODE_CST)
        return 0;
    return (int)((dc->modes_mask >> (m - 1)) & 1u);
}

/* 0x6060 -> 0x6061 once the drive runs it: at a cycle boundary (SYNC) while the loops run,
 * at once when the power stage is off. An unsupported mode (by RPDO) is not applied. */
static void apply_mode(srt_drivecycle *dc)
{
    const int64_t want = dc->obj_i[SRT_DC_O_MODES];
    if (want == dc->obj_i[SRT_DC_O_MODES_DISPLAY] || !mode_ok(dc, want)) return;
    dc->obj_i[SRT_DC_O_MODES_DISPLAY] = want;
    srt_dloop_reset(&dc->loop, dc->m_q);
}

static double torque_command(srt_drivecycle *dc)
{
    dc->limited = 0;
    if (!torque_on(dc)) return 0.0;
    const double limit = permille_to_torque(dc, dc->max_torque);
    double tau;
    if (dc->state == SRT_DC_S_QUICK_STOP) {
        tau = -dc->kd * dc->m_v;
    } else {
        const double rpc = dc->rad_per_count;
        const srt_dloop_in in = {
            .mode = (int32_t)dc->obj_i[SRT_DC_O_MODES_DISPLAY],
            .ip_enable = (dc->prev_cw & SRT_CW_IP_ENABLE) != 0,
            .q_t = (double)dc->obj_i[SRT_DC_O_TARGET_POSITION] * rpc,
            .v_t = (double)dc->obj_i[SRT_DC_O_TARGET_VELOCITY] * rpc,
            .tau_t = permille_to_torque(dc, dc->obj_i[SRT_DC_O_TARGET_TORQUE]),
            .v_ff = (double)dc->obj_i[SRT_DC_O_VELOCITY_OFFSET] * rpc,
            .tau_ff = permille_to_torque(dc, dc->obj_i[SRT_DC_O_TORQUE_OFFSET]),
            .ip_x = (double)dc->obj_i[SRT_DC_O_IP_DATA] * rpc,
            .ip_period = dc->ip_period,
            .q = dc->m_q,
            .v = dc->m_v,
            .limit = limit,
        };
        tau = srt_dloop_torque(&dc->loop, &in, (double)dc->period_us * 1e-6);
    }
    if (fabs(tau) > limit) {
        dc->limited = 1;
        tau = tau > 0 ? limit : -limit;
    }
    return tau;
}

/* ------------------------------------------------------------------ PDOs */
static uint32_t rd_le(const uint8_t *b, uint32_t size)
{
    uint32_t v = 0;
    for (uint32_t i = 0; i < size; ++i) v |= (uint32_t)b[i] << (8 * i);
    return v;
}

static void apply_rpdo(srt_drivecycle *dc, const srt_dc_pdo *p, const uint8_t *d)
{
    int64_t cw = -1;
    for (uint32_t i = 0; i < p->n; ++i) {
        const srt_dc_entry *e = &p->e[i];
        const uint32_t u = rd_le(d + e->offset, e->size);
        int64_t v;
        switch (e->type) {
        case SRT_CAN_T_I8: v = (int8_t)(uint8_t)u; break;
        case SRT_CAN_T_I16: v = (int16_t)(uint16_t)u; break;
        case SRT_CAN_T_I32: v = (int32_t)u; break;
        case SRT_CAN_T_F32: {
            float fv;
            memcpy(&fv, &u, sizeof fv);
            if (e->obj < SRT_DC_N_OBJ) dc->obj_f[e->obj] = (double)fv;
            continue;
        }
        default: v = (int64_t)u; break;
        }
        if (e->obj == SRT_DC_O_CONTROLWORD) cw = v;
        else if (e->obj < SRT_DC_N_OBJ) dc->obj_i[e->obj] = v;
    }
    if (cw >= 0) controlword(dc, (uint32_t)cw);
    if (!torque_on(dc)) apply_mode(dc);
    dc->fresh_rpdo = 1;
}

static void pack_tpdo(const srt_drivecycle *dc, const srt_dc_pdo *p, uint8_t *d)
{
    for (uint32_t i = 0; i < p->n; ++i) {
        const srt_dc_entry *e = &p->e[i];
        uint32_t u;
        if (e->type == SRT_CAN_T_F32) {
            const float fv = (float)dc->obj_f[e->obj];
            memcpy(&u, &fv, sizeof u);
        } else {
            u = (uint32_t)dc->obj_i[e->obj];
        }
        for (uint32_t b = 0; b < e->size; ++b) d[e->offset + b] = (uint8_t)(u >> (8 * b));
    }
}

/* A TPDO due at this SYNC: synchronous (1..240) every trans_type SYNCs; event-driven (254,
 * 255) when its data differ from what it last sent (the drive's event: a change of value,
 * looked at once per cycle), once after it was (re)configured, and when its event timer
 * 0x1800:5 expired (counted in SYNC periods: the drive's time base). */
static void send_tpdo(srt_drivecycle *dc, srt_dc_pdo *p)
{
    const uint32_t tt = p->trans_type;
    const int sync = tt >= 1 && tt <= 240 && dc->k % tt == 0;
    if (!p->valid || (!sync && tt < 254)) return;
    uint8_t d[8] = {0};
    pack_tpdo(dc, p, d);
    if (!sync) {
        const int timer = p->event_us
            && (dc->k - p->sent_k) * (uint64_t)dc->period_us >= p->event_us;
        if (p->pending && !timer && memcmp(d, p->data, p->size) == 0) return;
        memcpy(p->data, d, sizeof d);
        p->pending = 1;
        p->sent_k = dc->k;
    }
    if (srt_dc_send(dc, p->cob_id, d, p->size) == SRT_OK) ++dc->stats.tpdo_sent;
    else ++dc->stats.send_errors;
}

/* ------------------------------------------------------------------ SYNC */
static void log_step(srt_drivecycle *dc, double dt)
{
    if (!dc->log_on) return;
    const uint32_t head = dc->log_head;
    if (head - ld_acq(&dc->log_tail) >= SRT_DC_LOG_CAP) {
        ++dc->stats.log_lost;
        return;
    }
    srt_dc_step *s = &dc->log[head % SRT_DC_LOG_CAP];
    s->k = dc->k;
    s->t = (double)dc->k * dt;
    s->nmt = dc->nmt;
    s->state = dc->state;
    s->mode = (int32_t)dc->obj_i[SRT_DC_O_MODES_DISPLAY];
    s->controlword = dc->prev_cw;
    s->statusword = (uint32_t)dc->obj_i[SRT_DC_O_STATUSWORD];
    s->position_counts = (int32_t)dc->obj_i[SRT_DC_O_POSITION];
    s->torque_cmd = dc->torque;
    s->motor_q = dc->m_q;
    s->motor_v = dc->m_v;
    s->link_q = dc->m_link_q;
    s->link_tip_acc = dc->m_tip;
    st_rel(&dc->log_head, head + 1);
}

static void catch_up(srt_drivecycle *dc, int32_t counter)
{
    const int32_t last = dc->last_counter;
    dc->last_counter = counter;
    if (counter < 0 || last < 0 || dc->sync_overflow < 2) return;
    const int32_t ov = (int32_t)dc->sync_overflow;
    const int32_t missing = (((counter - last - 1) % ov) + ov) % ov;
    /* more lost SYNCs than half the counter's range, or than the SYNC watchdog allows, is
     * not a gap but a counter out of step (corrupted, restarted, gone back): take it as the
     * new count, step nothing */
    if (missing > ov / 2
        || (dc->sync_timeout_us && (uint64_t)missing * dc->period_us > dc->sync_timeout_us)) {
        ++dc->stats.sync_jumps;
        return;
    }
    const double dt = (double)dc->period_us * 1e-6;
    for (int32_t i = 0; i < missing; ++i) {
        ++dc->stats.syncs_lost;
        log_step(dc, dt);
        plant_step(dc, dc->torque, dt);
        ++dc->k;
    }
    if (missing) update_actuals(dc);
}

/* The first half of a SYNC: catch up, the RPDOs, the watchdog count, the statusword, the
 * synchronous TPDOs out at once. on_sync_step is owed after it. */
static void on_sync_tx(srt_drivecycle *dc, int64_t now, int32_t counter)
{
    ++dc->stats.syncs;
    dc->stats.last_sync_ns = now;
    dc->sync_ref_ns = now;
    catch_up(dc, counter);
    const int operational = dc->nmt == SRT_DC_NMT_OPERATIONAL;
    if (operational) {
        dc->fresh_rpdo = 0;
        for (uint32_t i = 0; i < dc->n_rpdo; ++i) {
            srt_dc_pdo *p = &dc->rpdo[i];
            if (p->pending && p->trans_type <= 240) {
                apply_rpdo(dc, p, p->data);
                p->pending = 0;
            }
        }
        if (dc->state == SRT_DC_S_OPERATION_ENABLED) {
            if (dc->fresh_rpdo) {
                dc->missed = 0;
            } else {
                ++dc->missed;
                ++dc->stats.rpdo_missed;
                if (dc->rpdo_timeout && dc->missed > dc->rpdo_timeout)
                    fault(dc, EMCY_RPDO_TIMEOUT, SRT_DC_R_RPDO_TIMEOUT, dc->missed);
            }
        }
    }
    if (dc->state == SRT_DC_S_QUICK_STOP && fabs(dc->m_v) < 1e-3 && dc->qs_option < 5)
        dc->state = SRT_DC_S_SWITCH_ON_DISABLED;
    update_statusword(dc);
    if (operational)
        for (uint32_t i = 0; i < dc->n_tpdo; ++i) send_tpdo(dc, &dc->tpdo[i]);
    dc->stats.last_tpdo_ns = srt_rt_now_ns();
}

/* The second half of a SYNC: the torque for [k dt, (k+1) dt), the telemetry record, one plant
 * step, k + 1, the actual values. Split from on_sync_tx so that a group answers a SYNC with
 * every node's TPDOs before any node steps its plant. */
static void on_sync_step(srt_drivecycle *dc)
{
    const double dt = (double)dc->period_us * 1e-6;
    apply_mode(dc);
    dc->torque = torque_command(dc);
    log_step(dc, dt);
    plant_step(dc, dc->torque, dt);
    ++dc->k;
    update_actuals(dc);
}

static void on_nmt(srt_drivecycle *dc, const rx_frame *f)
{
    if (f->len != 2 || f->data[1] > 127) return;
    const uint8_t cmd = f->data[0], target = f->data[1];
    if (target != 0 && target != dc->node_id) return;
    if (cmd == 0x81 || cmd == 0x82) {       /* reset node / communication: Python rebuilds */
        dc->nmt = SRT_DC_NMT_BOOTUP;
        return;
    }
    int32_t nw;
    if (cmd == 0x01) nw = SRT_DC_NMT_OPERATIONAL;
    else if (cmd == 0x02) nw = SRT_DC_NMT_STOPPED;
    else if (cmd == 0x80) nw = SRT_DC_NMT_PRE_OP;
    else return;
    const int32_t before = dc->nmt;
    dc->nmt = nw;
    if (before == SRT_DC_NMT_OPERATIONAL && nw != before && torque_on(dc))
        fault(dc, EMCY_COMMUNICATION, SRT_DC_R_LEFT_OPERATIONAL, 0);
    if (nw == SRT_DC_NMT_OPERATIONAL && before != nw) {
        dc->missed = 0;
        dc->sync_ref_ns = -1;
    }
}

static int own_frame(const srt_drivecycle *dc, uint32_t cob)
{
    if (cob == COB_SDO_TX + (uint32_t)dc->node_id || cob == COB_HEARTBEAT + (uint32_t)dc->node_id
        || cob == 0x80u + (uint32_t)dc->node_id)
        return 1;
    for (uint32_t i = 0; i < dc->n_tpdo; ++i)
        if (dc->tpdo[i].valid && dc->tpdo[i].cob_id == cob) return 1;
    return 0;
}

/* One frame for this node; 1: it was a SYNC and on_sync_step(dc) is owed, else 0. */
static int handle(srt_drivecycle *dc, const rx_frame *f, int64_t now)
{
    const uint32_t cob = f->id;
    if (dc->echo_cob) {
        if (cob == dc->sync_cob) {
            ++dc->stats.syncs;
            if (srt_dc_send(dc, dc->echo_cob, NULL, 0) == SRT_OK) ++dc->stats.tpdo_sent;
        }
        return 0;
    }
    if (cob == COB_NMT) {
        on_nmt(dc, f);
        push_rx(dc, cob, f->len, f->data, now);
        return 0;
    }
    if (dc->nmt == SRT_DC_NMT_BOOTUP) {
        push_rx(dc, cob, f->len, f->data, now);   /* Python decides (it ignores them too) */
        return 0;
    }
    if (cob == dc->sync_cob) {
        if (dc->nmt == SRT_DC_NMT_STOPPED) return 0;
        int32_t counter = -1;
        if (f->len == 1 && f->data[0] >= 1 && f->data[0] <= 240) counter = f->data[0];
        else if (f->len != 0) {
            ++dc->stats.frames_dropped;
            return 0;
        }
        on_sync_tx(dc, now, counter);
        return 1;
    }
    for (uint32_t i = 0; i < dc->n_rpdo; ++i) {
        srt_dc_pdo *p = &dc->rpdo[i];
        if (!p->valid || p->cob_id != cob) continue;
        if (dc->nmt != SRT_DC_NMT_OPERATIONAL) return 0;
        if (f->len < p->size) {
            ++dc->stats.rpdo_length_errors;
            push_event(dc, SRT_DC_E_PDO_LENGTH, 0, EMCY_PDO_LENGTH,
                       (uint32_t)dc->obj_i[SRT_DC_O_ERROR_REGISTER] | ERR_REG_COMMUNICATION, 0);
            return 0;
        }
        ++dc->stats.rpdo_received;
        if (p->trans_type >= 254) {
            apply_rpdo(dc, p, f->data);
        } else {
            memcpy(p->data, f->data, 8);
            p->pending = 1;
        }
        return 0;
    }
    if (dc->transport == SRT_DC_TR_UDPMC && own_frame(dc, cob)) {
        ++dc->stats.own;
        return 0;
    }
    push_rx(dc, cob, f->len, f->data, now);
    return 0;
}

/* ------------------------------------------------------------------ commands */
static void set_param(srt_drivecycle *dc, int32_t p, int64_t i, double f)
{
    switch (p) {
    case SRT_DC_P_SYNC_COB: dc->sync_cob = (uint32_t)i & 0x7FF; break;
    case SRT_DC_P_PERIOD_US: dc->period_us = (uint32_t)i; break;
    case SRT_DC_P_SYNC_OVERFLOW: dc->sync_overflow = (uint32_t)i; break;
    case SRT_DC_P_SYNC_TIMEOUT_US: dc->sync_timeout_us = (uint32_t)i; break;
    case SRT_DC_P_RPDO_TIMEOUT: dc->rpdo_timeout = (uint32_t)i; break;
    case SRT_DC_P_KP: dc->kp = dc->loop.g.kp = f; break;
    case SRT_DC_P_KD: dc->kd = dc->loop.g.kd = f; break;
    case SRT_DC_P_TN: dc->loop.g.tn = f; break;
    case SRT_DC_P_IP_PERIOD: dc->ip_period = f; break;
    case SRT_DC_P_MODES: dc->modes_mask = (uint32_t)i; break;
    case SRT_DC_P_QS_OPTION: dc->qs_option = (int32_t)i; break;
    case SRT_DC_P_MAX_TORQUE: dc->max_torque = (int32_t)i; break;
    case SRT_DC_P_RAD_PER_COUNT: dc->rad_per_count = f; break;
    case SRT_DC_P_RATED_TORQUE: dc->rated_torque = f; break;
    default: break;
    }
}

static void apply_commands(srt_drivecycle *dc)
{
    uint32_t tail = dc->cmd_tail;
    const uint32_t head = ld_acq(&dc->cmd_head);
    while (tail != head) {
        const srt_dc_cmd *c = &dc->cmd[tail % SRT_DC_CMD_CAP];
        switch (c->op) {
        case SRT_DC_C_PARAM: set_param(dc, c->arg, c->i, c->f); break;
        case SRT_DC_C_OBJ:
            if (c->arg > 0 && c->arg < SRT_DC_N_OBJ) {
                dc->obj_i[c->arg] = c->i;
                dc->obj_f[c->arg] = c->f;
            }
            break;
        case SRT_DC_C_PDO: {
            const uint32_t n = c->pdo.index;
            if (n < SRT_DC_MAX_PDO) {
                srt_dc_pdo *t = c->arg ? &dc->tpdo[n] : &dc->rpdo[n];
                *t = c->pdo;
                t->pending = 0;
                uint32_t *cnt = c->arg ? &dc->n_tpdo : &dc->n_rpdo;
                if (*cnt < n + 1) *cnt = n + 1;
            }
            break;
        }
        case SRT_DC_C_CONTROLWORD: controlword(dc, (uint32_t)c->i); break;
        case SRT_DC_C_RESET_DEVICE:
            dc->state = SRT_DC_S_SWITCH_ON_DISABLED;
            dc->prev_cw = 0;
            dc->k = 0;
            dc->sync_ref_ns = -1;
            dc->last_counter = -1;
            dc->torque = 0.0;
            dc->missed = 0;
            dc->limited = 0;
            plant_reset(dc);
            srt_dloop_reset(&dc->loop, dc->m_q);
            update_actuals(dc);
            break;
        case SRT_DC_C_NMT:
            dc->nmt = (int32_t)c->i;
            if (dc->nmt == SRT_DC_NMT_OPERATIONAL) {
                dc->missed = 0;
                dc->sync_ref_ns = -1;
            }
            break;
        case SRT_DC_C_LOG: dc->log_on = c->i != 0; break;
        default: break;
        }
        ++tail;
    }
    st_rel(&dc->cmd_tail, tail);
    if (!torque_on(dc)) apply_mode(dc);
    update_statusword(dc);
}

static void publish(srt_drivecycle *dc)
{
    srt_dc_status *s = &dc->pub;
    __atomic_store_n(&dc->seq, dc->seq + 1, __ATOMIC_RELAXED);   /* odd: writing */
    __atomic_thread_fence(__ATOMIC_RELEASE);
    s->nmt = dc->nmt;
    s->state = dc->state;
    s->prev_cw = dc->prev_cw;
    s->limited = dc->limited;
    s->k = dc->k;
    memcpy(s->obj_i, dc->obj_i, sizeof s->obj_i);
    memcpy(s->obj_f, dc->obj_f, sizeof s->obj_f);
    s->torque = dc->torque;
    s->motor_q = dc->m_q;
    s->motor_v = dc->m_v;
    s->link_q = dc->m_link_q;
    s->tip_acc = dc->m_tip;
    s->plant_tau = dc->m_tau;
    s->stats = dc->stats;
    __atomic_store_n(&dc->seq, dc->seq + 1, __ATOMIC_RELEASE);   /* even: done */
}

int srt_dc_snapshot(srt_drivecycle *dc, srt_dc_status *out)
{
    if (!dc || !out) return SRT_E_ARG;
    for (;;) {
        const uint32_t s0 = __atomic_load_n(&dc->seq, __ATOMIC_ACQUIRE);
        if (s0 & 1u) {
            sched_yield();
            continue;
        }
        memcpy(out, &dc->pub, sizeof *out);
        __atomic_thread_fence(__ATOMIC_ACQUIRE);
        if (__atomic_load_n(&dc->seq, __ATOMIC_RELAXED) == s0) return SRT_OK;
    }
}

/* ------------------------------------------------------------------ service */
static void watchdog(srt_drivecycle *dc, int64_t now)
{
    if (dc->echo_cob || !dc->sync_timeout_us || !torque_on(dc)
        || dc->nmt != SRT_DC_NMT_OPERATIONAL)
        return;
    if (dc->sync_ref_ns < 0) {
        dc->sync_ref_ns = now;
    } else if (now - dc->sync_ref_ns > (int64_t)dc->sync_timeout_us * 1000) {
        fault(dc, EMCY_SYNC_LOSS, SRT_DC_R_SYNC_LOSS, now - dc->sync_ref_ns);
    }
}

int srt_dc_service(srt_drivecycle *dc, int64_t timeout_ns)
{
    if (!dc || timeout_ns < 0) return SRT_E_ARG;
    if (dc->in_group) return SRT_E_STATE;   /* its group reads the fd */
    ++dc->stats.wakeups;
    apply_commands(dc);
    int rc = SRT_OK;
    if (timeout_ns > 0) {
        struct pollfd pfd = {.fd = dc->fd, .events = POLLIN};
        const struct timespec ts = {.tv_sec = timeout_ns / NS_PER_S,
                                    .tv_nsec = timeout_ns % NS_PER_S};
        const int r = ppoll(&pfd, 1, &ts, NULL);
        if (r < 0 && errno != EINTR) rc = SRT_E_SYS;
    }
    if (rc == SRT_OK) {
        for (;;) {
            rx_frame f;
            const int got = rx_one(dc, &f);
            if (got < 0) {
                ++dc->stats.recv_errors;
                rc = SRT_E_SYS;
                break;
            }
            if (got == 0) break;
            if (got == 2) {
                ++dc->stats.frames_dropped;
                continue;
            }
            if (f.eff || f.rtr || f.err) {
                ++dc->stats.frames_dropped;
                continue;
            }
            apply_commands(dc);   /* an SDO reply Python sent before this frame came is in */
            if (handle(dc, &f, srt_rt_now_ns())) on_sync_step(dc);
        }
    }
    /* the queue is empty: only now can a missing SYNC be a lost one */
    watchdog(dc, srt_rt_now_ns());
    publish(dc);
    return rc;
}

static int64_t wait_budget(const srt_drivecycle *dc)
{
    int64_t t = dc->max_wait_ns > 0 ? dc->max_wait_ns : MAX_WAIT_NS;
    if (dc->sync_timeout_us && torque_on(dc)) {
        const int64_t q = (int64_t)dc->sync_timeout_us * 1000 / 4;
        if (q > 0 && q < t) t = q;
    }
    return t;
}

static void *service_thread(void *arg)
{
    srt_drivecycle *dc = arg;
    while (!__atomic_load_n(&dc->stop, __ATOMIC_ACQUIRE)) {
        const int rc = srt_dc_service(dc, wait_budget(dc));
        dc->thread_rc = rc;
        if (rc == SRT_E_SYS && errno != EAGAIN) {
            struct timespec ts = {0, 1000000};   /* a broken fd must not spin */
            nanosleep(&ts, NULL);
        }
    }
    return NULL;
}

int srt_dc_start(srt_drivecycle *dc, int32_t priority)
{
    if (!dc || priority < 0 || priority > 99) return SRT_E_ARG;
    if (dc->running || dc->in_group) return SRT_E_STATE;
    __atomic_store_n(&dc->stop, 0, __ATOMIC_RELEASE);
    const int rc = srt_rt_thread_start(service_thread, dc, priority, 0, &dc->rt_errno, dc->thread);
    if (rc != SRT_OK) return rc;
    dc->running = 1;
    return SRT_OK;
}

int srt_dc_stop(srt_drivecycle *dc)
{
    if (!dc) return SRT_E_ARG;
    if (!dc->running) return SRT_OK;
    __atomic_store_n(&dc->stop, 1, __ATOMIC_RELEASE);
    const int rc = srt_rt_thread_join(dc->thread);
    dc->running = 0;
    return rc;
}

/* ------------------------------------------------------------------ several nodes, one fd */
/* The frames a node of a group is given: NMT, its SYNC, its SDO requests, its RPDOs. */
static int node_wants(const srt_drivecycle *dc, uint32_t cob)
{
    if (cob == COB_NMT || cob == dc->sync_cob || cob == 0x600u + (uint32_t)dc->node_id)
        return 1;
    for (uint32_t i = 0; i < dc->n_rpdo; ++i)
        if (dc->rpdo[i].valid && dc->rpdo[i].cob_id == cob) return 1;
    return 0;
}

int srt_dcg_init(srt_dc_group *g, int32_t fd)
{
    if (!g || fd < 0) return SRT_E_ARG;
    memset(g, 0, sizeof *g);
    g->fd = fd;
    return SRT_OK;
}

int srt_dcg_add(srt_dc_group *g, srt_drivecycle *dc)
{
    if (!g || !dc) return SRT_E_ARG;
    if (g->running || dc->running || dc->in_group) return SRT_E_STATE;
    if (g->n >= SRT_DC_GROUP_MAX || dc->fd != g->fd) return SRT_E_ARG;
    for (uint32_t i = 0; i < g->n; ++i)
        if (g->node[i]->node_id == dc->node_id || g->node[i]->transport != dc->transport)
            return SRT_E_ARG;
    dc->in_group = 1;
    g->node[g->n++] = dc;
    return SRT_OK;
}

int srt_dcg_service(srt_dc_group *g, int64_t timeout_ns)
{
    if (!g || timeout_ns < 0 || g->n == 0) return SRT_E_ARG;
    ++g->wakeups;
    for (uint32_t i = 0; i < g->n; ++i) {
        ++g->node[i]->stats.wakeups;
        apply_commands(g->node[i]);
    }
    int rc = SRT_OK;
    if (timeout_ns > 0) {
        struct pollfd pfd = {.fd = g->fd, .events = POLLIN};
        const struct timespec ts = {.tv_sec = timeout_ns / NS_PER_S,
                                    .tv_nsec = timeout_ns % NS_PER_S};
        const int r = ppoll(&pfd, 1, &ts, NULL);
        if (r < 0 && errno != EINTR) rc = SRT_E_SYS;
    }
    if (rc == SRT_OK) {
        for (;;) {
            rx_frame f;
            const int got = rx_one(g->node[0], &f);    /* the nodes share fd and transport */
            if (got < 0) {
                ++g->recv_errors;
                rc = SRT_E_SYS;
                break;
            }
            if (got == 0) break;
            if (got == 2 || f.eff || f.rtr || f.err) {
                ++g->frames_dropped;
                continue;
            }
            const int64_t now = srt_rt_now_ns();
            uint32_t owed = 0, wanted = 0;
            for (uint32_t i = 0; i < g->n; ++i) {
                srt_drivecycle *dc = g->node[i];
                if (!node_wants(dc, f.id)) continue;
                wanted = 1;
                apply_commands(dc);
                if (handle(dc, &f, now)) owed |= 1u << i;
            }
            if (owed) {      /* every node's TPDOs are out: now the plants step */
                g->last_sync_ns = now;
                g->last_tpdo_ns = srt_rt_now_ns();
                ++g->syncs;
                for (uint32_t i = 0; i < g->n; ++i)
                    if (owed & (1u << i)) on_sync_step(g->node[i]);
            } else if (!wanted) {
                ++g->frames_foreign;   /* others' frames, or ours looped back (UDPMC) */
            }
        }
    }
    const int64_t now = srt_rt_now_ns();
    for (uint32_t i = 0; i < g->n; ++i) {
        watchdog(g->node[i], now);
        publish(g->node[i]);
    }
    return rc;
}

static void *group_thread(void *arg)
{
    srt_dc_group *g = arg;
    while (!__atomic_load_n(&g->stop, __ATOMIC_ACQUIRE)) {
        int64_t t = MAX_WAIT_NS;
        for (uint32_t i = 0; i < g->n; ++i) {
            const int64_t b = wait_budget(g->node[i]);
            if (b < t) t = b;
        }
        const int rc = srt_dcg_service(g, t);
        g->thread_rc = rc;
        if (rc == SRT_E_SYS && errno != EAGAIN) {
            struct timespec ts = {0, 1000000};   /* a broken fd must not spin */
            nanosleep(&ts, NULL);
        }
    }
    return NULL;
}

int srt_dcg_start(srt_dc_group *g, int32_t priority)
{
    if (!g || priority < 0 || priority > 99 || g->n == 0) return SRT_E_ARG;
    if (g->running) return SRT_E_STATE;
    __atomic_store_n(&g->stop, 0, __ATOMIC_RELEASE);
    const int rc = srt_rt_thread_start(group_thread, g, priority, 0, &g->rt_errno, g->thread);
    if (rc != SRT_OK) return rc;
    g->running = 1;
    return SRT_OK;
}

int srt_dcg_stop(srt_dc_group *g)
{
    if (!g) return SRT_E_ARG;
    if (!g->running) return SRT_OK;
    __atomic_store_n(&g->stop, 1, __ATOMIC_RELEASE);
    const int rc = srt_rt_thread_join(g->thread);
    g->running = 0;
    return rc;
}

/* ------------------------------------------------------------------ benchmark master */
int srt_dc_master_roundtrip(srt_drivecycle *dc, uint32_t n, int64_t period_ns,
                            const uint32_t *expect, uint32_t n_expect, uint32_t rpdo_cob,
                            const uint16_t *cws, uint32_t n_cws, int64_t timeout_ns,
                            int64_t *rtt_ns)
{
    if (!dc || !expect || n_expect == 0 || n_expect > 32 || !cws || n_cws == 0 || !rtt_ns
        || period_ns <= 0 || timeout_ns <= 0)
        return SRT_E_ARG;
    int64_t deadline = srt_rt_now_ns() + period_ns;
    for (uint32_t i = 0; i < n; ++i) {
        const struct timespec dl = {.tv_sec = deadline / NS_PER_S, .tv_nsec = deadline % NS_PER_S};
        while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &dl, NULL) == EINTR) {}
        /* drop whatever is left of the previous cycle */
        rx_frame f;
        while (rx_one(dc, &f) > 0) {}
        const int64_t t0 = srt_rt_now_ns();
        if (srt_dc_send(dc, dc->sync_cob, NULL, 0) != SRT_OK) return SRT_E_SYS;
        uint32_t seen = 0;
        const uint32_t all = n_expect == 32 ? 0xFFFFFFFFu : (1u << n_expect) - 1u;
        const int64_t end = t0 + timeout_ns;
        while (seen != all) {
            const int got = rx_one(dc, &f);
            if (got < 0) return SRT_E_SYS;
            if (got == 1) {
                for (uint32_t j = 0; j < n_expect; ++j)
                    if (!f.eff && f.id == expect[j]) seen |= 1u << j;
                continue;
            }
            if (got == 2) continue;
            const int64_t left = end - srt_rt_now_ns();
            if (left <= 0) break;
            struct pollfd pfd = {.fd = dc->fd, .events = POLLIN};
            const struct timespec ts = {.tv_sec = left / NS_PER_S, .tv_nsec = left % NS_PER_S};
            if (ppoll(&pfd, 1, &ts, NULL) < 0 && errno != EINTR) return SRT_E_SYS;
        }
        const uint16_t cw = cws[i < n_cws ? i : n_cws - 1];
        const uint8_t rpdo[4] = {(uint8_t)(cw & 0xFF), (uint8_t)(cw >> 8), 0, 0};
        if (srt_dc_send(dc, rpdo_cob, rpdo, 4) != SRT_OK) return SRT_E_SYS;
        const int64_t t1 = srt_rt_now_ns();
        rtt_ns[i] = seen == all ? t1 - t0 : -1;
        deadline += period_ns;
        const int64_t now = srt_rt_now_ns();
        if (deadline < now) deadline = now;   /* late: no burst of catch-up cycles */
    }
    return SRT_OK;
}
