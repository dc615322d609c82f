/* servo-rt C core: polynomial segments and the segment queue.
 *
 * A segment is a polynomial in NORMALISED FORWARD time
 *     x = (t - t0) / T,  x in [0, 1],
 *     q(t) = sum_{k=0..degree} c[k] * x^k            (c in rad)
 *     d^n q / dt^n = (d^n/dx^n sum c[k] x^k) / T^n    (chain rule)
 * The paper's normalised time is u = 1 - x (it runs 1 -> 0); the planner
 * converts.  Unused coefficients above `degree` must be zero. */

#define SRT_MAX_DEGREE 9
#define SRT_NCOEF 10
#define SRT_QUEUE_CAP 1024     /* segments; a power of two */

typedef struct srt_segment {
    double t0;              /* start time, s */
    double T;               /* duration, s (> 0) */
    double c[10];           /* coefficients in x = (t - t0)/T, rad */
    int32_t degree;         /* 0..SRT_MAX_DEGREE */
    int32_t tag;            /* caller's label (waypoint index, move id); not used by C */
} srt_segment;

/* Single-producer / single-consumer ring of segments.  The producer (planner
 * thread) calls srt_queue_push; the consumer (the tick) calls srt_queue_eval.
 * No locks and no allocation: head and tail are accessed atomically. */
typedef struct srt_queue {
    srt_segment seg[1024];
    uint32_t head;          /* next slot to read; written by the consumer only */
    uint32_t tail;          /* next slot to write; written by the producer only */
    srt_state hold;         /* end state of the last segment consumed (or the initial state) */
    double t_end;           /* time at which `hold` was reached, s */
    double hold_T;          /* duration of the segment that ended in `hold`, s (0: none) */
    double hold_scale;      /* max |c_k| of that segment, rad: the round-off scale of `hold` */
    double tail_t_end;      /* end time of the last pushed segment, s (producer side) */
    srt_state tail_state;   /* end state of the last pushed segment (producer side) */
    uint64_t popped;        /* segments consumed so far */
} srt_queue;

/* Evaluate q..snap of one segment at absolute time t (extrapolates outside [t0, t0+T]). */
int srt_segment_eval(const srt_segment *seg, double t, srt_state *out);
/* Check a segment (finite coefficients, T > 0, degree in range, zeros above degree). */
int srt_segment_check(const srt_segment *seg);
/* Sample a sorted, gap-free array of segments at n times (any order); between
 * segments and past the end the same rules as the queue apply: at a knot the
 * later segment, after the end the final state with derivatives zero. */
int srt_sample(const srt_segment *segs, size_t nseg, const double *t, size_t n, srt_state *out);

int srt_queue_init(srt_queue *q, double t, const srt_state *initial);
/* Append a copy of *seg. Fails with SRT_E_FULL, or SRT_E_ORDER if seg->t0 is
 * before the end of the last pushed segment or its start position differs
 * from that end position by more than 1e-9 (relative). */
int srt_queue_push(srt_queue *q, const srt_segment *seg);
/* Reference state at time t (non-decreasing between calls). Segments that end
 * at or before t are consumed. Returns SRT_OK, SRT_HOLD, SRT_STARVED or SRT_WAITING.
 * STARVED: the queue ran dry while the end state still moved, i.e.
 * |v|*T > 1e-9 * max(1, |q|, max_k |c_k|) with T and c of the last segment
 * (the end state is computed from c, so round-off is relative to the largest c_k). */
int srt_queue_eval(srt_queue *q, double t, srt_state *out);
/* Number of segments waiting (producer or consumer side). */
uint32_t srt_queue_depth(const srt_queue *q);
/* Consumer side: drop everything queued and hold `state` from time t. Only
 * call while the producer is idle. */
int srt_queue_reset(srt_queue *q, double t, const srt_state *state);
