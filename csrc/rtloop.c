/* The real-time periodic loop: absolute deadlines on CLOCK_MONOTONIC, timing statistics
 * without allocation, overrun policy, and real-time set-up helpers (see rtloop_cdef.h). */
#include <errno.h>
#include <pthread.h>
#include <sched.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

#include "servo_rt.h"
#include "rtthread.h"

#define NS_PER_S 1000000000LL
#define PREFAULT_MAX 262144

/* ---- histogram ----------------------------------------------------------------------- */

int srt_hist_init(srt_hist *h, int64_t bin_ns)
{
    if (!h || bin_ns <= 0) return SRT_E_ARG;
    memset(h, 0, sizeof *h);
    h->bin_ns = bin_ns;
    h->min_ns = INT64_MAX;
    h->max_ns = INT64_MIN;
    return SRT_OK;
}

void srt_hist_add(srt_hist *h, int64_t v)
{
    if (v < h->min_ns) h->min_ns = v;
    if (v > h->max_ns) h->max_ns = v;
    h->sum_ns += (double)v;
    ++h->count;
    if (v < 0) v = 0;
    const int64_t i = v / h->bin_ns;
    if (i >= SRT_HIST_BINS) ++h->overflow;
    else ++h->bins[i];
}

int srt_hist_quantile(const srt_hist *h, double p, int64_t *out)
{
    if (!h || !out || !(p >= 0.0 && p <= 1.0) || h->bin_ns <= 0) return SRT_E_ARG;
    if (h->count == 0) { *out = 0; return SRT_OK; }
    if (p >= 1.0) { *out = h->max_ns; return SRT_OK; }
    /* smallest rank r (1-based) with r >= p * count */
    double want = p * (double)h->count;
    uint64_t rank = (uint64_t)want;
    if ((double)rank < want) ++rank;
    if (rank < 1) rank = 1;
    uint64_t cum = 0;
    for (int i = 0; i < SRT_HIST_BINS; ++i) {
        cum += h->bins[i];
        if (cum >= rank) {
            int64_t edge = (int64_t)(i + 1) * h->bin_ns;
            *out = edge < h->max_ns ? edge : h->max_ns;
            return SRT_OK;
        }
    }
    *out = h->max_ns;   /* in the overflow */
    return SRT_OK;
}

/* ---- the loop -------------------------------------------------------------------------- */

int64_t srt_rt_now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * NS_PER_S + (int64_t)ts.tv_nsec;
}

static void clear_stats(srt_rtloop *L)
{
    const int64_t bin = L->wake.bin_ns;
    srt_hist_init(&L->wake, bin);
    srt_hist_init(&L->start, bin);
    srt_hist_init(&L->cycle, bin);
    srt_hist_init(&L->work, bin);
    L->running = 0;
    L->start_ns = 0;
    L->next_index = 0;
    L->ticks = 0;
    L->overruns = 0;
    L->missed = 0;
    L->last_wake_ns = 0;
    L->last_start_ns = 0;
    L->last_deadline_ns = 0;
    L->sleep_errors = 0;
    L->early_late = 0;
}

int srt_rtloop_init(srt_rtloop *L, int64_t period_ns, int32_t policy, int64_t bin_ns)
{
    if (!L || period_ns <= 0 || bin_ns <= 0) return SRT_E_ARG;
    if (policy != SRT_OVERRUN_SKIP && policy != SRT_OVERRUN_CATCHUP) return SRT_E_ARG;
    memset(L, 0, sizeof *L);
    L->period_ns = period_ns;
    L->policy = policy;
    L->wake.bin_ns = bin_ns;
    clear_stats(L);
    return SRT_OK;
}

int srt_rtloop_set_buffers(srt_rtloop *L, int64_t *wake, int64_t *start, int64_t *cycle,
                           int64_t *work, uint64_t cap)
{
    if (!L) return SRT_E_ARG;
    if (L->running) return SRT_E_STATE;
    if (cap == 0) wake = start = cycle = work = NULL;
    L->buf_wake = wake;
    L->buf_start = start;
    L->buf_cycle = cycle;
    L->buf_work = work;
    L->cap = cap;
    return SRT_OK;
}

int srt_rtloop_start(srt_rtloop *L)
{
    if (!L || L->period_ns <= 0 || L->wake.bin_ns <= 0) return SRT_E_STATE;
    clear_stats(L);
    L->start_ns = srt_rt_now_ns() + L->period_ns;
    L->running = 1;
    return SRT_OK;
}

/* Start latency, cycle and work of the tick released by the previous wait. */
static void record_prev(srt_rtloop *L, int64_t prev_start_ns, int64_t entry_ns)
{
    const int64_t start = prev_start_ns > 0 ? prev_start_ns : L->last_wake_ns;
    const int64_t start_lat = start - L->last_deadline_ns;
    const int64_t work = entry_ns - start;
    int64_t cycle = 0;
    srt_hist_add(&L->start, start_lat);
    srt_hist_add(&L->work, work);
    if (L->last_start_ns != 0) {
        cycle = start - L->last_start_ns;
        srt_hist_add(&L->cycle, cycle);
    }
    L->last_start_ns = start;
    if (L->cap) {
        const uint64_t i = (L->ticks - 1) % L->cap;
        if (L->buf_start) L->buf_start[i] = start_lat;
        if (L->buf_cycle) L->buf_cycle[i] = cycle;
        if (L->buf_work) L->buf_work[i] = work;
    }
}

int srt_rtloop_set_wake_early(srt_rtloop *L, int64_t wake_early_ns)
{
    if (!L || wake_early_ns < 0 || wake_early_ns >= L->period_ns / 2) return SRT_E_ARG;
    L->wake_early_ns = wake_early_ns;
    return SRT_OK;
}

/* A hint to the CPU inside a spin (lets the sibling hyperthread run). */
static inline void spin_pause(void)
{
#if defined(__x86_64__) || defined(__i386__)
    __builtin_ia32_pause();
#elif defined(__aarch64__) || defined(__arm__)
    __asm__ __volatile__("yield");
#endif
}

int srt_rtloop_wait(srt_rtloop *L, int64_t prev_start_ns, srt_tick_timing *out)
{
    if (!L || !L->running) return SRT_E_STATE;
    const int64_t period = L->period_ns;
    const int64_t entry = srt_rt_now_ns();
    if (L->ticks > 0) record_prev(L, prev_start_ns, entry);

    uint64_t k = L->next_index;
    int64_t deadline = L->start_ns + (int64_t)k * period;
    int32_t overrun = 0;
    uint32_t missed = 0;
    if (entry > deadline) {
        overrun = 1;
        ++L->overruns;
        if (L->policy == SRT_OVERRUN_SKIP) {
            /* run the latest deadline that has passed now; drop the older ones */
            const uint64_t behind = (uint64_t)((entry - deadline) / period);
            missed = behind > UINT32_MAX ? UINT32_MAX : (uint32_t)behind;
            k += behind;
            deadline += (int64_t)behind * period;
            L->missed += behind;
        }
    }

    const int64_t until = deadline - L->wake_early_ns;
    struct timespec ts = { .tv_sec = until / NS_PER_S, .tv_nsec = until % NS_PER_S };
    int rc;
    do {
        rc = clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL);
    } while (rc == EINTR);
    int64_t wake = srt_rt_now_ns();
    if (rc != 0) {
        ++L->sleep_errors;
        errno = rc;
        return SRT_E_SYS;
    }
    if (L->wake_early_ns > 0) {
        if (wake > deadline) ++L->early_late;
        while (wake < deadline) {
            spin_pause();
            wake = srt_rt_now_ns();
        }
    }

    const int64_t lat = wake - deadline;
    srt_hist_add(&L->wake, lat);
    if (L->cap && L->buf_wake) L->buf_wake[L->ticks % L->cap] = lat;
    ++L->ticks;
    L->next_index = k + 1;
    L->last_wake_ns = wake;
    L->last_deadline_ns = deadline;
    if (out) {
        out->index = k;
        out->deadline_ns = deadline;
        out->wake_ns = wake;
        out->latency_ns = lat;
        out->missed = missed;
        out->overrun = overrun;
    }
    return SRT_OK;
}

int srt_rtloop_finish(srt_rtloop *L, int64_t last_start_ns)
{
    if (!L || !L->running) return SRT_E_STATE;
    if (L->ticks > 0) record_prev(L, last_start_ns, srt_rt_now_ns());
    L->running = 0;
    return SRT_OK;
}

int srt_rt_bare_loop(int64_t period_ns, uint64_t n, srt_rtloop *stats)
{
    if (!stats || period_ns <= 0 || n == 0) return SRT_E_ARG;
    if (stats->wake.bin_ns <= 0) return SRT_E_STATE;
    stats->period_ns = period_ns;
    int rc = srt_rtloop_start(stats);
    if (rc != SRT_OK) return rc;
    for (uint64_t i = 0; i < n; ++i) {
        rc = srt_rtloop_wait(stats, 0, NULL);
        if (rc != SRT_OK) { stats->running = 0; return rc; }
    }
    return srt_rtloop_finish(stats, 0);
}

/* ---- real-time set-up ------------------------------------------------------------------ */

int srt_rt_mlockall(int32_t flags)
{
    int f = 0;
    if (flags & SRT_MLOCK_CURRENT) f |= MCL_CURRENT;
    if (flags & SRT_MLOCK_FUTURE) f |= MCL_FUTURE;
    if (f == 0 || (flags & ~(SRT_MLOCK_CURRENT | SRT_MLOCK_FUTURE))) return SRT_E_ARG;
    return mlockall(f) == 0 ? SRT_OK : SRT_E_SYS;
}

int srt_rt_munlockall(void)
{
    return munlockall() == 0 ? SRT_OK : SRT_E_SYS;
}

int srt_rt_prefault_stack(uint64_t bytes)
{
    if (bytes > PREFAULT_MAX) return SRT_E_ARG;
    volatile unsigned char buf[PREFAULT_MAX];
    buf[0] = 0;
    for (uint64_t i = 0; i < bytes; i += 4096) buf[i] = 0;
    if (bytes) buf[bytes - 1] = 0;
    return SRT_OK + (int)(buf[0] & 0u);   /* a read, so the writes are not "unused" */
}

int srt_rt_set_fifo(int32_t priority)
{
    if (priority < 0 || priority > 99) return SRT_E_ARG;
    struct sched_param sp;
    memset(&sp, 0, sizeof sp);
    sp.sched_priority = priority;
    const int policy = priority > 0 ? SCHED_FIFO : SCHED_OTHER;
    const int rc = pthread_setschedparam(pthread_self(), policy, &sp);
    if (rc != 0) { errno = rc; return SRT_E_SYS; }
    return SRT_OK;
}

int srt_rt_set_affinity(int32_t cpu)
{
    if (cpu < 0 || cpu >= CPU_SETSIZE) return SRT_E_ARG;
    cpu_set_t set;
    CPU_ZERO(&set);
    CPU_SET(cpu, &set);
    const int rc = pthread_setaffinity_np(pthread_self(), sizeof set, &set);
    if (rc != 0) { errno = rc; return SRT_E_SYS; }
    return SRT_OK;
}

int srt_rt_get_sched(int32_t *policy, int32_t *priority)
{
    if (!policy || !priority) return SRT_E_ARG;
    int pol = 0;
    struct sched_param sp;
    const int rc = pthread_getschedparam(pthread_self(), &pol, &sp);
    if (rc != 0) { errno = rc; return SRT_E_SYS; }
    *policy = pol;
    *priority = sp.sched_priority;
    return SRT_OK;
}

_Static_assert(sizeof(pthread_t) <= sizeof(uint64_t), "a pthread_t fits a uint64_t");

int srt_rt_thread_start(void *(*fn)(void *), void *arg, int32_t priority, size_t stack_bytes,
                        int32_t *fifo_errno, uint64_t *thread)
{
    *fifo_errno = 0;
    pthread_attr_t attr;
    if (pthread_attr_init(&attr) != 0) return SRT_E_SYS;
    if (stack_bytes) pthread_attr_setstacksize(&attr, stack_bytes);
    pthread_t th;
    int err = EPERM;
    if (priority > 0) {
        struct sched_param sp = {.sched_priority = priority};
        pthread_attr_setinheritsched(&attr, PTHREAD_EXPLICIT_SCHED);
        pthread_attr_setschedpolicy(&attr, SCHED_FIFO);
        pthread_attr_setschedparam(&attr, &sp);
        err = pthread_create(&th, &attr, fn, arg);
        if (err != 0) *fifo_errno = err;      /* refused: run without, and say so */
    }
    if (priority == 0 || err != 0) {
        pthread_attr_setinheritsched(&attr, PTHREAD_INHERIT_SCHED);
        err = pthread_create(&th, &attr, fn, arg);
    }
    pthread_attr_destroy(&attr);
    if (err != 0) {
        errno = err;
        return SRT_E_SYS;
    }
    *thread = 0;
    memcpy(thread, &th, sizeof th);
    return SRT_OK;
}

int srt_rt_thread_join(const uint64_t *thread)
{
    pthread_t th;
    memcpy(&th, thread, sizeof th);
    const int err = pthread_join(th, NULL);
    if (err != 0) {
        errno = err;
        return SRT_E_SYS;
    }
    return SRT_OK;
}
