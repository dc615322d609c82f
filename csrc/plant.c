/* Plant models: two-mass-spring, Spong's flexible joint, harmonic-drive arm; RK4. */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

#define SRT_TWO_PI 6.283185307179586476925286766559

static int fin(double v) { return isfinite(v); }
static int pos(double v) { return isfinite(v) && v > 0.0; }
static int nonneg(double v) { return isfinite(v) && v >= 0.0; }

static int init_common(srt_plant *p, int32_t kind, int32_t substeps)
{
    if (substeps < 1) return SRT_E_ARG;
    memset(p, 0, sizeof *p);
    p->kind = kind;
    p->substeps = substeps;
    return SRT_OK;
}

int srt_plant_init_two_mass(srt_plant *p, const srt_two_mass_params *m, int32_t substeps)
{
    if (!p || !m) return SRT_E_ARG;
    if (!pos(m->J1) || !pos(m->J2) || !nonneg(m->b1) || !nonneg(m->b2) || !pos(m->k))
        return SRT_E_ARG;
    int rc = init_common(p, SRT_PLANT_TWO_MASS, substeps);
    if (rc != SRT_OK) return rc;
    p->tm = *m;
    return SRT_OK;
}

int srt_plant_init_spong(srt_plant *p, const srt_spong_params *m, int32_t substeps)
{
    if (!p || !m) return SRT_E_ARG;
    if (!pos(m->D) || !pos(m->J) || !nonneg(m->mgl) || !pos(m->k)) return SRT_E_ARG;
    int rc = init_common(p, SRT_PLANT_SPONG, substeps);
    if (rc != SRT_OK) return rc;
    p->sp = *m;
    return SRT_OK;
}

int srt_plant_init_hd(srt_plant *p, const srt_hd_params *m, int32_t substeps)
{
    if (!p || !m) return SRT_E_ARG;
    if (!pos(m->J_m) || !nonneg(m->b_m) || !nonneg(m->tc_m) || !pos(m->w_c) ||
        !pos(m->tau_max) || !(fin(m->N) && m->N >= 1.0) || !pos(m->K1) || !pos(m->K2) ||
        !pos(m->K3) || !pos(m->T1) || !(fin(m->T2) && m->T2 >= m->T1) || !nonneg(m->c_hd) ||
        !pos(m->J_l) || !nonneg(m->b_l) || !nonneg(m->mgl) || !nonneg(m->r_acc) ||
        !nonneg(m->enc_counts))
        return SRT_E_ARG;
    int rc = init_common(p, SRT_PLANT_HD_ARM, substeps);
    if (rc != SRT_OK) return rc;
    p->hd = *m;
    p->aux[0] = 1.0 / m->N;
    p->aux[1] = 1.0 / m->J_m;
    p->aux[2] = 1.0 / m->J_l;
    p->aux[3] = m->T1 / m->K1;
    p->aux[4] = p->aux[3] + (m->T2 - m->T1) / m->K2;
    p->aux[5] = 1.0 / m->w_c;
    return SRT_OK;
}

int srt_plant_set_state(srt_plant *p, const double *x, double t)
{
    if (!p || !x || !fin(t)) return SRT_E_ARG;
    for (int i = 0; i < 4; ++i)
        if (!fin(x[i])) return SRT_E_ARG;
    memcpy(p->x, x, sizeof p->x);
    p->t = t;
    return SRT_OK;
}

/* ---- harmonic drive stiffness curve (link side) ---- */

/* Smoothed sign for Coulomb friction: the [3/2] Pade approximant of tanh,
 * s(x) = x (27 + x^2) / (27 + 9 x^2) for |x| < 3 and sign(x) beyond.  It is odd,
 * monotone (s' = 9 (x^2 - 9)^2 / (27 + 9 x^2)^2 >= 0), reaches +-1 with zero slope at
 * |x| = 3 (C1) and stays within 0.024 of tanh(x); it costs one division. */
static inline double smooth_sign(double x)
{
    if (x >= 3.0) return 1.0;
    if (x <= -3.0) return -1.0;
    const double x2 = x * x;
    return x * (27.0 + x2) / (27.0 + 9.0 * x2);
}

static inline double spring(const srt_hd_params *m, double phi1, double phi2, double phi)
{
    const double a = fabs(phi);
    double t;
    if (a <= phi1) t = m->K1 * a;
    else if (a <= phi2) t = m->T1 + m->K2 * (a - phi1);
    else t = m->T2 + m->K3 * (a - phi2);
    return phi < 0.0 ? -t : t;
}

double srt_hd_spring_torque(const srt_hd_params *m, double phi)
{
    const double a = fabs(phi);
    const double phi1 = m->T1 / m->K1;
    const double phi2 = phi1 + (m->T2 - m->T1) / m->K2;
    double t;
    if (a <= phi1) t = m->K1 * a;
    else if (a <= phi2) t = m->T1 + m->K2 * (a - phi1);
    else t = m->T2 + m->K3 * (a - phi2);
    return phi < 0.0 ? -t : t;
}

double srt_hd_spring_energy(const srt_hd_params *m, double phi)
{
    const double a = fabs(phi);
    const double phi1 = m->T1 / m->K1;
    const double phi2 = phi1 + (m->T2 - m->T1) / m->K2;
    if (a <= phi1) return 0.5 * m->K1 * a * a;
    const double e1 = 0.5 * m->T1 * phi1;
    if (a <= phi2) {
        const double d = a - phi1;
        return e1 + m->T1 * d + 0.5 * m->K2 * d * d;
    }
    const double e2 = e1 + 0.5 * (m->T1 + m->T2) * (phi2 - phi1);
    const double d = a - phi2;
    return e2 + m->T2 * d + 0.5 * m->K3 * d * d;
}

static double clamp(double x, double lim)
{
    return x > lim ? lim : (x < -lim ? -lim : x);
}

/* Torque actually delivered by the motor for a command (the HD arm has a limit). */
static double applied_torque(const srt_plant *p, double tau)
{
    return p->kind == SRT_PLANT_HD_ARM ? clamp(tau, p->hd.tau_max) : tau;
}

/* Derivative for an already-limited torque; no argument checks (hot path).  Inlined
 * with a constant `kind` into the RK4 loop below, so the switch folds away. */
static inline __attribute__((always_inline))
void deriv_kind(const srt_plant *p, int32_t kind, const double *x, double tau, double *dx)
{
    dx[0] = x[1];
    dx[2] = x[3];
    switch (kind) {
    case SRT_PLANT_TWO_MASS: {
        const srt_two_mass_params *m = &p->tm;
        const double ts = m->k * (x[0] - x[2]);
        dx[1] = (tau - m->b1 * x[1] - ts) / m->J1;
        dx[3] = (ts - m->b2 * x[3]) / m->J2;
        break;
    }
    case SRT_PLANT_SPONG: {
        const srt_spong_params *m = &p->sp;
        const double ts = m->k * (x[0] - x[2]);   /* k (qr - ql) */
        dx[1] = (tau - ts) / m->J;
        dx[3] = (ts - m->mgl * sin(x[2])) / m->D;
        break;
    }
    default: { /* SRT_PLANT_HD_ARM */
        const srt_hd_params *m = &p->hd;
        const double inv_n = p->aux[0];
        const double phi = x[0] * inv_n - x[2];
        const double ts = spring(m, p->aux[3], p->aux[4], phi) + m->c_hd * (x[1] * inv_n - x[3]);
        double fric = m->b_m * x[1];
        if (m->tc_m != 0.0) fric += m->tc_m * smooth_sign(x[1] * p->aux[5]);
        double tl = ts - m->b_l * x[3];
        if (m->mgl != 0.0) tl -= m->mgl * sin(x[2]);
        dx[1] = (tau - fric - ts * inv_n) * p->aux[1];
        dx[3] = tl * p->aux[2];
        break;
    }
    }
}

static void deriv(const srt_plant *p, const double *x, double tau, double *dx)
{
    deriv_kind(p, p->kind, x, tau, dx);
}

static inline __attribute__((always_inline))
void rk4_steps(srt_plant *p, int32_t kind, double u, double h)
{
    double *x = p->x;
    double k1[4], k2[4], k3[4], k4[4], y[4];
    for (int32_t s = 0; s < p->substeps; ++s) {
        deriv_kind(p, kind, x, u, k1);
        for (int i = 0; i < 4; ++i) y[i] = x[i] + 0.5 * h * k1[i];
        deriv_kind(p, kind, y, u, k2);
        for (int i = 0; i < 4; ++i) y[i] = x[i] + 0.5 * h * k2[i];
        deriv_kind(p, kind, y, u, k3);
        for (int i = 0; i < 4; ++i) y[i] = x[i] + h * k3[i];
        deriv_kind(p, kind, y, u, k4);
        for (int i = 0; i < 4; ++i) x[i] += h / 6.0 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
    }
}

int srt_plant_deriv(const srt_plant *p, const double *x, double tau, double *dx)
{
    if (!p || !x || !dx || !fin(tau)) return SRT_E_ARG;
    if (p->kind < SRT_PLANT_TWO_MASS || p->kind > SRT_PLANT_HD_ARM) return SRT_E_STATE;
    deriv(p, x, applied_torque(p, tau), dx);
    return SRT_OK;
}

int srt_plant_step(srt_plant *p, double tau, double dt)
{
    if (!p || !fin(tau) || !pos(dt)) return SRT_E_ARG;
    if (p->kind < SRT_PLANT_TWO_MASS || p->kind > SRT_PLANT_HD_ARM || p->substeps < 1)
        return SRT_E_STATE;
    const double u = applied_torque(p, tau);
    const double h = dt / (double)p->substeps;
    double *x = p->x;
    switch (p->kind) {
    case SRT_PLANT_TWO_MASS: rk4_steps(p, SRT_PLANT_TWO_MASS, u, h); break;
    case SRT_PLANT_SPONG: rk4_steps(p, SRT_PLANT_SPONG, u, h); break;
    default: rk4_steps(p, SRT_PLANT_HD_ARM, u, h); break;
    }
    p->t += dt;
    p->tau = u;
    for (int i = 0; i < 4; ++i)
        if (!fin(x[i])) return SRT_E_STATE;
    return SRT_OK;
}

int srt_plant_measure(const srt_plant *p, srt_plant_meas *out)
{
    if (!p || !out) return SRT_E_ARG;
    if (p->kind < SRT_PLANT_TWO_MASS || p->kind > SRT_PLANT_HD_ARM) return SRT_E_STATE;
    double dx[4];
    deriv(p, p->x, p->tau, dx);
    memset(out, 0, sizeof *out);
    out->motor_q_true = p->x[0];
    out->motor_q = p->x[0];
    out->motor_v = p->x[1];
    out->link_q = p->x[2];
    out->link_v = p->x[3];
    out->link_acc = dx[3];
    switch (p->kind) {
    case SRT_PLANT_TWO_MASS:
        out->twist = p->x[0] - p->x[2];
        out->shaft_torque = p->tm.k * out->twist;
        break;
    case SRT_PLANT_SPONG:
        out->twist = p->x[0] - p->x[2];
        out->shaft_torque = p->sp.k * out->twist;
        break;
    default: {
        const srt_hd_params *m = &p->hd;
        out->twist = p->x[0] / m->N - p->x[2];
        out->shaft_torque = srt_hd_spring_torque(m, out->twist)
                            + m->c_hd * (p->x[1] / m->N - p->x[3]);
        out->tip_acc = m->r_acc * dx[3];
        if (m->enc_counts > 0.0) {
            const double q = SRT_TWO_PI / m->enc_counts;   /* rad per count */
            out->motor_q = floor(p->x[0] / q) * q;
        }
        break;
    }
    }
    return SRT_OK;
}

int srt_plant_energy(const srt_plant *p, double *energy)
{
    if (!p || !energy) return SRT_E_ARG;
    const double *x = p->x;
    switch (p->kind) {
    case SRT_PLANT_TWO_MASS: {
        const srt_two_mass_params *m = &p->tm;
        const double d = x[0] - x[2];
        *energy = 0.5 * (m->J1 * x[1] * x[1] + m->J2 * x[3] * x[3] + m->k * d * d);
        return SRT_OK;
    }
    case SRT_PLANT_SPONG: {
        const srt_spong_params *m = &p->sp;
        const double d = x[0] - x[2];
        *energy = 0.5 * (m->J * x[1] * x[1] + m->D * x[3] * x[3] + m->k * d * d)
                  + m->mgl * (1.0 - cos(x[2]));
        return SRT_OK;
    }
    case SRT_PLANT_HD_ARM: {
        const srt_hd_params *m = &p->hd;
        *energy = 0.5 * (m->J_m * x[1] * x[1] + m->J_l * x[3] * x[3])
                  + srt_hd_spring_energy(m, x[0] / m->N - x[2]) + m->mgl * (1.0 - cos(x[2]));
        return SRT_OK;
    }
    default:
        return SRT_E_STATE;
    }
}
