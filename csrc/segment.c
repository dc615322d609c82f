/* Polynomial segment evaluation and the lock-free segment queue. */
#include <math.h>
#include <string.h>

#include "servo_rt.h"

_Static_assert((SRT_QUEUE_CAP & (SRT_QUEUE_CAP - 1)) == 0, "queue capacity must be a power of two");
_Static_assert(sizeof(((srt_queue *)0)->seg) / sizeof(srt_segment) == SRT_QUEUE_CAP, "cdef and define agree");

/* Horner for p and its first four derivatives in x, then the chain rule. */
static void eval_poly(const srt_segment *seg, double x, srt_state *out)
{
    const double *c = seg->c;
    double p0 = 0.0, p1 = 0.0, p2 = 0.0, p3 = 0.0, p4 = 0.0;
    for (int k = seg->degree; k >= 0; --k) {
        /* synthetic division: p^(n)/n! accumulated */
        p4 = p4 * x + p3;
        p3 = p3 * x + p2;
        p2 = p2 * x + p1;
        p1 = p1 * x + p0;
        p0 = p0 * x + c[k];
    }
    /* p_n holds p^(n)(x)/n! */
    const double inv = 1.0 / seg->T;
    const double inv2 = inv * inv;
    out->q = p0;
    out->v = p1 * inv;
    out->a = 2.0 * p2 * inv2;
    out->j = 6.0 * p3 * inv2 * inv;
    out->s = 24.0 * p4 * inv2 * inv2;
}

int srt_segment_check(const srt_segment *seg)
{
    if (!seg) return SRT_E_ARG;
    if (seg->degree < 0 || seg->degree > SRT_MAX_DEGREE) return SRT_E_DEGREE;
    if (!isfinite(seg->t0) || !isfinite(seg->T) || !(seg->T > 0.0)) return SRT_E_ARG;
    for (int k = 0; k < SRT_NCOEF; ++k) {
        if (!isfinite(seg->c[k])) return SRT_E_ARG;
        if (k > seg->degree && seg->c[k] != 0.0) return SRT_E_DEGREE;
    }
    return SRT_OK;
}

int srt_segment_eval(const srt_segment *seg, double t, srt_state *out)
{
    if (!seg || !out) return SRT_E_ARG;
    if (seg->degree < 0 || seg->degree > SRT_MAX_DEGREE || !(seg->T > 0.0)) return SRT_E_DEGREE;
    eval_poly(seg, (t - seg->t0) / seg->T, out);
    return SRT_OK;
}

static void end_state(const srt_segment *seg, srt_state *out)
{
    eval_poly(seg, 1.0, out);
}

static void at_rest(srt_state *s)
{
    s->v = s->a = s->j = s->s = 0.0;
}

int srt_sample(const srt_segment *segs, size_t nseg, const double *t, size_t n, srt_state *out)
{
    if (!segs || !t || !out || nseg == 0) return SRT_E_ARG;
    const double t_end = segs[nseg - 1].t0 + segs[nseg - 1].T;
    for (size_t i = 0; i < n; ++i) {
        const double ti = t[i];
        if (ti >= t_end) {
            end_state(&segs[nseg - 1], &out[i]);
            if (ti > t_end) at_rest(&out[i]);
            continue;
        }
        /* binary search: last segment with t0 <= ti (the later one at a knot) */
        size_t lo = 0, hi = nseg;
        while (hi - lo > 1) {
            size_t mid = lo + (hi - lo) / 2;
            if (segs[mid].t0 <= ti) lo = mid; else hi = mid;
        }
        eval_poly(&segs[lo], (ti - segs[lo].t0) / segs[lo].T, &out[i]);
    }
    return SRT_OK;
}

/* ---- queue: single producer, single consumer ---- */

static inline uint32_t load_acq(const uint32_t *p) { return __atomic_load_n(p, __ATOMIC_ACQUIRE); }
static inline void store_rel(uint32_t *p, uint32_t v) { __atomic_store_n(p, v, __ATOMIC_RELEASE); }

int srt_queue_init(srt_queue *q, double t, const srt_state *initial)
{
    if (!q || !initial || !isfinite(t) || !isfinite(initial->q)) return SRT_E_ARG;
    memset(q, 0, sizeof *q);
    q->hold = *initial;
    at_rest(&q->hold);
    q->t_end = t;
    q->tail_t_end = t;
    q->tail_state = q->hold;
    return SRT_OK;
}

int srt_queue_reset(srt_queue *q, double t, const srt_state *state)
{
    if (!q || !state || !isfinite(t) || !isfinite(state->q)) return SRT_E_ARG;
    uint32_t tail = load_acq(&q->tail);
    q->hold = *state;
    at_rest(&q->hold);
    q->t_end = t;
    q->tail_t_end = t;
    q->tail_state = q->hold;
    store_rel(&q->head, tail);
    return SRT_OK;
}

uint32_t srt_queue_depth(const srt_queue *q)
{
    if (!q) return 0;
    return load_acq(&q->tail) - load_acq(&q->head);
}

int srt_queue_push(srt_queue *q, const srt_segment *seg)
{
    int rc = srt_segment_check(seg);
    if (!q) return SRT_E_ARG;
    if (rc != SRT_OK) return rc;
    uint32_t tail = q->tail;                 /* only we write it */
    uint32_t head = load_acq(&q->head);
    if (tail - head >= SRT_QUEUE_CAP) return SRT_E_FULL;
    /* continuity with what was pushed before (time and position) */
    const double tol_t = 1e-9 * fmax(1.0, fabs(q->tail_t_end));
    if (seg->t0 < q->tail_t_end - tol_t) return SRT_E_ORDER;
    const double q0 = seg->c[0];
    if (fabs(q0 - q->tail_state.q) > 1e-9 * fmax(1.0, fabs(q0))) return SRT_E_ORDER;
    q->seg[tail & (SRT_QUEUE_CAP - 1)] = *seg;
    end_state(seg, &q->tail_state);
    q->tail_t_end = seg->t0 + seg->T;
    store_rel(&q->tail, tail + 1);
    return SRT_OK;
}

int srt_queue_eval(srt_queue *q, double t, srt_state *out)
{
    if (!q || !out) return SRT_E_ARG;
    uint32_t head = q->head;                 /* only we write it */
    const uint32_t tail = load_acq(&q->tail);
    while (head != tail) {
        const srt_segment *seg = &q->seg[head & (SRT_QUEUE_CAP - 1)];
        const double t1 = seg->t0 + seg->T;
        if (t < t1) {
            if (t < seg->t0) {               /* gap before the next segment */
                store_rel(&q->head, head);
                *out = q->hold;
                at_rest(out);
                return SRT_WAITING;
            }
            store_rel(&q->head, head);
            eval_poly(seg, (t - seg->t0) / seg->T, out);
            return SRT_OK;
        }
        end_state(seg, &q->hold);
        q->t_end = t1;
        q->hold_T = seg->T;
        double scale = 0.0;
        for (int k = 0; k <= seg->degree; ++k) scale = fmax(scale, fabs(seg->c[k]));
        q->hold_scale = scale;
        ++head;
        ++q->popped;
    }
    store_rel(&q->head, head);
    const double T = q->hold_T;
    /* velocity only: an acceleration left at the end (a trapezoid's last phase) is a step
     * the hold removes, not motion */
    const double drift = fabs(q->hold.v) * T;
    const int moving = drift > 1e-9 * fmax(fmax(1.0, fabs(q->hold.q)), q->hold_scale);
    if (t == q->t_end && q->popped) {
        *out = q->hold;                      /* exactly at the end: the end state itself */
    } else {
        *out = q->hold;
        at_rest(out);
    }
    /* starvation: the end was reached while moving (above round-off) */
    return moving ? SRT_STARVED : SRT_HOLD;
}
