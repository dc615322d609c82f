/* One axis: queue evaluation -> feed-forward -> PID, once per control cycle. */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

int srt_axis_init(srt_axis *ax, const srt_pid_params *pid, const srt_ff *ff, int32_t ff_enabled,
                  int32_t ref_mode, double t, const srt_state *initial)
{
    if (!ax || !pid || !ff || !initial) return SRT_E_ARG;
    if (ref_mode != SRT_REF_LOAD && ref_mode != SRT_REF_MOTOR) return SRT_E_ARG;
    if (!(ff->k > 0.0)) return SRT_E_ARG;
    memset(ax, 0, sizeof *ax);
    int rc = srt_pid_init(&ax->pid, pid);
    if (rc != SRT_OK) return rc;
    rc = srt_queue_init(&ax->queue, t, initial);
    if (rc != SRT_OK) return rc;
    ax->ff = *ff;
    ax->ff_enabled = ff_enabled ? 1 : 0;
    ax->ref_mode = ref_mode;
    return SRT_OK;
}

int srt_axis_set_friction(srt_axis *ax, const srt_friction *f)
{
    if (!ax) return SRT_E_ARG;
    const int rc = srt_friction_check(f);
    if (rc != SRT_OK) return rc;
    ax->fric = *f;
    return SRT_OK;
}

double srt_axis_friction(const srt_axis *ax, const srt_state *r)
{
    if (!ax->fric.enabled) return 0.0;
    return srt_friction_torque(&ax->fric, r->v + ax->ff.r2 * r->j + ax->ff.r1 * r->a);
}

/* The reference, the compared position and the feed-forward (with friction) at t. */
static int reference(srt_axis *ax, double t, double measured, srt_tick_out *out)
{
    if (!ax || !out || !isfinite(t) || !isfinite(measured)) return SRT_E_ARG;
    const int st = srt_queue_eval(&ax->queue, t, &out->ref);
    if (st < 0) return st;
    const srt_state *r = &out->ref;
    out->q_cmp = r->q;
    if (ax->ref_mode == SRT_REF_MOTOR) out->q_cmp += ax->ff.r2 * r->a + ax->ff.r1 * r->v;
    out->error = out->q_cmp - measured;
    out->tau_ff = ax->ff_enabled ? srt_ff_torque(&ax->ff, r) : 0.0;
    out->tau_fric = srt_axis_friction(ax, r);
    out->tau_ff += out->tau_fric;
    return st;
}

static int finish(srt_axis *ax, int st, srt_tick_out *out)
{
    out->saturated = ax->pid.saturated;
    out->status = st;
    out->depth = srt_queue_depth(&ax->queue);
    ++ax->ticks;
    return st;
}

int srt_axis_tick(srt_axis *ax, double t, double measured, srt_tick_out *out)
{
    const int st = reference(ax, t, measured, out);
    if (st < 0) return st;
    out->tau = srt_pid_update(&ax->pid, out->error, out->tau_ff, &out->tau_p, &out->tau_i, &out->tau_d);
    return finish(ax, st, out);
}

int srt_axis_tick_stale(srt_axis *ax, double t, double last_measured, srt_tick_out *out)
{
    const int st = reference(ax, t, last_measured, out);
    if (st < 0) return st;
    out->tau = srt_pid_hold(&ax->pid, out->tau_ff, out->tau_p, out->tau_i, out->tau_d);
    return finish(ax, st, out);
}

int srt_axis_bench(srt_axis *ax, double t0, double dt, uint64_t n, double *ns_per_tick)
{
    if (!ax || !ns_per_tick || n == 0 || !(dt > 0.0)) return SRT_E_ARG;
    srt_tick_out out;
    double meas = ax->queue.hold.q;
    double sink = 0.0;
    const double start = (double)srt_rt_now_ns();
    for (uint64_t i = 0; i < n; ++i) {
        int rc = srt_axis_tick(ax, t0 + (double)i * dt, meas, &out);
        if (rc < 0) return rc;
        meas = out.ref.q - 1e-6 * out.tau;   /* keep a data dependence */
        sink += out.tau;
    }
    const double stop = (double)srt_rt_now_ns();
    *ns_per_tick = (stop - start) / (double)n;
    return isfinite(sink) ? SRT_OK : SRT_E_STATE;
}
