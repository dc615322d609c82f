/* servo-rt C core: fourth-order feed-forward and PID.
 * Units: torque in N*m, position in rad, time in s. */

/* tau_ff = (a4*snap + a3*jerk + a2*acc + a1*vel) / k   (of the LOAD trajectory theta2)
 * From the two-mass-spring model  J1 th1'' + b1 th1' + k (th1 - th2) = tau,
 *                                 J2 th2'' + b2 th2' - k (th1 - th2) = 0:
 *   a4 = J1 J2, a3 = J1 b2 + J2 b1, a2 = (J1 + J2) k + b1 b2, a1 = (b1 + b2) k.
 * r2, r1 give the motor angle consistent with the load reference:
 *   theta1 = theta2 + r2 * theta2'' + r1 * theta2',  r2 = J2/k, r1 = b2/k. */
typedef struct srt_ff {
    double a4;   /* kg*m^2 * kg*m^2 ... : N*m*s^4/rad * (N*m/rad) before division by k */
    double a3;
    double a2;
    double a1;
    double k;    /* N*m/rad; divides all terms (use 1 for direct gains) */
    double r2;   /* s^2, motor-side reference shift per rad/s^2 of load acceleration */
    double r1;   /* s,   motor-side reference shift per rad/s of load velocity */
} srt_ff;

int srt_ff_init(srt_ff *ff, double a4, double a3, double a2, double a1, double k);
int srt_ff_from_physical(srt_ff *ff, double J1, double J2, double b1, double b2, double k);
double srt_ff_torque(const srt_ff *ff, const srt_state *ref);

/* PID on the position error e = q_ref - q_meas (one table of parameters with units;
 * see docs/pid.md). Derivative on the error through a first-order low-pass,
 * integrator clamped to |I| <= i_limit, conditional integration (anti-windup)
 * while the output is saturated in the direction of the error. */
typedef struct srt_pid_params {
    double kp;          /* N*m/rad          proportional gain */
    double ki;          /* N*m/(rad*s)      integral gain */
    double kd;          /* N*m*s/rad        derivative gain */
    double d_tau;       /* s                derivative low-pass time constant (0 = unfiltered) */
    double i_limit;     /* N*m              clamp of the integral term (0 = integrator off) */
    double out_limit;   /* N*m              saturation of the total command, PID + FF (> 0) */
    double dt;          /* s                control period (> 0) */
} srt_pid_params;

typedef struct srt_pid {
    srt_pid_params p;
    double integ;       /* N*m, integral term */
    double e_prev;      /* rad */
    double d_filt;      /* rad/s, filtered error derivative */
    int32_t primed;     /* 0 until the first update */
    int32_t saturated;  /* 1 if the last output was clipped */
    int32_t held;       /* ticks held since the last update (stale measurements) */
    int32_t _pad;
} srt_pid;

int srt_pid_init(srt_pid *pid, const srt_pid_params *p);
void srt_pid_reset(srt_pid *pid);
/* One PID step with error e (rad) and feed-forward ff (N*m); returns the saturated
 * command in N*m; the split is written to *p_term, *i_term, *d_term if not NULL. */
double srt_pid_update(srt_pid *pid, double e, double ff, double *p_term, double *i_term, double *d_term);
/* A tick without a fresh measurement: the state is kept (no integration, no derivative
 * update; the next update's derivative spans the held ticks) and the command is the last
 * P + I + D terms (given) plus this tick's feed-forward, saturated. */
double srt_pid_hold(srt_pid *pid, double ff, double p_term, double i_term, double d_term);

/* Friction feed-forward (motor side):
 *   tau_fric = tau_c * tanh(v / v_eps) + b * v        (N*m)
 * v = motor velocity consistent with the reference (rad/s), see srt_axis_tick.
 * Off (enabled = 0) after srt_axis_init; srt_axis_set_friction switches it on. */
typedef struct srt_friction {
    int32_t enabled;    /* 0/1 */
    double tau_c;       /* N*m        Coulomb friction, >= 0 */
    double v_eps;       /* rad/s      smoothing velocity of the Coulomb term, > 0 */
    double b;           /* N*m*s/rad  viscous friction, >= 0 */
} srt_friction;

/* Validates f (finite, tau_c >= 0, v_eps > 0, b >= 0, enabled 0/1): SRT_OK or SRT_E_ARG. */
int srt_friction_check(const srt_friction *f);
/* tau_fric at velocity v (rad/s); 0 when disabled. */
double srt_friction_torque(const srt_friction *f, double v);
