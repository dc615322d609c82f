/* Offline closed loop: axis tick against a plant model, n periods per call. */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

static void put(double *arr, uint64_t i, double v)
{
    if (arr) arr[i] = v;
}

/* srt_axis_tick with an added gravity term (same functions, same order). */
static int tick_gravity(srt_axis *ax, const srt_sim_cfg *cfg, double t, double measured,
                        srt_tick_out *out)
{
    const int st = srt_queue_eval(&ax->queue, t, &out->ref);
    if (st < 0) return st;
    const srt_state *r = &out->ref;
    const double g = sin(cfg->grav_scale * r->q);
    out->q_cmp = r->q;
    if (ax->ref_mode == SRT_REF_MOTOR)
        out->q_cmp += ax->ff.r2 * r->a + ax->ff.r1 * r->v + cfg->grav_shift * g;
    out->error = out->q_cmp - measured;
    out->tau_ff = ax->ff_enabled ? srt_ff_torque(&ax->ff, r) + cfg->grav_tau * g : 0.0;
    out->tau_fric = srt_axis_friction(ax, r);
    out->tau_ff += out->tau_fric;
    out->tau = srt_pid_update(&ax->pid, out->error, out->tau_ff, &out->tau_p, &out->tau_i,
                              &out->tau_d);
    out->saturated = ax->pid.saturated;
    out->status = st;
    out->depth = srt_queue_depth(&ax->queue);
    ++ax->ticks;
    return st;
}

int srt_sim_run(srt_axis *ax, srt_plant *plant, srt_sim_cfg *cfg, double t0, uint64_t n,
                srt_sim_out *out, uint64_t *done)
{
    if (done) *done = 0;
    if (!ax || !plant || !cfg || !out || !isfinite(t0)) return SRT_E_ARG;
    if (!(cfg->dt > 0.0) || !isfinite(cfg->dt)) return SRT_E_ARG;
    if (cfg->delay != 0 && cfg->delay != 1) return SRT_E_ARG;
    if (cfg->feedback != SRT_FB_MOTOR && cfg->feedback != SRT_FB_LINK) return SRT_E_ARG;
    if (!(cfg->link_scale > 0.0) || !isfinite(cfg->link_scale)) return SRT_E_ARG;
    if (!isfinite(cfg->grav_tau) || !isfinite(cfg->grav_scale) || !isfinite(cfg->grav_shift))
        return SRT_E_ARG;
    if (!(cfg->tau_quantum >= 0.0) || !isfinite(cfg->tau_quantum)) return SRT_E_ARG;
    const double quantum = cfg->tau_quantum;
    const int gravity = cfg->grav_tau != 0.0 || cfg->grav_shift != 0.0;
    plant->t = t0;
    srt_plant_meas m;
    srt_tick_out o;
    double tau_prev = isfinite(cfg->tau_pending) ? cfg->tau_pending : 0.0;
    for (uint64_t i = 0; i < n; ++i) {
        const double t = t0 + (double)i * cfg->dt;
        int rc = srt_plant_measure(plant, &m);
        if (rc < 0) return rc;
        const double meas = cfg->feedback == SRT_FB_MOTOR ? m.motor_q : cfg->link_scale * m.link_q;
        rc = gravity ? tick_gravity(ax, cfg, t, meas, &o) : srt_axis_tick(ax, t, meas, &o);
        if (rc < 0) return rc;
        double tau_apply = cfg->delay ? tau_prev : o.tau;
        /* as the drive: per mille of the rated torque, round to nearest (ties to even, like
           Python's round() in servo_rt.cia402.units), then back to N*m */
        if (quantum > 0.0) tau_apply = nearbyint(tau_apply / quantum) * quantum;
        tau_prev = o.tau;
        put(out->t, i, t);
        put(out->ref_q, i, o.ref.q);
        put(out->ref_v, i, o.ref.v);
        put(out->ref_a, i, o.ref.a);
        put(out->ref_j, i, o.ref.j);
        put(out->ref_s, i, o.ref.s);
        put(out->q_cmp, i, o.q_cmp);
        put(out->meas, i, meas);
        put(out->tau, i, o.tau);
        put(out->tau_ff, i, o.tau_ff);
        put(out->motor_q, i, m.motor_q_true);
        put(out->motor_v, i, m.motor_v);
        put(out->link_q, i, m.link_q);
        put(out->link_v, i, m.link_v);
        put(out->link_acc, i, m.link_acc);
        put(out->tip_acc, i, m.tip_acc);
        put(out->shaft_torque, i, m.shaft_torque);
        if (out->status) out->status[i] = o.status;
        /* restore the plant time to the grid each period (no accumulated round-off) */
        rc = srt_plant_step(plant, tau_apply, cfg->dt);
        plant->t = t0 + (double)(i + 1) * cfg->dt;
        put(out->tau_applied, i, plant->tau);
        if (rc < 0) return rc;
        cfg->tau_pending = tau_prev;
        if (done) *done = i + 1;
    }
    return SRT_OK;
}
