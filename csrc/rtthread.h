/* servo-rt C core, private: the real-time threads that C creates (the servo thread, the
 * simulated drive's cycle). Not a cffi header. */
#ifndef SERVO_RT_RTTHREAD_H
#define SERVO_RT_RTTHREAD_H

#include <stddef.h>
#include <stdint.h>

/* Start fn(arg) in a pthread (stack_bytes 0: the default size) at SCHED_FIFO `priority`
 * (0: the creator's scheduling). If the SCHED_FIFO thread cannot be created (EPERM: no
 * CAP_SYS_NICE / RLIMIT_RTPRIO), it is started with the creator's scheduling and
 * *fifo_errno says why (else 0). The pthread_t goes to *thread. SRT_OK, or SRT_E_SYS with
 * errno set. */
int srt_rt_thread_start(void *(*fn)(void *), void *arg, int32_t priority, size_t stack_bytes,
                        int32_t *fifo_errno, uint64_t *thread);
/* Wait for a thread srt_rt_thread_start started: SRT_OK, or SRT_E_SYS with errno set. */
int srt_rt_thread_join(const uint64_t *thread);

#endif
