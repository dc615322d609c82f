/* servo-rt C core: shared types and result codes.
 * cffi cdef header: plain declarations only (see build_core.py). */

/* Result codes. Every function that can fail returns one of these; >= 0 is success. */
#define SRT_OK            0   /* success; for a tick: the reference lies on a queued segment */
#define SRT_HOLD          1   /* tick: queue empty, final state held at rest */
#define SRT_STARVED       2   /* tick: queue ran dry while the reference was still moving */
#define SRT_WAITING       3   /* tick: next segment starts in the future, previous state held */
#define SRT_E_ARG        -1   /* a NULL pointer, NaN/inf or out-of-range argument */
#define SRT_E_FULL       -2   /* segment queue is full */
#define SRT_E_ORDER      -3   /* segment does not start where the previous one ended */
#define SRT_E_DEGREE     -4   /* polynomial degree outside 0..SRT_MAX_DEGREE */
#define SRT_E_STATE      -5   /* object not initialised or in the wrong state */
#define SRT_E_SYS        -6   /* a system call failed (errno is kept) */

/* Kinematic state of one axis at one instant: position and its first four
 * time derivatives, in the axis' units (rad, rad/s, rad/s^2, rad/s^3, rad/s^4). */
typedef struct srt_state {
    double q;   /* position, rad */
    double v;   /* velocity, rad/s */
    double a;   /* acceleration, rad/s^2 */
    double j;   /* jerk, rad/s^3 */
    double s;   /* snap, rad/s^4 */
} srt_state;
