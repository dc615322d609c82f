/* servo-rt C core: offline closed-loop simulation, many control periods in one call.
 *
 * Each period i (t_i = t0 + i*dt): read the plant's sensors, run one axis tick
 * (queue -> evaluation -> feed-forward -> PID -> torque), hand the torque to the
 * plant and integrate it over dt.  With delay = 1 the torque computed at t_i is
 * applied from t_{i+1} (a synchronous CANopen drive latches it at the next SYNC);
 * the first period then applies cfg->tau_pending (0 N*m at the start).
 *
 * Torque quantisation: with tau_quantum > 0 the torque handed to the plant is
 * tau_quantum * nearbyint(tau / tau_quantum) (after the delay, before the plant's own
 * limit); tau[] keeps the command, tau_applied[] what the plant applied.
 *
 * Feedback: SRT_FB_MOTOR uses the motor encoder (motor side rad, quantised as the
 * plant's encoder is); SRT_FB_LINK uses the link angle times link_scale.
 * `link_scale` converts the link angle into the reference's units (N for the
 * harmonic-drive arm, whose references are motor-side rad; 1 otherwise).
 *
 * Gravity feed-forward (the C srt_ff is linear): when grav_tau != 0 the simulator
 * evaluates the tick itself with the same functions as srt_axis_tick and adds
 *     tau_ff += grav_tau * sin(grav_scale * q_ref)          (N*m)
 *     q_cmp  += grav_shift * sin(grav_scale * q_ref)        (only with SRT_REF_MOTOR)
 * e.g. Spong's model: grav_tau = m*g*l, grav_scale = 1, grav_shift = m*g*l / k.
 */

#define SRT_FB_MOTOR 0
#define SRT_FB_LINK  1

typedef struct srt_sim_cfg {
    double dt;           /* s, control period (> 0) */
    int32_t delay;       /* 0 or 1 control period of actuation delay */
    int32_t feedback;    /* SRT_FB_MOTOR or SRT_FB_LINK */
    double link_scale;   /* reference units per rad of link angle (> 0) */
    double grav_tau;     /* N*m, gravity feed-forward amplitude (0: off) */
    double grav_scale;   /* rad of link angle per reference unit */
    double grav_shift;   /* reference units per unit of sin(): motor-consistent shift */
    double tau_pending;  /* N*m, in/out: command latched for the next period (delay = 1);
                            set 0 before the first call, keep it between chunked calls */
    double tau_quantum;  /* N*m, >= 0: the applied torque is rounded to the nearest multiple
                            (ties to even), as a CiA 402 drive rounds its target torque
                            0x6071 to per mille of the rated torque 0x6076 (0: off) */
} srt_sim_cfg;

/* Caller-provided output arrays of length n (any may be NULL). */
typedef struct srt_sim_out {
    double *t;          /* s */
    double *ref_q;      /* reference position and derivatives (reference units: rad) */
    double *ref_v;
    double *ref_a;
    double *ref_j;
    double *ref_s;
    double *q_cmp;      /* position the PID compared with */
    double *meas;       /* measurement fed to the PID */
    double *tau;        /* N*m, command computed this period */
    double *tau_applied;/* N*m, torque applied over [t_i, t_i + dt) (delayed, limited) */
    double *tau_ff;     /* N*m */
    double *motor_q;    /* rad, motor side, exact */
    double *motor_v;    /* rad/s */
    double *link_q;     /* rad, link side */
    double *link_v;     /* rad/s */
    double *link_acc;   /* rad/s^2 */
    double *tip_acc;    /* m/s^2, tangential at the accelerometer (HD arm) */
    double *shaft_torque; /* N*m */
    int32_t *status;    /* tick status (SRT_OK, SRT_HOLD, ...) */
} srt_sim_out;

/* Run n control periods from t0 (plant time is set to t0).  Returns SRT_OK or the
 * first error (the outputs up to that period are written; *done tells how many). */
int srt_sim_run(srt_axis *ax, srt_plant *plant, srt_sim_cfg *cfg, double t0, uint64_t n,
                srt_sim_out *out, uint64_t *done);
