/* Fourth-order feed-forward and PID. */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

static int all_finite5(double a, double b, double c, double d, double e)
{
    return isfinite(a) && isfinite(b) && isfinite(c) && isfinite(d) && isfinite(e);
}

int srt_ff_init(srt_ff *ff, double a4, double a3, double a2, double a1, double k)
{
    if (!ff || !all_finite5(a4, a3, a2, a1, k) || !(k > 0.0)) return SRT_E_ARG;
    ff->a4 = a4; ff->a3 = a3; ff->a2 = a2; ff->a1 = a1; ff->k = k;
    ff->r2 = 0.0; ff->r1 = 0.0;
    return SRT_OK;
}

int srt_ff_from_physical(srt_ff *ff, double J1, double J2, double b1, double b2, double k)
{
    if (!ff || !all_finite5(J1, J2, b1, b2, k)) return SRT_E_ARG;
    if (!(J1 > 0.0) || !(J2 > 0.0) || b1 < 0.0 || b2 < 0.0 || !(k > 0.0)) return SRT_E_ARG;
    /* Eliminate theta1 from eq. (13): theta1 = theta2 + (J2 theta2'' + b2 theta2')/k, then
     * tau = J1 theta1'' + b1 theta1' + J2 theta2'' + b2 theta2'. */
    ff->a4 = J1 * J2;
    ff->a3 = J1 * b2 + J2 * b1;
    ff->a2 = (J1 + J2) * k + b1 * b2;
    ff->a1 = (b1 + b2) * k;
    ff->k = k;
    ff->r2 = J2 / k;
    ff->r1 = b2 / k;
    return SRT_OK;
}

double srt_ff_torque(const srt_ff *ff, const srt_state *r)
{
    return (((ff->a4 * r->s + ff->a3 * r->j) + ff->a2 * r->a) + ff->a1 * r->v) / ff->k;
}

int srt_pid_init(srt_pid *pid, const srt_pid_params *p)
{
    if (!pid || !p) return SRT_E_ARG;
    const double v[7] = {p->kp, p->ki, p->kd, p->d_tau, p->i_limit, p->out_limit, p->dt};
    for (int i = 0; i < 7; ++i)
        if (!isfinite(v[i]) || v[i] < 0.0) return SRT_E_ARG;
    if (!(p->dt > 0.0) || !(p->out_limit > 0.0)) return SRT_E_ARG;
    memset(pid, 0, sizeof *pid);
    pid->p = *p;
    return SRT_OK;
}

void srt_pid_reset(srt_pid *pid)
{
    if (!pid) return;
    pid->integ = 0.0;
    pid->e_prev = 0.0;
    pid->d_filt = 0.0;
    pid->primed = 0;
    pid->saturated = 0;
    pid->held = 0;
}

static double clamp(double x, double lim)
{
    return x > lim ? lim : (x < -lim ? -lim : x);
}

double srt_pid_update(srt_pid *pid, double e, double ff, double *p_term, double *i_term, double *d_term)
{
    const srt_pid_params *p = &pid->p;
    /* derivative of the error, first-order low-pass (backward Euler), no kick on the first call */
    double de = pid->primed ? (e - pid->e_prev) / (p->dt * (double)(1 + pid->held)) : 0.0;
    pid->held = 0;
    const double alpha = p->dt / (p->d_tau + p->dt);
    pid->d_filt += alpha * (de - pid->d_filt);
    pid->e_prev = e;
    pid->primed = 1;

    const double tp = p->kp * e;
    const double td = p->kd * pid->d_filt;
    /* conditional integration: integrate unless the unclamped output is already
     * saturated and the error would push it further */
    double integ = pid->integ;
    if (p->i_limit > 0.0 && p->ki > 0.0) {
        const double trial = clamp(integ + p->ki * e * p->dt, p->i_limit);
        const double u_trial = tp + trial + td + ff;
        const int winds = (u_trial > p->out_limit && e > 0.0) || (u_trial < -p->out_limit && e < 0.0);
        if (!winds) integ = trial;
    } else {
        integ = 0.0;
    }
    pid->integ = integ;
    const double u = tp + integ + td + ff;
    const double us = clamp(u, p->out_limit);
    pid->saturated = us != u;
    if (p_term) *p_term = tp;
    if (i_term) *i_term = integ;
    if (d_term) *d_term = td;
    return us;
}

double srt_pid_hold(srt_pid *pid, double ff, double p_term, double i_term, double d_term)
{
    const double u = p_term + i_term + d_term + ff;
    const double us = clamp(u, pid->p.out_limit);
    pid->saturated = us != u;
    if (pid->primed) ++pid->held;
    return us;
}

int srt_friction_check(const srt_friction *f)
{
    if (!f) return SRT_E_ARG;
    if (f->enabled != 0 && f->enabled != 1) return SRT_E_ARG;
    if (!isfinite(f->tau_c) || !isfinite(f->v_eps) || !isfinite(f->b)) return SRT_E_ARG;
    if (f->tau_c < 0.0 || !(f->v_eps > 0.0) || f->b < 0.0) return SRT_E_ARG;
    return SRT_OK;
}

double srt_friction_torque(const srt_friction *f, double v)
{
    if (!f->enabled) return 0.0;
    return f->tau_c * tanh(v / f->v_eps) + f->b * v;
}
