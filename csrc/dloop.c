/* The simulated drive's control loops (see dloop_cdef.h). */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

int srt_dloop_init(srt_dloop *l, const srt_dloop_gains *g, double q)
{
    if (!l || !g || !(g->kp >= 0.0) || !(g->kd >= 0.0) || !(g->tn >= 0.0) || !isfinite(g->kp)
        || !isfinite(g->kd) || !isfinite(g->tn) || !isfinite(q))
        return SRT_E_ARG;
    memset(l, 0, sizeof *l);
    l->g = *g;
    srt_dloop_reset(l, q);
    return SRT_OK;
}

void srt_dloop_reset(srt_dloop *l, double q)
{
    l->integ = 0.0;
    l->ip_q = q;
    l->ip_v = 0.0;
    l->ip_left = 0.0;
}

/* The IP setpoint at the end of [t, t + dt) (a new segment to ip_x when the last one is
 * done); returns the segment's slope over this dt (rad/s, 0 when it stands). */
static double ip_advance(srt_dloop *l, const srt_dloop_in *in, double dt)
{
    if (!in->ip_enable) {
        l->ip_v = 0.0;
        l->ip_left = 0.0;
        return 0.0;
    }
    if (l->ip_left <= 0.5 * dt) {
        const double T = in->ip_period > 0.0 ? in->ip_period : dt;
        l->ip_v = (in->ip_x - l->ip_q) / T;
        l->ip_left = T;
    }
    const double step = fmin(dt, l->ip_left);
    l->ip_q += l->ip_v * step;
    l->ip_left -= step;
    if (l->ip_left <= 0.5 * dt) l->ip_q = in->ip_x;   /* no drift from rounding */
    return step > 0.0 ? l->ip_v * step / dt : 0.0;
}

double srt_dloop_torque(srt_dloop *l, const srt_dloop_in *in, double dt)
{
    const srt_dloop_gains *g = &l->g;
    double p;
    switch (in->mode) {
    case SRT_MODE_CST:
        return in->tau_t + in->tau_ff;
    case SRT_MODE_CSP:
        p = g->kp * (in->q_t - in->q) + g->kd * (in->v_ff - in->v);
        break;
    case SRT_MODE_CSV:
        p = g->kd * (in->v_t + in->v_ff - in->v);
        break;
    case SRT_MODE_IP: {
        const double v_ff = in->v_ff + ip_advance(l, in, dt);
        p = g->kp * (l->ip_q - in->q) + g->kd * (v_ff - in->v);
        break;
    }
    default:
        return 0.0;
    }
    if (g->tn > 0.0) {
        l->integ += p * dt / g->tn;
        if (in->limit > 0.0) l->integ = fmin(fmax(l->integ, -in->limit), in->limit);
    }
    return p + l->integ + in->tau_ff;
}
