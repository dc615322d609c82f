/* servo-rt C core: the servo thread. One C pthread owns the whole cycle of N axes on M CAN
 * buses; Python plans, configures and watches it only through lock-free structures.
 * cffi cdef header: plain declarations only (see build_core.py).
 *
 * Per cycle (srt_servo_cycle; the thread calls it after each absolute-deadline wait):
 *   1. commands: every entry of the command ring is applied (enable, disable, stop, ...);
 *   2. receive: every bus is drained; TPDOs are decoded into their axis' srt_canio, our own
 *      frames looped back by udp_multicast are dropped, every other standard frame (SDO, EMCY,
 *      heartbeat, boot-up) goes to the frame ring; if an axis' TPDO1 is not in yet and its
 *      wait_ns > 0, the buses are polled for it until the cycle start + wait_ns;
 *   3. per axis the decisions of srt_canio_step (the one copy shared with srt_can_cycle):
 *      stale or fresh measurement, queue -> feed-forward -> PID, the guards;
 *   4. faults: an axis whose guard tripped, or on which a fault command or an overrun run
 *      landed, is latched in FAULT with its reason, and so is every axis of its fault group,
 *      in this same cycle: zero torque and the shutdown controlword go out now;
 *   5. per bus the RPDOs of its axes (controlword u16, target torque i16 per mille), then SYNC
 *      (only SYNC where the RPDOs went out with the tick computed ahead);
 *   6. telemetry samples (one per axis) and the status block (seqlock) are published.
 * Computed ahead (srt_servo_prepare; the thread calls it right after each cycle): steps 1-4
 * of the next tick run as soon as the TPDOs answering this SYNC are in, and the RPDOs of a
 * bus whose axes take synchronous RPDOs only (srt_canio_set_sync) go out then: the drive
 * applies the last one it got before the SYNC (CiA 301). At the next deadline only SYNC and
 * step 6 are left. The same measurement feeds the same
 * tick as in the order above; what changes is when: a command or a non-cyclic frame that
 * comes after the tick was computed counts in the tick after it. If the TPDOs are not all in
 * by the next deadline - ahead_ns, or a deadline was skipped, the cycle runs steps 1-6 itself.
 *
 * Ownership: the caller allocates the srt_servo (ffi.new), the srt_axis and srt_canio of each
 * axis, and keeps them alive until srt_servo_stop returned. The segment queue of each axis has
 * ONE producer, the caller's control thread; the servo thread is its consumer. The servo
 * thread itself resets a queue only while the producer is idle by protocol: at engagement
 * (after ENABLE), at a STOP (it plans the stop itself, see srt_servo_plan_stop) and at HOLD.
 * Commands are posted by one thread at a time (the caller serialises its producers).
 * Units: rad, rad/s, N*m, s, ns; axis side as each srt_canio is configured. */

#define SRT_SERVO_MAX_AXES   16
#define SRT_SERVO_MAX_BUSES  8
#define SRT_SERVO_CMD_CAP    256      /* power of two */
#define SRT_SERVO_TEL_CAP    32768    /* per-tick samples (all axes), power of two */
#define SRT_SERVO_FRAME_CAP  1024     /* non-cyclic frames, power of two */

/* What the servo thread does with an axis (srt_servo_axis_status.mode). */
#define SRT_AX_OFF        0   /* drive walked to Ready to switch on; no torque */
#define SRT_AX_RUN        1   /* drive walked to Operation enabled; the tick runs once it is */
#define SRT_AX_STOPPING   2   /* RUN on a stop the servo thread planned; -> RUN at rest */
#define SRT_AX_QUICKSTOP  3   /* quick stop controlword; -> OFF once the drive is disabled */
#define SRT_AX_FAULT      4   /* zero torque, shutdown controlword; fault latched */

/* Commands (srt_servo_cmd.kind). axis -1: every axis. */
#define SRT_CMD_ENABLE       1
#define SRT_CMD_DISABLE      2
#define SRT_CMD_STOP         3   /* smooth stop from the current reference (RUN -> STOPPING),
                                  * over at least arg s (the same for every joint: a robot's
                                  * joints stop together) */
#define SRT_CMD_QUICK_STOP   4
#define SRT_CMD_FAULT_RESET  5   /* FAULT -> OFF */
#define SRT_CMD_FAULT        6   /* latch a fault found outside the cycle; arg_i: SRT_FAULT_* */
#define SRT_CMD_FEEDFORWARD  7   /* arg_i: 0 off, 1 on */
#define SRT_CMD_HOLD         8   /* drop what is queued and hold the reference's position */
#define SRT_CMD_EXCITE       9   /* arm the axis' excitation request (srt_servo_post_excite) */

/* Fault reasons: 1..6 are the srt_canio guards (SRT_CAN_GUARD_*), then: */
#define SRT_FAULT_NONE       0
#define SRT_FAULT_EMCY       7
#define SRT_FAULT_HEARTBEAT  8
#define SRT_FAULT_OVERRUN    9
#define SRT_FAULT_GROUP      10  /* another axis of the fault group faulted */
#define SRT_FAULT_SYS        11  /* a receive error on the axis' bus */
#define SRT_FAULT_EXTERNAL   12  /* posted by the caller for another reason */

/* Warnings of the thread's real-time set-up (srt_servo_status.rt_warn bits). */
#define SRT_SV_WARN_FIFO     1   /* SCHED_FIFO refused: runs as SCHED_OTHER */
#define SRT_SV_WARN_AFFINITY 2
#define SRT_SV_WARN_MLOCK    4

/* Excitation (servo-rt tune, docs/tune.md): per axis, a table of torques added to the
 * loop's command tick by tick from a given deadline index, under a position window, a
 * velocity and a torque budget checked in the cycle itself. The first tick that breaks one
 * is the last: its command goes out as zero torque (the loop's and the excitation's), the
 * queue is reset to hold the measured position (the producer is idle by protocol: it pushed
 * the reference before it armed the excitation) and the state says which limit, at which
 * tick, the value seen. The limits are checked on every tick of the table (zeros: limits
 * only). A request is armed by srt_servo_post_excite; states srt_servo_axis.exc_state. */
#define SRT_EXC_IDLE      0
#define SRT_EXC_ARMED     1   /* waiting for its start tick */
#define SRT_EXC_ACTIVE    2
#define SRT_EXC_DONE      3   /* every tick of the table ran */
#define SRT_EXC_STOPPED   4   /* a limit stopped it (exc_limit, exc_index, exc_value) */
#define SRT_EXC_ABORTED   5   /* the axis stopped ticking (fault, stop, disable, guard) */
#define SRT_EXC_LATE      6   /* armed after its start tick: nothing ran */

#define SRT_EXC_LIMIT_NONE      0
#define SRT_EXC_LIMIT_WINDOW    1   /* |measured - center| > window (rad) */
#define SRT_EXC_LIMIT_VELOCITY  2   /* |velocity actual 0x606C| > v_max (rad/s) */
#define SRT_EXC_LIMIT_TORQUE    3   /* |loop + excitation| > tau_max (N*m) */

typedef struct srt_servo_excite {
    const double *table;    /* N*m, axis side, n entries; the caller's, unchanged while the
                             * excitation is ARMED or ACTIVE */
    uint64_t start_index;   /* deadline index of table[0] */
    uint32_t n;             /* ticks */
    int32_t set_pid;        /* 1: the PID gains become `pid` at start_index (state kept) */
    double center;          /* rad, axis side */
    double window;          /* rad (> 0) */
    double v_max;           /* rad/s (> 0; the drive's velocity actual, TPDO2) */
    double tau_max;         /* N*m (> 0) */
    srt_pid_params pid;
} srt_servo_excite;

typedef struct srt_servo_cmd {
    uint64_t gen;           /* caller's generation number; status.cmd_gen is the last applied */
    int32_t kind;           /* SRT_CMD_* */
    int32_t axis;           /* 0..n_axes-1, or -1 for all */
    int32_t arg_i;
    int32_t _pad;
    double arg;
} srt_servo_cmd;

typedef struct srt_servo_bus {
    int32_t fd;
    int32_t transport;      /* SRT_CAN_TR_* */
    uint32_t dest_len;
    uint8_t dest[28];
    uint32_t sync_overflow; /* 0: SYNC without counter, else 2..240 */
    uint32_t sync_index;    /* next counter - 1 */
    uint64_t frames_in;
    uint64_t frames_out;
    uint64_t own;           /* own frames looped back (UDPMC), dropped */
    uint64_t dropped;       /* records that are not classic frames */
    uint64_t send_errors;
    int32_t last_errno;
    int32_t sync_pending;   /* a SYNC went out that no received frame was weighed against yet */
    int64_t sync_rt_ns;     /* CLOCK_REALTIME just before it went out (SO_TIMESTAMPNS' clock) */
} srt_servo_bus;

typedef struct srt_servo_axis {
    srt_canio *io;          /* PDO layout, scaling, guards, feedback (its fd is not used) */
    srt_axis *ax;
    int32_t bus;
    int32_t group;          /* fault group */
    double stop_acc;        /* rad/s^2: the stop's acceleration budget */
    double stop_jerk;       /* rad/s^3 (inf: none) */
    double q_min, q_max;    /* rad: the stop's end position is clamped to these */
    /* servo thread */
    int32_t mode;           /* SRT_AX_* */
    int32_t engaged;        /* the tick ran last cycle (queue and PID reset at engagement) */
    int32_t fault;          /* SRT_FAULT_* latched */
    int32_t fault_axis;     /* the axis whose fault latched this one */
    uint64_t fault_tick;
    double fault_value;     /* what tripped, at that cycle: stale cycles (feedback), error
                             * rad (following), statusword (drive fault), overruns in a row */
    uint32_t cw_prev;
    int32_t pending_fault;  /* a fault command to latch in this cycle */
    uint64_t stale_ticks;
    uint64_t ticks;
    srt_tick_out out;
    srt_can_result res;
    double v_meas;          /* rad/s, axis side: the drive's velocity actual (0x606C) */
    double exc_tau;         /* N*m: excitation sent this tick */
    srt_servo_excite exc;   /* the armed excitation (servo thread) */
    int32_t exc_state;      /* SRT_EXC_* */
    int32_t exc_limit;      /* SRT_EXC_LIMIT_* that stopped it */
    uint64_t exc_first;     /* deadline index of its first tick */
    uint64_t exc_index;     /* deadline index of its last tick (the stop's) */
    double exc_value;       /* the value that broke the limit (signed; rad, rad/s, N*m) */
} srt_servo_axis;

typedef struct srt_servo_axis_status {
    srt_state ref;          /* reference (load) state of the last tick */
    double meas;            /* rad: last measurement */
    double error;           /* rad */
    double tau;             /* N*m sent (0 when not ticking) */
    double tau_ff;          /* N*m */
    double link_q;          /* rad, link side (NaN if not mapped) */
    double link_acc;        /* m/s^2 (NaN if not mapped) */
    double t_end;           /* s: end of what is queued (producer side) */
    uint32_t statusword;
    uint32_t controlword;
    int32_t mode;           /* SRT_AX_* */
    int32_t drive_state;    /* SRT_DS_* */
    int32_t fault;          /* SRT_FAULT_* */
    int32_t fault_axis;
    uint64_t fault_tick;
    double fault_value;     /* see srt_servo_axis.fault_value */
    int32_t engaged;
    int32_t tick_status;    /* SRT_OK, SRT_HOLD, SRT_STARVED, SRT_WAITING (or < 0) */
    uint32_t depth;         /* segments queued */
    int32_t missing;        /* stale ticks in a row */
    int32_t fresh;
    int32_t ff_enabled;
    int32_t guard;          /* guard of the last cycle (SRT_CAN_GUARD_*) */
    int32_t torque_permille;
    uint64_t stale_ticks;   /* ticks that ran on a stale measurement */
    uint64_t ticks;         /* ticks the axis ran (engaged) */
    uint64_t tpdos;
    uint64_t incomplete;    /* cycles without TPDO1 */
    double v_meas;          /* rad/s, drive's velocity actual */
    int32_t exc_state;      /* SRT_EXC_* (see srt_servo_axis) */
    int32_t exc_limit;
    uint64_t exc_first;
    uint64_t exc_index;
    double exc_value;
} srt_servo_axis_status;

typedef struct srt_servo_status {
    uint32_t seq;           /* seqlock: odd while written */
    int32_t running;        /* the thread is in its loop */
    uint64_t cycles;
    uint64_t index;         /* deadline index of the last cycle; t = index * period */
    double t;               /* s */
    uint64_t cmd_gen;       /* gen of the last command applied */
    uint64_t cmds;          /* commands applied */
    uint64_t overruns;
    uint64_t missed;        /* deadlines skipped */
    uint32_t overrun_streak;
    int32_t rt_warn;        /* SRT_SV_WARN_* */
    int32_t thread_errno;   /* why the thread ended early (0: it did not) */
    int32_t n_axes;
    int64_t latency_ns;     /* wake latency of the last cycle */
    int64_t sync_out_ns;    /* last SYNC sent, ns after the deadline */
    int64_t work_ns;        /* wake to status of the last cycle */
    uint64_t ahead_ticks;   /* cycles that sent a tick computed ahead (srt_servo_prepare) */
    uint64_t early_late;    /* cycles whose early wake-up came after the deadline (loop) */
    uint64_t tel_lost;      /* samples the reader did not take in time */
    uint64_t frames_lost;
    uint64_t frames_rx;     /* non-cyclic frames received */
    uint64_t send_errors;
    srt_servo_axis_status ax[16];
} srt_servo_status;

/* One axis at one tick (the telemetry ring). */
typedef struct srt_servo_sample {
    uint64_t index;         /* deadline index: t = index * period */
    double ref_q, ref_v, ref_a, ref_j, ref_s;
    double q_cmp;           /* rad, what the PID compared with */
    double meas;            /* rad, last measurement */
    double error;           /* rad */
    double tau;             /* N*m sent */
    double tau_ff;          /* N*m */
    double tau_p, tau_i, tau_d;   /* N*m */
    double link_q;          /* rad */
    double link_acc;        /* m/s^2 */
    int64_t latency_ns;     /* wake latency of this cycle */
    int64_t sync_ns;        /* SYNC of this cycle sent, ns after the deadline */
    int32_t axis;
    int32_t mode;
    int32_t tick_status;
    int32_t fresh;
    int32_t stale;
    int32_t guard;
    double v_meas;          /* rad/s, the drive's velocity actual (axis side) */
    double tau_exc;         /* N*m, excitation in tau */
    int32_t torque_permille;    /* sent in RPDO1 */
    int32_t exc_state;      /* SRT_EXC_* */
} srt_servo_sample;

/* A non-cyclic frame the servo thread received (the frame ring). */
typedef struct srt_servo_frame {
    int32_t bus;
    uint32_t can_id;
    uint32_t len;
    uint8_t data[8];
    int64_t stamp_ns;       /* CLOCK_MONOTONIC */
} srt_servo_frame;

typedef struct srt_servo {
    double period_s;
    int32_t n_axes;
    int32_t n_buses;
    int32_t rt_priority;    /* SCHED_FIFO priority (0: SCHED_OTHER) */
    int32_t cpu;            /* CPU to pin the thread to (-1: any) */
    int32_t mlock;          /* mlockall(current | future) at the thread's start */
    int32_t overrun_fault_after;   /* overruns in a row before FAULT (0: never) */
    int64_t wait_ns;        /* longest wait for a late TPDO1 from the cycle start (0: none) */
    srt_rtloop loop;
    srt_hist sync_hist;     /* SYNC out, ns after the deadline */
    srt_hist compute_hist;  /* the cycle's computation (commands, decisions of every axis,
                             * faults), ns: no system call inside */
    srt_servo_bus bus[8];
    srt_servo_axis axis[16];
    srt_servo_cmd cmd[256];
    uint32_t cmd_head;      /* consumer: servo thread */
    uint32_t cmd_tail;      /* producer: caller */
    srt_servo_sample tel[32768];
    uint32_t tel_head;      /* consumer: caller */
    uint32_t tel_tail;      /* producer: servo thread */
    srt_servo_frame frm[1024];
    uint32_t frm_head;
    uint32_t frm_tail;
    srt_servo_status status;
    srt_servo_excite exc_req[16];   /* producer: srt_servo_post_excite; consumer: EXCITE */
    int32_t exc_req_busy[16];       /* atomic: 1 from the post until the thread took it */
    uint64_t cycles;
    uint64_t cmd_gen;
    uint64_t cmds;
    uint64_t tel_lost;
    uint64_t frames_lost;
    uint64_t frames_rx;
    uint32_t overrun_streak;
    int32_t rt_warn;
    int32_t stop_flag;      /* atomic: ask the thread to end */
    int32_t running;        /* atomic: in its loop */
    int32_t ended;          /* atomic: the thread has returned */
    int32_t started;
    int32_t thread_errno;
    int64_t *buf_sync;      /* optional per-tick SYNC-out samples (ns after the deadline) */
    uint64_t buf_cap;
    uint64_t thread;        /* pthread_t */
    int64_t ahead_ns;       /* srt_servo_prepare waits for TPDOs until deadline - ahead_ns
                             * (0: no tick computed ahead); srt_servo_init: period / 2 */
    int32_t ahead_ready;    /* the tick of ahead_index is computed, its frames not sent */
    uint64_t ahead_index;
    uint64_t ahead_ticks;
    uint64_t tick_cycle;    /* the cycle the tick being computed belongs to (fault_tick) */
    uint32_t got[16];       /* TPDOs read for the next tick (bit i: TPDO i+1), per axis */
    uint32_t ahead_got[16]; /* the TPDOs the tick computed ahead was computed from */
    uint32_t rpdos_sent;    /* bit b: bus b's RPDOs of the tick computed ahead went out with it */
    int32_t bus_err[8];     /* a receive error on the bus since the last tick (errno) */
} srt_servo;

/* Zero *S; period_s > 0; policy SRT_OVERRUN_SKIP or _CATCHUP. */
int srt_servo_init(srt_servo *S, double period_s, int32_t policy);
/* A bus on an fd someone else opened (python-can's socket); its index, or < 0. */
int srt_servo_add_bus(srt_servo *S, int32_t fd, uint32_t sync_overflow, uint32_t sync_index);
/* The bus carries python-can's udp_multicast datagrams to group addr:port (family 4 or 6). */
int srt_servo_bus_set_udp(srt_servo *S, int32_t bus, int32_t family, const uint8_t *addr,
                          uint32_t addr_len, uint32_t port);
/* An axis: its configured srt_canio (PDO layout, scaling, guards) and its srt_axis, on bus
 * `bus`, in fault group `group`; its index, or < 0. */
int srt_servo_add_axis(srt_servo *S, srt_canio *io, srt_axis *ax, int32_t bus, int32_t group);
/* The stop's budget of axis i: acceleration (> 0), jerk (> 0 or inf), position window. */
int srt_servo_axis_set_stop(srt_servo *S, int32_t i, double acc, double jerk, double q_min,
                            double q_max);
/* Thread settings (before srt_servo_start): wait_ns as srt_canio's. */
int srt_servo_set_rt(srt_servo *S, int32_t priority, int32_t cpu, int32_t mlock,
                     int32_t overrun_fault_after, int64_t wait_ns);
/* Computing ahead (before srt_servo_start): ahead_ns 0 turns it off, else 0 < ahead_ns <
 * period (see srt_servo_prepare). */
int srt_servo_set_ahead(srt_servo *S, int64_t ahead_ns);
/* Optional per-tick SYNC-out samples (ring of cap entries at (cycle - 1) % cap). */
int srt_servo_set_buffers(srt_servo *S, int64_t *sync_out, uint64_t cap);

/* Start the thread (SCHED_FIFO where permitted, else SCHED_OTHER with a warning bit).
 * SRT_E_STATE if started before; SRT_E_SYS if pthread_create failed. */
int srt_servo_start(srt_servo *S);
/* Ask the thread to end, wait for it. Its last cycle sends zero torque and the shutdown
 * controlword to every axis, then SYNC. Idempotent. */
int srt_servo_stop(srt_servo *S);

/* Producer side of the command ring (one thread at a time): SRT_E_FULL when full. */
int srt_servo_post(srt_servo *S, const srt_servo_cmd *cmd);
/* Arm an excitation on axis i: checks *e (SRT_E_ARG: a table, finite positive limits, valid
 * gains), copies it to the axis' request slot and posts SRT_CMD_EXCITE with generation gen.
 * SRT_E_FULL while the previous request of the axis is not taken yet (or the ring is full).
 * Taken by the thread: ARMED (a request while ARMED or ACTIVE replaces it). n = 0 disarms. */
int srt_servo_post_excite(srt_servo *S, int32_t i, const srt_servo_excite *e, uint64_t gen);
/* Consistent copy of the status block (seqlock); the number of retries. */
int srt_servo_read_status(const srt_servo *S, srt_servo_status *out);
/* Consumer side of the telemetry and frame rings: up to cap entries, oldest first. */
uint32_t srt_servo_read_samples(srt_servo *S, srt_servo_sample *out, uint32_t cap);
uint32_t srt_servo_read_frames(srt_servo *S, srt_servo_frame *out, uint32_t cap);

/* One cycle at the deadline `timing` gives (what the thread runs after each wait; tests call
 * it directly, with no thread). Returns SRT_OK or SRT_E_ARG. */
int srt_servo_cycle(srt_servo *S, const srt_tick_timing *timing);
/* Compute the tick of deadline `index` (at deadline_ns) ahead: drain the buses, wait until
 * every axis that has answered before has its TPDOs of the last SYNC or deadline_ns -
 * ahead_ns has come, then steps 1-4. The srt_servo_cycle of that index then only sends and
 * publishes. Returns 1 if the tick is computed, 0 if not (a TPDO1 still owed, or ahead_ns
 * 0: the cycle computes it), SRT_E_ARG. */
int srt_servo_prepare(srt_servo *S, uint64_t index, int64_t deadline_ns);

/* The stop the servo thread plans: a septic from `from` (q, v, a, j at t0) to rest at
 * q_f = q + v*T/2 + a*T^2/10 (clamped to [q_min, q_max]) over
 * T = min(max(0.05, 4.4*|v|/acc, 4*|a|/jerk, t_min), 5) s. */
int srt_servo_plan_stop(const srt_state *from, double t0, double acc, double jerk,
                        double q_min, double q_max, double t_min, srt_segment *out);
