/* servo-rt C core: the simulated CiA 402 drive's cyclic path (SYNC -> TPDOs, RPDOs, the plant,
 * the CiA 402 device state, the watchdogs) on a socket someone else opened, served by a C
 * thread (or one service call at a time, for tests). SDO, NMT resets, heartbeat production
 * and the EMCY frames stay in Python (servo_rt.drive.ccycle).
 * cffi cdef header: plain declarations only (see build_core.py).
 *
 * The behaviour is that of servo_rt.drive.sim.SimulatedDrive, operation for operation (the
 * same double arithmetic in the same order), so that the CAN run equals the offline
 * simulator in encoder counts whichever path serves it:
 *   SYNC: catch up counter gaps (0x1019 >= 2: one plant period per lost SYNC, torque held);
 *     in Operational apply the pending synchronous RPDOs, count a missing RPDO in Operation
 *     Enabled (fault 0x8250 after 0x2011 of them); quick stop completes below 1e-3 rad/s
 *     (options 1..4); statusword; the synchronous TPDOs (state at k * dt) go out AT ONCE;
 *     then the mode of operation 0x6060 applied (0x6061 shows it from now on), the torque
 *     for [k dt, (k+1) dt) (CST, or the drive's loops in CSP / CSV / IP, dloop_cdef.h;
 *     quick stop brake; 0x6072 limit), a telemetry record, one plant step of 0x1006, k + 1, the actual values.
 *   RPDO (Operational): event-driven (type >= 254) applied at once, else kept for the next
 *     SYNC; shorter than its mapping: an EMCY 0x8210 event.
 *   NMT start / stop / pre-operational: applied at once (leaving Operational with torque on:
 *     fault 0x8100); reset node / communication: silent (BOOTUP) until Python has rebuilt
 *     the configuration (commands below). Every NMT frame is also handed to Python.
 *   SYNC loss: no SYNC for 0x2010 us with torque on in Operational: fault 0x8700, judged only
 *     when the socket has nothing pending (frames waiting in the queue are not lost SYNCs).
 * Everything else (SDO requests, heartbeats of others, ...) goes to the rx ring for Python.
 *
 * Threads: the service thread (srt_dc_start) is the only reader of the fd and the only
 * writer of the cyclic state. Python talks to it only through the rings below (single
 * producer, single consumer, C11 acquire/release on the indices) and srt_dc_snapshot (a
 * seqlock). It may send frames on the same fd (srt_dc_send). Nothing allocates; the system
 * calls are the I/O, ppoll, one write() to the notify fd, clock_gettime. */

#define SRT_DC_TR_RAW       0      /* struct can_frame records (CAN_RAW, or a socketpair) */
#define SRT_DC_TR_UDPMC     1      /* python-can udp_multicast datagrams (udpmc_cdef.h) */

#define SRT_DC_MAX_PDO      4
#define SRT_DC_RX_CAP       256    /* rx ring entries (literal 256 below) */
#define SRT_DC_EV_CAP       64     /* event ring entries (literal 64 below) */
#define SRT_DC_CMD_CAP      256    /* command ring entries (literal 256 below) */
#define SRT_DC_LOG_CAP      16384  /* telemetry ring entries (literal 16384 below) */

/* The objects the cyclic path owns (PDO-mappable ones; srt_dc_obj index). */
#define SRT_DC_O_NONE            0
#define SRT_DC_O_ERROR_REGISTER  1   /* 0x1001 u8 */
#define SRT_DC_O_ERROR_CODE      2   /* 0x603F u16 */
#define SRT_DC_O_CONTROLWORD     3   /* 0x6040 u16 */
#define SRT_DC_O_STATUSWORD      4   /* 0x6041 u16 */
#define SRT_DC_O_MODES           5   /* 0x6060 i8 */
#define SRT_DC_O_MODES_DISPLAY   6   /* 0x6061 i8 */
#define SRT_DC_O_POSITION        7   /* 0x6064 i32 counts */
#define SRT_DC_O_VELOCITY        8   /* 0x606C i32 counts/s */
#define SRT_DC_O_TARGET_TORQUE   9   /* 0x6071 i16 per mille */
#define SRT_DC_O_TORQUE_ACTUAL   10  /* 0x6077 i16 per mille */
#define SRT_DC_O_TARGET_POSITION 11  /* 0x607A i32 counts */
#define SRT_DC_O_TORQUE_OFFSET   12  /* 0x60B2 i16 per mille */
#define SRT_DC_O_LINK_Q          13  /* 0x2100:1 f32 rad */
#define SRT_DC_O_LINK_ACC        14  /* 0x2100:2 f32 m/s^2 */
#define SRT_DC_O_TARGET_VELOCITY 15  /* 0x60FF i32 counts/s */
#define SRT_DC_O_VELOCITY_OFFSET 16  /* 0x60B1 i32 counts/s */
#define SRT_DC_O_IP_DATA         17  /* 0x60C1:1 i32 counts */
#define SRT_DC_N_OBJ             18

/* Parameters (Python-owned objects the cycle reads; srt_dc_cmd.arg). */
#define SRT_DC_P_SYNC_COB        1   /* 0x1005 & 0x7FF */
#define SRT_DC_P_PERIOD_US       2   /* 0x1006 */
#define SRT_DC_P_SYNC_OVERFLOW   3   /* 0x1019 */
#define SRT_DC_P_SYNC_TIMEOUT_US 4   /* 0x2010 */
#define SRT_DC_P_RPDO_TIMEOUT    5   /* 0x2011 */
#define SRT_DC_P_KP              6   /* 0x2012:1 (f) */
#define SRT_DC_P_KD              7   /* 0x2012:2 (f) */
#define SRT_DC_P_QS_OPTION       8   /* 0x605A */
#define SRT_DC_P_MAX_TORQUE      9   /* 0x6072 per mille */
#define SRT_DC_P_RAD_PER_COUNT   10  /* (f) 2 pi / (0x608F:1 / 0x608F:2) */
#define SRT_DC_P_RATED_TORQUE    11  /* (f) 0x6076 / 1000, N*m */
#define SRT_DC_P_TN              12  /* 0x2012:3 (f) s: velocity loop integral time */
#define SRT_DC_P_IP_PERIOD       13  /* (f) s: 0x60C2 (0: one SYNC period) */
#define SRT_DC_P_MODES           14  /* 0x6502 bits of the modes 0x6060 may select */

/* CiA 402 states (servo_rt.cia402.statemachine.State, in its order). */
#define SRT_DC_S_NOT_READY       0
#define SRT_DC_S_SWITCH_ON_DISABLED 1
#define SRT_DC_S_READY           2
#define SRT_DC_S_SWITCHED_ON     3
#define SRT_DC_S_OPERATION_ENABLED 4
#define SRT_DC_S_QUICK_STOP      5
#define SRT_DC_S_FAULT_REACTION  6
#define SRT_DC_S_FAULT           7

/* NMT states: the CANopen codes (servo_rt.canopen.frames.NmtState). */
#define SRT_DC_NMT_BOOTUP        0
#define SRT_DC_NMT_STOPPED       4
#define SRT_DC_NMT_OPERATIONAL   5
#define SRT_DC_NMT_PRE_OP        127

/* Commands (Python -> cycle, applied in order before the next frame is handled). */
#define SRT_DC_C_PARAM           1   /* arg = SRT_DC_P_*, i / f */
#define SRT_DC_C_OBJ             2   /* arg = SRT_DC_O_*, i / f (an SDO write, a reset value) */
#define SRT_DC_C_PDO             3   /* pdo (rx: arg 0, tx: arg 1; index pdo.index) */
#define SRT_DC_C_CONTROLWORD     4   /* i: an SDO write of 0x6040 (the state machine runs) */
#define SRT_DC_C_RESET_DEVICE    5   /* power-on state: plant at rest, SWITCH_ON_DISABLED, k = 0 */
#define SRT_DC_C_NMT             6   /* i = SRT_DC_NMT_* (after a reset: PRE_OP) */
#define SRT_DC_C_LOG             7   /* i: telemetry records on (1) / off (0) */

/* Events (cycle -> Python, who sends the EMCY). */
#define SRT_DC_E_FAULT           1   /* fault reaction done: code, reg, detail */
#define SRT_DC_E_FAULT_RESET     2   /* FAULT -> SWITCH ON DISABLED: EMCY 0x0000 */
#define SRT_DC_E_PDO_LENGTH      3   /* an RPDO shorter than its mapping: EMCY 0x8210 */

/* Fault reasons (srt_dc_event.reason). */
#define SRT_DC_R_RPDO_TIMEOUT    1   /* detail: SYNCs without RPDO */
#define SRT_DC_R_SYNC_LOSS       2   /* detail: ns since the last SYNC */
#define SRT_DC_R_LEFT_OPERATIONAL 3

/* Plant kinds. */
#define SRT_DC_PLANT_C           1   /* srt_plant (plant_cdef.h) */
#define SRT_DC_PLANT_RIGID       2   /* servo_rt.drive.plant_port.RigidInertia */

typedef struct srt_dc_entry {
    uint8_t obj;            /* SRT_DC_O_* */
    uint8_t type;           /* SRT_CAN_T_* (canio_cdef.h) */
    uint8_t offset;         /* byte offset in the frame */
    uint8_t size;           /* bytes */
} srt_dc_entry;

typedef struct srt_dc_pdo {
    uint32_t index;         /* 0-based PDO number */
    uint32_t cob_id;        /* 11-bit */
    uint32_t valid;
    uint32_t trans_type;
    uint32_t n;             /* entries */
    uint32_t size;          /* bytes of the mapping */
    srt_dc_entry e[8];
    uint32_t pending;       /* RPDO: data received since the last SYNC; TPDO: data[] sent */
    uint8_t data[8];        /* RPDO: the data; TPDO (254/255): what it last sent */
    uint32_t event_us;      /* TPDO (254/255): event timer 0x1800:5 in us (0: off) */
    uint32_t _pad;
    uint64_t sent_k;        /* TPDO (254/255): the SYNC count when it last went out */
} srt_dc_pdo;

typedef struct srt_dc_rigid {
    double J, b, gear_ratio, r_acc, tau_max;
    double q, v, tau, acc;
} srt_dc_rigid;

typedef struct srt_dc_cmd {
    int32_t op;             /* SRT_DC_C_* */
    int32_t arg;
    int64_t i;
    double f;
    srt_dc_pdo pdo;
} srt_dc_cmd;

typedef struct srt_dc_rx {
    uint32_t can_id;
    uint32_t len;
    uint8_t data[8];
    int64_t stamp_ns;
} srt_dc_rx;

typedef struct srt_dc_event {
    int32_t kind;           /* SRT_DC_E_* */
    int32_t reason;         /* SRT_DC_R_* */
    uint32_t code;          /* EMCY error code */
    uint32_t reg;           /* error register to send */
    uint64_t k;             /* SYNC count at the event (the EMCY's manufacturer bytes) */
    int64_t detail;
} srt_dc_event;

/* One row of the step log (servo_rt.drive.sim.StepRecord). */
typedef struct srt_dc_step {
    uint64_t k;
    double t;               /* k * dt */
    int32_t nmt;
    int32_t state;
    int32_t mode;
    uint32_t controlword;
    uint32_t statusword;
    int32_t position_counts;
    double torque_cmd;
    double motor_q;
    double motor_v;
    double link_q;
    double link_tip_acc;
} srt_dc_step;

typedef struct srt_dc_stats {
    uint64_t syncs;
    uint64_t frames_dropped;
    uint64_t rpdo_received;
    uint64_t rpdo_length_errors;
    uint64_t rpdo_missed;
    uint64_t syncs_lost;
    uint64_t tpdo_sent;
    uint64_t sync_jumps;    /* counter gaps longer than the SYNC watchdog: resynchronised */
    uint64_t own;           /* our own frames looped back (UDPMC), dropped */
    uint64_t to_python;     /* frames handed to the rx ring */
    uint64_t rx_lost;       /* rx ring full */
    uint64_t ev_lost;
    uint64_t log_lost;      /* telemetry ring full */
    uint64_t send_errors;
    uint64_t recv_errors;
    uint64_t wakeups;       /* service iterations */
    int64_t last_sync_ns;   /* CLOCK_MONOTONIC of the last SYNC received */
    int64_t last_tpdo_ns;   /* ... and when its TPDOs had gone out */
} srt_dc_stats;

/* What Python reads of the cyclic state (srt_dc_snapshot). */
typedef struct srt_dc_status {
    int32_t nmt;
    int32_t state;
    uint32_t prev_cw;
    int32_t limited;
    uint64_t k;
    int64_t obj_i[18];
    double obj_f[18];
    double torque;
    double motor_q, motor_v, link_q, tip_acc, plant_tau;
    srt_dc_stats stats;
} srt_dc_status;

typedef struct srt_drivecycle {
    int32_t fd;
    int32_t transport;
    int32_t node_id;
    int32_t notify_fd;      /* written (1 byte) when the rx or event ring gets an entry; -1 */
    uint32_t dest_len;
    uint8_t dest[28];
    /* plant */
    int32_t plant_kind;
    int32_t hd_tip;         /* tip acceleration reported (HD arm) */
    srt_plant plant;
    srt_dc_rigid rigid;
    /* parameters */
    uint32_t sync_cob, period_us, sync_overflow, sync_timeout_us, rpdo_timeout;
    int32_t qs_option, max_torque;
    double kp, kd, rad_per_count, rated_torque;
    uint32_t n_rpdo, n_tpdo;
    srt_dc_pdo rpdo[4];
    srt_dc_pdo tpdo[4];
    /* cyclic state */
    int32_t nmt, state, limited, fresh_rpdo, log_on, _pad0;
    uint32_t prev_cw, missed;
    int32_t last_counter;   /* -1: none */
    int32_t _pad1;
    int64_t sync_ref_ns;    /* -1: none */
    uint64_t k;
    double torque;
    double m_q, m_v, m_tau, m_link_q, m_tip;   /* the measurements after the last step */
    int64_t obj_i[18];
    double obj_f[18];
    srt_dc_stats stats;
    /* seqlock of the published status */
    uint32_t seq;
    uint32_t _pad2;
    srt_dc_status pub;
    /* thread */
    uint64_t thread[1];     /* pthread_t */
    int32_t running;
    int32_t stop;
    int32_t rt_errno;       /* 0, or the errno of the refused SCHED_FIFO (a warning) */
    int32_t thread_rc;      /* the thread's last service result */
    int64_t max_wait_ns;    /* longest ppoll per service iteration */
    /* rings: head written by the producer, tail by the consumer */
    uint32_t rx_head, rx_tail;
    srt_dc_rx rx[256];
    uint32_t ev_head, ev_tail;
    srt_dc_event ev[64];
    uint32_t cmd_head, cmd_tail;
    srt_dc_cmd cmd[256];
    uint32_t log_head, log_tail;
    srt_dc_step log[16384];
    /* raw echo mode (benchmark baseline): answer each SYNC with this COB-ID at once */
    uint32_t echo_cob;      /* 0: off */
    int32_t in_group;       /* served by an srt_dc_group: srt_dc_start / srt_dc_service refused */
    /* the drive's own loops (dloop_cdef.h): CSP, CSV, IP */
    uint32_t modes_mask;    /* 0x6502 bits: the modes of operation 0x6060 may select */
    int32_t _pad3;
    double ip_period;       /* s, 0x60C2 (0: one SYNC period) */
    srt_dloop loop;
} srt_drivecycle;

/* Several nodes on one fd (a multi-axis drive, servo-rt plant with [[nodes]]): ONE thread reads
 * the fd and gives each frame to the nodes it is for (NMT and SYNC: all; 0x600 + node-ID and
 * the RPDO COB-IDs: that node; anything else is counted in frames_foreign and dropped). A SYNC
 * is answered with every node's TPDOs first, then every node steps its plant (the order
 * within each node is that of srt_dc_service). The nodes' rings, commands and snapshots are
 * their own, as with one node; Python sends on the shared fd through any node's srt_dc_send. */
#define SRT_DC_GROUP_MAX 16

typedef struct srt_dc_group {
    int32_t fd;
    uint32_t n;
    srt_drivecycle *node[16];
    uint64_t thread[1];     /* pthread_t */
    int32_t running;
    int32_t stop;
    int32_t rt_errno;       /* 0, or the errno of the refused SCHED_FIFO (a warning) */
    int32_t thread_rc;
    uint64_t wakeups;
    uint64_t syncs;         /* SYNCs answered by at least one node */
    uint64_t frames_foreign;
    uint64_t frames_dropped;
    uint64_t recv_errors;
    int64_t last_sync_ns;   /* CLOCK_MONOTONIC: the last SYNC received ... */
    int64_t last_tpdo_ns;   /* ... and when every node's TPDOs had gone out */
} srt_dc_group;

/* Zero *dc (large: allocate it from Python), take the fd and node-ID (1..127), no plant yet.
 * NMT BOOTUP: silent until commands configure it. */
int srt_dc_init(srt_drivecycle *dc, int32_t fd, int32_t node_id);
/* UDPMC: send to group addr (family 4 or 6, network order) : port. */
int srt_dc_set_udp(srt_drivecycle *dc, int32_t family, const uint8_t *addr, uint32_t addr_len,
                   uint32_t port);
/* The plant: a copy of an initialised srt_plant (its state is the one at reset; hd_tip = 1
 * reports the tip accelerometer, as the HD arm adapter does), or the rigid stand-in. */
int srt_dc_set_plant(srt_drivecycle *dc, const srt_plant *p, int32_t hd_tip);
int srt_dc_set_rigid(srt_drivecycle *dc, double J, double b, double gear_ratio, double r_acc,
                     double tau_max);
/* Push a command (SRT_E_FULL when the ring is full). Any thread, one producer at a time. */
int srt_dc_command(srt_drivecycle *dc, const srt_dc_cmd *c);
/* One service iteration (the thread's loop body): apply the commands, wait up to timeout_ns
 * for a frame (0: do not wait), handle every frame pending, the SYNC-loss watchdog, publish
 * the status. SRT_OK or SRT_E_SYS (errno kept). Only one thread may call it at a time. */
int srt_dc_service(srt_drivecycle *dc, int64_t timeout_ns);
/* Start the service thread (SCHED_FIFO at priority 1..99 if > 0: refused -> dc->rt_errno set
 * and the thread runs SCHED_OTHER), stop it (join). */
int srt_dc_start(srt_drivecycle *dc, int32_t priority);
int srt_dc_stop(srt_drivecycle *dc);
/* Send one frame on the fd (any thread): SRT_OK or SRT_E_SYS. */
int srt_dc_send(srt_drivecycle *dc, uint32_t cob, const uint8_t *data, uint32_t len);
/* Pop one entry of a ring: 1 got one, 0 empty. */
int srt_dc_pop_rx(srt_drivecycle *dc, srt_dc_rx *out);
int srt_dc_pop_event(srt_drivecycle *dc, srt_dc_event *out);
/* Pop up to cap telemetry records; returns how many. */
int srt_dc_pop_log(srt_drivecycle *dc, srt_dc_step *out, uint32_t cap);
/* A consistent copy of the published status (seqlock). */
int srt_dc_snapshot(srt_drivecycle *dc, srt_dc_status *out);

/* Benchmark helpers (same transports).
 * The master's side of the round trip: n cycles at period_ns on absolute deadlines: send SYNC
 * (no counter), wait until every COB-ID of expect[n_expect] arrived (up to timeout_ns), send
 * the 4-byte RPDO (controlword cws[min(i, n_cws - 1)], torque 0) on rpdo_cob; rtt_ns[i] = RPDO
 * sent - SYNC sent, or -1 if not everything arrived. Other frames are ignored. */
int srt_dc_master_roundtrip(srt_drivecycle *dc, uint32_t n, int64_t period_ns,
                            const uint32_t *expect, uint32_t n_expect, uint32_t rpdo_cob,
                            const uint16_t *cws, uint32_t n_cws, int64_t timeout_ns,
                            int64_t *rtt_ns);

/* Groups (srt_dc_group above). init: zero *g, the shared fd. add: a node initialised on the
 * same fd with the same transport and a node-ID not yet in the group, before the start
 * (SRT_E_ARG / SRT_E_STATE otherwise); at most SRT_DC_GROUP_MAX. service: one iteration of
 * the group's loop on the calling thread (tests). start / stop: the one service thread. */
int srt_dcg_init(srt_dc_group *g, int32_t fd);
int srt_dcg_add(srt_dc_group *g, srt_drivecycle *dc);
int srt_dcg_service(srt_dc_group *g, int64_t timeout_ns);
int srt_dcg_start(srt_dc_group *g, int32_t priority);
int srt_dcg_stop(srt_dc_group *g);
