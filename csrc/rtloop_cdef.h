/* servo-rt C core: the real-time periodic loop (absolute deadlines on CLOCK_MONOTONIC),
 * its timing statistics, and the real-time set-up helpers.
 * cffi cdef header: plain declarations only (see build_core.py).
 *
 * All times are integer nanoseconds of CLOCK_MONOTONIC (the clock of Python's
 * time.monotonic_ns() on Linux). Nothing here allocates: the histograms live in the
 * srt_rtloop struct, per-tick samples go to optional caller-provided arrays.
 *
 * Vocabulary (per tick k, deadline D_k = start + k * period):
 *   wake latency   wake - D_k, read right after clock_nanosleep returns (what cyclictest measures)
 *   start latency  start - D_k, where start is when the caller's tick code really began (for a
 *                  Python loop: after the GIL was re-acquired; the caller passes it to the next wait)
 *   cycle time     start_k - start_{k-1}
 *   work time      (entry of the next wait) - start_k: what the tick itself cost
 *   overrun        a deadline that had already passed when the loop came to wait for it
 *                  (the previous tick's latency + work exceeded the period, or the sleep overslept) */

/* Overrun policies. */
#define SRT_OVERRUN_SKIP     0   /* drop the missed deadlines, next tick on the first future one */
#define SRT_OVERRUN_CATCHUP  1   /* keep every deadline: late ticks run back to back */

#define SRT_HIST_BINS 4096       /* bins per histogram (literal 4096 below) */

/* Histogram of non-negative durations: bin i counts samples in [i*bin_ns, (i+1)*bin_ns).
 * Negative samples count in bin 0, samples >= 4096*bin_ns in `overflow` (max_ns stays exact). */
typedef struct srt_hist {
    uint64_t bins[4096];
    uint64_t overflow;
    uint64_t count;
    int64_t bin_ns;         /* bin width, ns (> 0) */
    int64_t min_ns;         /* exact minimum seen (INT64_MAX when empty) */
    int64_t max_ns;         /* exact maximum seen (INT64_MIN when empty) */
    double sum_ns;          /* for the mean */
} srt_hist;

int srt_hist_init(srt_hist *h, int64_t bin_ns);
void srt_hist_add(srt_hist *h, int64_t v_ns);
/* Upper edge (ns) of the bin that holds quantile p in [0, 1]; max_ns for p == 1 or when the
 * quantile falls in the overflow. Writes 0 when empty. */
int srt_hist_quantile(const srt_hist *h, double p, int64_t *out_ns);

/* Timing of the tick that a wait just released. */
typedef struct srt_tick_timing {
    uint64_t index;         /* deadline index k (counts skipped deadlines): control time = k * period */
    int64_t deadline_ns;    /* D_k */
    int64_t wake_ns;        /* CLOCK_MONOTONIC when the sleep returned */
    int64_t latency_ns;     /* wake_ns - deadline_ns */
    uint32_t missed;        /* deadlines skipped just before this one (SRT_OVERRUN_SKIP) */
    int32_t overrun;        /* 1 if D_k (or an earlier skipped one) had passed before the wait */
} srt_tick_timing;

typedef struct srt_rtloop {
    int64_t period_ns;
    int32_t policy;         /* SRT_OVERRUN_SKIP or SRT_OVERRUN_CATCHUP */
    int32_t running;        /* 1 between srt_rtloop_start and the end */
    int64_t start_ns;       /* D_0 */
    uint64_t next_index;    /* index of the next deadline to wait for */
    uint64_t ticks;         /* ticks released by srt_rtloop_wait */
    uint64_t overruns;      /* waits that found their deadline already past */
    uint64_t missed;        /* deadlines skipped in total (SRT_OVERRUN_SKIP) */
    int64_t last_wake_ns;
    int64_t last_start_ns;  /* start of the previous tick (0 before the first) */
    int64_t last_deadline_ns;
    int32_t sleep_errors;   /* clock_nanosleep failures other than EINTR */
    int32_t _pad;
    int64_t wake_early_ns;  /* sleep to D_k - wake_early_ns, then spin on the clock to D_k
                             * (0: sleep to D_k); srt_rtloop_set_wake_early */
    uint64_t early_late;    /* waits whose early wake-up still came after D_k (no spin) */
    srt_hist wake;          /* wake latency */
    srt_hist start;         /* start latency */
    srt_hist cycle;         /* start-to-start time */
    srt_hist work;          /* tick work time */
    /* Optional per-tick sample arrays (caller-owned, NULL = not recorded), written as a ring of
     * `cap` entries at index (tick number - 1) % cap. Start latency, cycle and work of tick k are
     * known only at the wait that follows it; they land at tick k's index. */
    int64_t *buf_wake;
    int64_t *buf_start;
    int64_t *buf_cycle;
    int64_t *buf_work;
    uint64_t cap;
} srt_rtloop;

/* period_ns > 0, bin_ns > 0 (histogram bin width, e.g. 1000 = 1 us). Clears everything;
 * no buffers. */
int srt_rtloop_init(srt_rtloop *L, int64_t period_ns, int32_t policy, int64_t bin_ns);
/* Attach sample arrays (any may be NULL; cap 0 detaches). Call before srt_rtloop_start. */
int srt_rtloop_set_buffers(srt_rtloop *L, int64_t *wake, int64_t *start, int64_t *cycle,
                           int64_t *work, uint64_t cap);
/* Wake wake_early_ns before each deadline and spin (reading CLOCK_MONOTONIC) until it has
 * come: the tick then starts within the clock's resolution of D_k unless the early wake-up
 * itself was later than wake_early_ns, at the cost of that much CPU per period.
 * 0 <= wake_early_ns < period_ns / 2, else SRT_E_ARG. Call before srt_rtloop_start. */
int srt_rtloop_set_wake_early(srt_rtloop *L, int64_t wake_early_ns);
/* Clear counters and histograms (keeps period, policy, buffers, wake_early_ns) and set
 * D_0 = now + period. */
int srt_rtloop_start(srt_rtloop *L);
/* Sleep until the next deadline (clock_nanosleep, TIMER_ABSTIME, EINTR retried), record its wake
 * latency, apply the overrun policy and fill *out (may be NULL).
 * prev_start_ns: CLOCK_MONOTONIC at which the caller began the tick that the previous wait
 * released (after it re-acquired the GIL, say); 0 = use that tick's wake time. It yields the
 * start latency, cycle and work time of that tick. Returns SRT_OK, or SRT_E_SYS if
 * clock_nanosleep failed (errno kept), SRT_E_STATE if not started. */
int srt_rtloop_wait(srt_rtloop *L, int64_t prev_start_ns, srt_tick_timing *out);
/* Record the start/cycle/work of the last tick (call once after the loop's final wait). */
int srt_rtloop_finish(srt_rtloop *L, int64_t last_start_ns);

/* Benchmark baseline: n ticks of an empty loop at period_ns on *stats, which must have been
 * initialised by srt_rtloop_init (its buffers and policy are kept; its period is set to
 * period_ns). Runs on the calling thread; cffi releases the GIL for the whole call. */
int srt_rt_bare_loop(int64_t period_ns, uint64_t n, srt_rtloop *stats);

/* CLOCK_MONOTONIC now, ns. */
int64_t srt_rt_now_ns(void);

/* Real-time set-up. Each returns SRT_OK or SRT_E_SYS with errno kept (read ffi.errno):
 * EPERM means not permitted (no CAP_SYS_NICE / RLIMIT_RTPRIO, no CAP_IPC_LOCK / RLIMIT_MEMLOCK). */
#define SRT_MLOCK_CURRENT 1
#define SRT_MLOCK_FUTURE  2
int srt_rt_mlockall(int32_t flags);
int srt_rt_munlockall(void);
/* Touch `bytes` (<= 262144) of stack so that it is resident before the loop starts. */
int srt_rt_prefault_stack(uint64_t bytes);
/* SCHED_FIFO at priority 1..99 for the CALLING THREAD only; priority 0 = back to SCHED_OTHER. */
int srt_rt_set_fifo(int32_t priority);
/* Pin the calling thread to one CPU (cpu >= 0). */
int srt_rt_set_affinity(int32_t cpu);
/* Scheduling policy (SCHED_OTHER 0, SCHED_FIFO 1, SCHED_RR 2, ...) and priority of the calling thread. */
int srt_rt_get_sched(int32_t *policy, int32_t *priority);
