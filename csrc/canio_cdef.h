/* servo-rt C core: the cyclic CANopen exchange of one CST drive in ONE call per tick, on a
 * socket someone else opened (python-can's SocketcanBus: bus.socket.fileno()).
 * cffi cdef header: plain declarations only (see build_core.py).
 *
 * Per tick, srt_can_cycle():
 *   1. reads every frame pending on the socket (recv MSG_DONTWAIT; if the position TPDO1 is not
 *      in yet and wait_ns > 0, ppoll() for it until entry + wait_ns), decodes the TPDOs into
 *      io->fb, copies any other standard data frame (heartbeat, EMCY, SDO, ...) to io->other
 *      for the caller to dispatch after the tick;
 *   2. the measured position (rad, axis side) when TPDO1 came; else the tick is STALE: the
 *      last measurement is kept and marked stale, the PID holds its terms (srt_axis_tick_stale:
 *      no stale position is fed to it as if it were new), the feed-forward follows the
 *      reference; feedback_timeout stale ticks in a row trip GUARD_FEEDBACK;
 *   3. if `run` and the drive shows Operation Enabled: srt_axis_tick (at the first such tick
 *      of an engagement, `engaged` == 0, the queue is reset to hold the measured position and
 *      the PID is reset first);
 *   4. writes the RPDOs (the configured layout: srt_canio_add_rpdo; default RPDO1 = controlword
 *      u16 + target torque i16 per mille of the rated torque, motor side) and then SYNC (with
 *      its counter 1..overflow when overflow >= 2). What each RPDO entry carries depends on
 *      the mode (srt_canio_set_mode): CST the torque (PID + feed-forward); CSP/CSV/IP the
 *      reference (target position, target velocity, 0x60C1:1 in counts and counts/s, motor
 *      side) and the feed-forward as torque offset (per mille) and reference velocity as
 *      velocity offset -- the drive closes the loops (in CSV the position loop is ours:
 *      target velocity = reference velocity + csv_gain * following error).
 * Torque goes out as zero with io->cw_fault when a guard trips in this tick (feedback lost,
 * drive fault bit, tick error, following error, torque saturated too long, non-finite torque);
 * as zero with `cw_idle` when not ticking. The caller does the rest of the bookkeeping.
 *
 * Transports (srt_canio.transport): SRT_CAN_TR_RAW (default): the fd carries struct can_frame
 * records (16 bytes): a CAN_RAW socket, or an AF_UNIX SOCK_SEQPACKET socketpair in tests.
 * SRT_CAN_TR_UDPMC (srt_canio_set_udp): the fd is python-can's udp_multicast socket; each
 * datagram is one frame in python-can's msgpack format (udpmc_cdef.h), frames are sent to the
 * group with sendto(). Own frames that come back (RPDO1 and SYNC: multicast loops them back)
 * are dropped and counted in stats.own.
 * The fd is only used with recv/send/sendto/ppoll. Nothing allocates; the system calls are
 * the I/O itself. Units: rad, N*m, s, ns.
 *
 * The servo thread (servo_cdef.h) runs the same decisions (srt_canio_step, canlink.h) for
 * every axis of every bus; srt_can_cycle is the one-axis, one-call form (tests, tools). */

#define SRT_CAN_TR_RAW       0      /* struct can_frame records */
#define SRT_CAN_TR_UDPMC     1      /* python-can udp_multicast datagrams */

#define SRT_CAN_MAX_TPDO     4
#define SRT_CAN_MAX_RPDO     4
#define SRT_CAN_MAX_ENTRIES  8
#define SRT_CAN_OTHER_CAP    64     /* non-TPDO frames kept per cycle (literal 64 below) */

/* Data types of mapped objects. */
#define SRT_CAN_T_U8    1
#define SRT_CAN_T_I8    2
#define SRT_CAN_T_U16   3
#define SRT_CAN_T_I16   4
#define SRT_CAN_T_U32   5
#define SRT_CAN_T_I32   6
#define SRT_CAN_T_F32   7

/* Feedback fields a TPDO entry fills (servo_rt.canopen.master.MAPPABLE names). */
#define SRT_CAN_F_NONE        0    /* mapped but not kept */
#define SRT_CAN_F_STATUSWORD  1
#define SRT_CAN_F_POSITION    2    /* counts, motor side */
#define SRT_CAN_F_VELOCITY    3    /* counts/s, motor side */
#define SRT_CAN_F_TORQUE      4    /* per mille, motor side */
#define SRT_CAN_F_LINK_Q      5    /* rad, link side */
#define SRT_CAN_F_LINK_ACC    6    /* m/s^2 */
#define SRT_CAN_F_ERROR_CODE  7
#define SRT_CAN_F_MODE        8

/* What an RPDO entry carries (srt_canio_add_rpdo fields). */
#define SRT_CAN_R_ZERO            0    /* mapped, sent as 0 */
#define SRT_CAN_R_CONTROLWORD     1
#define SRT_CAN_R_TARGET_TORQUE   2    /* per mille, motor side: PID + feed-forward (CST) */
#define SRT_CAN_R_TARGET_POSITION 3    /* counts, motor side: the reference (CSP) */
#define SRT_CAN_R_TARGET_VELOCITY 4    /* counts/s, motor side: the reference velocity (CSV) */
#define SRT_CAN_R_TORQUE_OFFSET   5    /* per mille, motor side: the feed-forward (CSP/CSV/IP) */
#define SRT_CAN_R_VELOCITY_OFFSET 6    /* counts/s, motor side: the reference velocity (CSP) */
#define SRT_CAN_R_IP_POSITION     7    /* counts, motor side: the reference (IP, 0x60C1:1) */
#define SRT_CAN_R_MODE            8    /* the mode of operation (0x6060) */

/* Why zero torque with cw_fault went out this tick (srt_can_result.guard). */
#define SRT_CAN_GUARD_NONE         0
#define SRT_CAN_GUARD_FEEDBACK     1   /* no TPDO1 for feedback_timeout ticks */
#define SRT_CAN_GUARD_DRIVE_FAULT  2   /* statusword fault bit while running */
#define SRT_CAN_GUARD_TICK         3   /* srt_axis_tick returned < 0 */
#define SRT_CAN_GUARD_FOLLOWING    4   /* |error| > ferr_limit */
#define SRT_CAN_GUARD_SATURATED    5   /* saturated sat_ticks ticks in a row */
#define SRT_CAN_GUARD_NAN          6   /* the torque is not finite */

typedef struct srt_can_entry {
    uint8_t type;           /* SRT_CAN_T_* */
    uint8_t field;          /* SRT_CAN_F_* (TPDO) or SRT_CAN_R_* (RPDO) */
    uint8_t offset;         /* byte offset in the frame */
    uint8_t size;           /* bytes */
} srt_can_entry;

typedef struct srt_can_pdo {
    uint32_t cob_id;        /* 11-bit */
    uint32_t size;          /* bytes the mapping needs (a shorter TPDO is dropped) */
    uint32_t n;             /* entries */
    srt_can_entry e[8];
} srt_can_pdo;

/* Latest TPDO values (CiA 402 units), updated in place. */
typedef struct srt_can_feedback {
    int32_t position;       /* counts, motor side */
    int32_t velocity;       /* counts/s, motor side */
    uint32_t statusword;
    int32_t torque;         /* per mille */
    uint32_t error_code;
    int32_t mode;
    double link_q;          /* rad, link side (NaN until received) */
    double link_acc;        /* m/s^2 (NaN until received) */
    int64_t stamp_ns;       /* CLOCK_MONOTONIC receive time of the last TPDO */
} srt_can_feedback;

/* A received frame that is not a TPDO, for the caller to dispatch. */
typedef struct srt_can_rx {
    uint32_t can_id;        /* 11-bit COB-ID */
    uint32_t len;           /* 0..8 */
    uint8_t data[8];
    int64_t stamp_ns;       /* CLOCK_MONOTONIC */
} srt_can_rx;

typedef struct srt_can_stats {
    uint64_t cycles;
    uint64_t complete;      /* cycles in which TPDO1 arrived */
    uint64_t incomplete;
    uint64_t tpdos;         /* TPDO frames decoded */
    uint64_t other_frames;  /* frames that were not TPDOs (error/RTR/extended ones included) */
    uint64_t dropped;       /* TPDO shorter than its mapping, FD or odd-sized records */
    uint64_t other_lost;    /* non-TPDO frames beyond SRT_CAN_OTHER_CAP in one cycle */
    uint64_t polls;         /* ppoll waits for a late TPDO1 */
    uint64_t own;           /* own RPDO1/SYNC frames looped back to us (UDPMC), dropped */
    uint64_t stale;         /* ticks run on a stale measurement (the PID held) */
    uint64_t resyncs;       /* answers given up as lost (see srt_canio.answers) */
} srt_can_stats;

typedef struct srt_canio {
    int32_t fd;
    int32_t node_id;
    int32_t transport;          /* SRT_CAN_TR_* */
    uint32_t dest_len;          /* UDPMC: bytes of the group's socket address in dest */
    uint8_t dest[28];           /* UDPMC: struct sockaddr_in / sockaddr_in6 of the group */
    uint32_t n_tpdo;
    srt_can_pdo tpdo[4];
    uint32_t n_rpdo;
    srt_can_pdo rpdo[4];        /* default: RPDO1 = controlword u16 @0, target torque i16 @2 */
    int32_t mode;               /* SRT_MODE_*, cia402_cdef.h (default CST) */
    double csv_gain;            /* 1/s, CSV: target velocity = reference velocity + csv_gain *
                                 * following error (the position loop around the drive's) */
    /* RPDO1's COB-ID and SYNC */
    uint32_t rpdo_cob;
    uint32_t sync_overflow;     /* 0: SYNC without counter, else 2..240 */
    uint32_t sync_index;        /* next counter - 1 (0..overflow-1) */
    uint16_t cw_fault;          /* controlword sent when a guard trips (shutdown, 0x0006) */
    uint16_t cw_run;            /* controlword sent while ticking (enable operation 0x000F;
                                 * IP: 0x001F, bit 4 enables the interpolation) */
    /* scaling: position = counts * rad_per_count [/ gear_ratio if link_side];
     * per mille = [tau / gear_ratio if link_side] * 1000 / rated_torque, to nearest (ties to
     * even), saturated to int16 */
    double rad_per_count;       /* motor side, 2*pi / counts_per_rev */
    double gear_ratio;          /* motor revs per link rev */
    int32_t link_side;          /* 0: the axis is the motor, 1: the link */
    double rated_torque;        /* N*m, motor side (0x6076 / 1000) */
    /* loop */
    double period;              /* s, for the carry-forward */
    int64_t wait_ns;            /* longest wait for a late TPDO1 from entry (0: no wait) */
    int32_t feedback_timeout;   /* ticks without TPDO1 before GUARD_FEEDBACK (0: never) */
    int32_t sat_ticks;          /* saturated ticks in a row before GUARD_SATURATED (0: never) */
    double ferr_limit;          /* rad, |following error| before GUARD_FOLLOWING (inf: never) */
    /* carried between cycles */
    double meas;                /* rad, axis side: last measured or carried-forward position */
    int32_t feedback_seen;      /* a TPDO1 has arrived */
    int32_t missing;            /* ticks in a row without TPDO1 (once seen) */
    int32_t saturated;          /* ticks in a row saturated */
    int32_t configured;
    /* freshness: TPDO1 is sent by the drive once per SYNC (transmission type 1), so the
     * measurement is fresh when every SYNC sent so far has had its TPDO1 (answers == syncs):
     * an answer to an older SYNC that comes late (after a stall, in a catch-up burst) is
     * not taken for the answer to the last one. When answers keep arriving but one stays
     * missing for 2 cycles, it was lost: it is given up (answers = syncs, stats.resyncs). */
    uint64_t syncs;             /* SYNCs sent on the axis' bus (by whoever sends them) */
    uint64_t answers;           /* TPDO1 frames received */
    int32_t lag_runs;           /* cycles in a row with answers but one still owed */
    int32_t rpdo_sync;          /* every RPDO is synchronous (0..240): the drive takes what
                                 * came last before a SYNC, so it may be sent ahead of it */
    uint32_t tpdo_sync_mask;    /* TPDOs the drive sends after every SYNC (bit i: TPDO i+1) */
    int32_t _pad2;
    srt_can_feedback fb;
    srt_can_stats stats;
    uint32_t n_other;           /* frames in `other` from the last cycle */
    srt_can_rx other[64];
} srt_canio;

/* What one cycle did. */
typedef struct srt_can_result {
    uint32_t received;          /* bitmask of the TPDOs read this cycle (bit i: TPDO i+1) */
    int32_t fresh;              /* TPDO1 (the position) arrived */
    double position;            /* rad, axis side (the last measurement; stale if !fresh) */
    int32_t missing;            /* ticks in a row without TPDO1 */
    int32_t ticked;             /* srt_axis_tick ran */
    int32_t tick_rc;            /* its result */
    int32_t engaged_now;        /* queue and PID were reset before this tick (engagement) */
    int32_t guard;              /* SRT_CAN_GUARD_* */
    uint32_t controlword;       /* sent in RPDO1 */
    int32_t torque_permille;    /* target torque sent (CST; 0 in the other modes) */
    uint32_t sync_counter;      /* sent in SYNC (0: none) */
    int32_t sent;               /* frames sent (2 when all went out) */
    int32_t sys_errno;          /* errno of a failed recv/send/ppoll (rc SRT_E_SYS), else 0 */
    int32_t sys_where;          /* 1 recv, 2 ppoll, 3 send an RPDO, 4 send SYNC */
    int32_t stale;              /* the tick ran on a stale measurement: the PID held */
    int32_t _pad;
    double t;                   /* control time of the tick (s) */
    int64_t start_ns;           /* CLOCK_MONOTONIC when the exchange began */
    int64_t done_ns;            /* ... and when the SYNC had gone out (0 if it did not) */
    int32_t target_counts;      /* CSP/IP: target position sent (counts, motor side) */
    int32_t velocity_counts;    /* CSP/CSV: reference velocity sent (counts/s, motor side) */
    int32_t offset_permille;    /* CSP/CSV/IP: torque offset sent (the feed-forward) */
    int32_t _pad3;
} srt_can_result;

/* Zero *io and take the socket and node-ID (1..127). */
int srt_canio_init(srt_canio *io, int32_t fd, int32_t node_id);
/* Append a TPDO: n entries of types[i] (SRT_CAN_T_*) filling fields[i] (SRT_CAN_F_*), packed
 * in order (<= 8 bytes). Its bit in srt_can_result.received is its position (0 first). */
int srt_canio_add_tpdo(srt_canio *io, uint32_t cob_id, uint32_t n, const uint8_t *types,
                       const uint8_t *fields);
/* Append an RPDO: n entries of types[i] (SRT_CAN_T_*) carrying fields[i] (SRT_CAN_R_*),
 * packed in order (<= 8 bytes). Before srt_canio_configure; none: the CST RPDO1. */
int srt_canio_add_rpdo(srt_canio *io, uint32_t cob_id, uint32_t n, const uint8_t *types,
                       const uint8_t *fields);
/* The PDOs' transmission: the TPDOs sent after every SYNC (bit i: TPDO i+1; TPDO1 always);
 * rpdo_sync 1 if every RPDO is synchronous (transmission type 0..240). Default: TPDO1, 0. */
int srt_canio_set_sync(srt_canio *io, uint32_t tpdo_mask, int32_t rpdo_sync);
/* The mode of operation (SRT_MODE_*, cia402_cdef.h) the RPDO values follow, and in CSV the
 * position loop's gain (1/s, >= 0; unused in the other modes). Before configure. */
int srt_canio_set_mode(srt_canio *io, int32_t mode, double csv_gain);
/* Switch the fd to python-can's udp_multicast datagrams sent to group `addr` (family 4:
 * 4 bytes, family 6: 16 bytes, network order) and `port` (1..65535). */
int srt_canio_set_udp(srt_canio *io, int32_t family, const uint8_t *addr, uint32_t addr_len,
                      uint32_t port);
/* The rest of the configuration (see the struct); sync_index is the next counter - 1, to
 * continue a counter someone else started. rpdo_cob: RPDO1's COB-ID (that of the first
 * srt_canio_add_rpdo, or of the default CST RPDO1). Sets configured = 1. */
int srt_canio_configure(srt_canio *io, uint32_t rpdo_cob, uint32_t sync_overflow,
                        uint32_t sync_index, double rad_per_count, double gear_ratio,
                        int32_t link_side, double rated_torque, double period, int64_t wait_ns,
                        int32_t feedback_timeout, int32_t sat_ticks, double ferr_limit);
/* Per mille (int16, ties to even, saturated) of an axis-side torque; SRT_E_ARG if not finite. */
int srt_canio_permille(const srt_canio *io, double tau_axis, int32_t *permille);
/* One tick (see above). ax and tick may be NULL when run == 0. Returns SRT_OK, SRT_E_ARG,
 * SRT_E_STATE (not configured) or SRT_E_SYS (a recv/ppoll error: nothing sent; a send error:
 * the frames after it not sent; errno in res->sys_errno). */
int srt_can_cycle(srt_canio *io, srt_axis *ax, srt_tick_out *tick, double t, int32_t run,
                  int32_t engaged, uint32_t cw_idle, srt_can_result *res);
