/* servo-rt C core: the simulated drive's own control loops (CSP, CSV, IP; CST passes the
 * torque through), one implementation for the C drive cycle (drivecycle.c), the Python
 * SimulatedDrive and the offline fig9 CSP rows (servo_rt.drive.loops).
 * cffi cdef header: plain declarations only (see build_core.py).
 *
 * Everything motor side: q, v in rad, rad/s, torques in N*m, dt in s. The cascade
 * (docs/plant.md "The drive's loops"):
 *   position P:  v_cmd = Kpp (q_t - q) + v_ff            Kpp = kp / kd   (1/s)
 *   velocity PI: tau   = Kvp [(v_cmd - v) + (1/Tn) Int (v_cmd - v) dt] + tau_ff
 *                                                         Kvp = kd        (N*m*s/rad)
 * computed as  p = kp (q_t - q) + kd (v_ff - v)   (= Kvp (v_cmd - v) without dividing by kd),
 *              I += p dt / Tn (Tn = 0: no integral), |I| <= limit,   tau = p + I + tau_ff.
 * CSV: the velocity loop alone (kp not used), v_cmd = v_t + v_ff. CST: tau = tau_t + tau_ff.
 * IP: CSP on a setpoint that moves linearly to each interpolation point (0x60C1:1) over
 * the interpolation period (0x60C2); the slope is the velocity feed-forward. */

typedef struct srt_dloop_gains {
    double kp;          /* N*m/rad    position stiffness Kvp * Kpp (0x2012:1) */
    double kd;          /* N*m*s/rad  velocity loop gain Kvp (0x2012:2) */
    double tn;          /* s          velocity loop integral time (0x2012:3; 0: P only) */
} srt_dloop_gains;

typedef struct srt_dloop {
    srt_dloop_gains g;
    double integ;       /* N*m, the integral term */
    double ip_q;        /* rad, IP: the interpolated setpoint */
    double ip_v;        /* rad/s, IP: its slope */
    double ip_left;     /* s, IP: time until the setpoint reaches the last point */
} srt_dloop;

typedef struct srt_dloop_in {
    int32_t mode;       /* SRT_MODE_* (an other value: no torque) */
    int32_t ip_enable;  /* IP: controlword bit 4 */
    double q_t;         /* rad, CSP target position 0x607A */
    double v_t;         /* rad/s, CSV target velocity 0x60FF */
    double tau_t;       /* N*m, CST target torque 0x6071 */
    double v_ff;        /* rad/s, velocity offset 0x60B1 */
    double tau_ff;      /* N*m, torque offset 0x60B2 */
    double ip_x;        /* rad, IP interpolation data record 0x60C1:1 */
    double ip_period;   /* s, IP interpolation time period 0x60C2 (<= 0: one dt) */
    double q, v;        /* rad, rad/s: the measurements */
    double limit;       /* N*m, > 0: clamp of the integral term (the drive's max torque) */
} srt_dloop_in;

/* Gains checked (finite, >= 0); the state reset to rest at q. SRT_OK or SRT_E_ARG. */
int srt_dloop_init(srt_dloop *l, const srt_dloop_gains *g, double q);
/* On enable, a mode change, quick stop: integral 0, the IP setpoint at q, not moving. */
void srt_dloop_reset(srt_dloop *l, double q);
/* The motor torque (N*m, before the drive's torque limit) for the next dt. */
double srt_dloop_torque(srt_dloop *l, const srt_dloop_in *in, double dt);
