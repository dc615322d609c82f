/* servo-rt C core: plant models for the offline simulator and the simulated drive.
 *
 * Three models share one state vector x[4] = {motor angle, motor velocity,
 * link angle, link velocity} and one integrator (classic fixed-step RK4 with
 * `substeps` sub-steps per srt_plant_step call, the torque held constant over
 * the call: a zero-order hold, as a drive's current loop delivers it).
 *
 * SRT_PLANT_TWO_MASS  eq. (13):  J1 th1'' + b1 th1' + k (th1 - th2) = tau
 *                                J2 th2'' + b2 th2' - k (th1 - th2) = 0
 *                     both angles on the same side (rad), tau in N*m.
 * SRT_PLANT_SPONG     eq. (17), Spong's single-link flexible joint with gravity:
 *                                D ql'' + mgl sin(ql) + k (ql - qr) = 0
 *                                J qr'' - k (ql - qr) = tau
 *                     x = {qr, qr', ql, ql'} (motor first, like the others).
 * SRT_PLANT_HD_ARM    servo motor + harmonic drive (ratio N) + rigid link:
 *     phi   = th_m / N - th_l                        (flexspline twist, link side, rad)
 *     T_s   = K(phi) + c_hd (w_m / N - w_l)          (link-side torque through the gear, N*m)
 *     J_m w_m' = sat(tau) - b_m w_m - tc_m s(w_m / w_c) - T_s / N         (motor side)
 *     J_l w_l' = T_s - b_l w_l - mgl sin(th_l)                            (link side)
 *     K(phi): the makers' three-slope curve, odd in phi: slope K1 up to |T| = T1,
 *     K2 up to T2, K3 beyond.  Tip accelerometer: a_tan = r_acc * w_l'.
 *     s(x): smoothed sign, x (27 + x^2)/(27 + 9 x^2) for |x| < 3, sign(x) beyond (the
 *     [3/2] Pade approximant of tanh: odd, monotone, C1, within 0.024 of tanh).
 *     Motor encoder: floor(th_m * counts / 2pi) * 2pi / counts (counts = 0: ideal).
 */

#define SRT_PLANT_TWO_MASS 1
#define SRT_PLANT_SPONG    2
#define SRT_PLANT_HD_ARM   3

typedef struct srt_two_mass_params {
    double J1;   /* kg*m^2, actuator (motor-side) inertia, > 0 */
    double J2;   /* kg*m^2, load inertia, > 0 */
    double b1;   /* N*m*s/rad, actuator viscous damping to ground, >= 0 */
    double b2;   /* N*m*s/rad, load viscous damping to ground, >= 0 */
    double k;    /* N*m/rad, shaft stiffness, > 0 */
} srt_two_mass_params;

typedef struct srt_spong_params {
    double D;    /* kg*m^2, link inertia about the joint, > 0 */
    double J;    /* kg*m^2, motor (rotor) inertia, > 0 */
    double mgl;  /* N*m, m*g*l of the link (0: no gravity), >= 0 */
    double k;    /* N*m/rad, joint stiffness, > 0 */
} srt_spong_params;

typedef struct srt_hd_params {
    double J_m;        /* kg*m^2, motor side: rotor + wave generator + coupling, > 0 */
    double b_m;        /* N*m*s/rad, motor side viscous friction, >= 0 */
    double tc_m;       /* N*m, motor side Coulomb friction (motor + gear input), >= 0 */
    double w_c;        /* rad/s, motor side: smoothing width of the Coulomb friction, > 0 */
    double tau_max;    /* N*m, motor torque limit (peak), > 0 */
    double N;          /* gear ratio (motor turns per link turn), >= 1 */
    double K1;         /* N*m/rad, link side: torsional stiffness 0..T1, > 0 */
    double K2;         /* N*m/rad, link side: T1..T2, > 0 */
    double K3;         /* N*m/rad, link side: above T2, > 0 */
    double T1;         /* N*m, link side: first breakpoint, > 0 */
    double T2;         /* N*m, link side: second breakpoint, >= T1 */
    double c_hd;       /* N*m*s/rad, link side: structural damping of the flexspline, >= 0 */
    double J_l;        /* kg*m^2, link side: link + payload about the joint axis, > 0 */
    double b_l;        /* N*m*s/rad, link side: output bearing viscous friction, >= 0 */
    double mgl;        /* N*m, link side: gravity moment m*g*l (0: horizontal plane), >= 0 */
    double r_acc;      /* m, accelerometer radius from the joint axis, >= 0 */
    double enc_counts; /* counts per motor revolution (0: ideal encoder), >= 0 */
} srt_hd_params;

typedef struct srt_plant {
    int32_t kind;          /* SRT_PLANT_* */
    int32_t substeps;      /* RK4 sub-steps per srt_plant_step, >= 1 */
    srt_two_mass_params tm;
    srt_spong_params sp;
    srt_hd_params hd;
    double x[4];           /* motor angle rad, motor velocity rad/s, link angle rad, link vel rad/s */
    double t;              /* s, plant time */
    double tau;            /* N*m, last torque applied (after the torque limit) */
    double aux[8];         /* derived constants set by the init function (do not write) */
} srt_plant;

/* Sensor view of the plant at its current state. */
typedef struct srt_plant_meas {
    double motor_q;        /* rad, motor side, as the encoder reports it (quantised) */
    double motor_q_true;   /* rad, motor side, exact */
    double motor_v;        /* rad/s, motor side */
    double link_q;         /* rad, link side */
    double link_v;         /* rad/s, link side */
    double link_acc;       /* rad/s^2, link side angular acceleration */
    double tip_acc;        /* m/s^2, tangential acceleration at r_acc (HD arm; 0 otherwise) */
    double shaft_torque;   /* N*m, torque through the spring (link side for the HD arm) */
    double twist;          /* rad, spring deflection (link side for the HD arm) */
} srt_plant_meas;

int srt_plant_init_two_mass(srt_plant *p, const srt_two_mass_params *prm, int32_t substeps);
int srt_plant_init_spong(srt_plant *p, const srt_spong_params *prm, int32_t substeps);
int srt_plant_init_hd(srt_plant *p, const srt_hd_params *prm, int32_t substeps);
/* Set the state (x[4] as above) and the time. */
int srt_plant_set_state(srt_plant *p, const double *x, double t);
/* State derivative dx[4] at state x under motor torque tau (N*m, before the limit). */
int srt_plant_deriv(const srt_plant *p, const double *x, double tau, double *dx);
/* Advance by dt (s) under constant torque tau (N*m): `substeps` RK4 steps of dt/substeps. */
int srt_plant_step(srt_plant *p, double tau, double dt);
/* Sensors at the current state (accelerations use the last applied torque). */
int srt_plant_measure(const srt_plant *p, srt_plant_meas *out);
/* Mechanical energy (J): kinetic + spring (+ gravity m*g*l*(1 - cos q_link)). */
int srt_plant_energy(const srt_plant *p, double *energy);
/* Harmonic drive: link-side spring torque (N*m) at twist phi (rad) and the stored
 * energy (J); the three-slope catalogue curve. */
double srt_hd_spring_torque(const srt_hd_params *prm, double phi);
double srt_hd_spring_energy(const srt_hd_params *prm, double phi);
