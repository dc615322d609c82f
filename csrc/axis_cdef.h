/* servo-rt C core: one axis tick = queue evaluation + feed-forward + PID. */

#define SRT_REF_LOAD   0   /* PID compares the measurement with the load reference theta2 */
#define SRT_REF_MOTOR  1   /* ... with theta1_ref = theta2 + r2*theta2'' + r1*theta2' (flexible model) */

typedef struct srt_axis {
    srt_queue queue;
    srt_pid pid;
    srt_ff ff;
    int32_t ff_enabled;     /* 0/1 */
    int32_t ref_mode;       /* SRT_REF_LOAD or SRT_REF_MOTOR */
    uint64_t ticks;
    srt_friction fric;      /* friction feed-forward, off unless srt_axis_set_friction */
} srt_axis;

typedef struct srt_tick_out {
    srt_state ref;          /* reference (load) state at t */
    double q_cmp;           /* position the PID compares with, rad */
    double error;           /* q_cmp - measured, rad */
    double tau_ff;          /* N*m */
    double tau_p, tau_i, tau_d;  /* N*m */
    double tau;             /* N*m, saturated total command */
    int32_t status;         /* result of the queue evaluation (SRT_OK, SRT_HOLD, ...) */
    int32_t saturated;      /* 1 if tau was clipped */
    uint32_t depth;         /* segments still queued */
    double tau_fric;        /* N*m, friction feed-forward (included in tau_ff) */
} srt_tick_out;

int srt_axis_init(srt_axis *ax, const srt_pid_params *pid, const srt_ff *ff, int32_t ff_enabled,
                  int32_t ref_mode, double t, const srt_state *initial);
/* Friction feed-forward tau_c*tanh(v/v_eps) + b*v added to tau_ff, with v the motor
 * velocity consistent with the reference: v = v_ref + r2*jerk_ref + r1*acc_ref (r2 = r1 = 0
 * for feed-forward given as gains).  Copies *f; SRT_E_ARG for a bad value (axis unchanged). */
int srt_axis_set_friction(srt_axis *ax, const srt_friction *f);
/* The friction feed-forward of the axis for reference state *r (N*m; 0 when off). */
double srt_axis_friction(const srt_axis *ax, const srt_state *r);
/* One control cycle at time t (s) with the measured position (rad). */
int srt_axis_tick(srt_axis *ax, double t, double measured, srt_tick_out *out);
/* A cycle without a fresh measurement: the reference and feed-forward at t as in
 * srt_axis_tick, the PID held (srt_pid_hold with the P, I, D terms *out holds from the last
 * tick); `error` is against the last measurement, for information only. */
int srt_axis_tick_stale(srt_axis *ax, double t, double last_measured, srt_tick_out *out);
/* Benchmark helper: n ticks at period dt measured inside C (CLOCK_MONOTONIC);
 * the measurement is fed back as the reference position. Writes ns per tick. */
int srt_axis_bench(srt_axis *ax, double t0, double dt, uint64_t n, double *ns_per_tick);
