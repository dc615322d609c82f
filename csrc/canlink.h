/* servo-rt C core, private: the frame I/O and the per-axis decision step that canio.c (one
 * drive, one call per tick) and servo.c (the servo thread: N axes on M buses) share, so that
 * the guards, the scaling and the tick are written once. Not a cffi header. */
#ifndef SERVO_RT_CANLINK_H
#define SERVO_RT_CANLINK_H

#include "servo_rt.h"

/* One end of a bus: the fd and how frames are carried on it (SRT_CAN_TR_*). */
typedef struct srt_link {
    int32_t fd;
    int32_t transport;
    uint32_t dest_len;          /* UDPMC: bytes of the group's address in dest */
    const uint8_t *dest;        /* UDPMC: struct sockaddr_in / sockaddr_in6 */
} srt_link;

/* One received frame, whatever the transport. */
typedef struct srt_rx_frame {
    uint32_t id;                /* 11 or 29 bit */
    int32_t eff, rtr, err;      /* extended, remote, error frame */
    uint32_t len;               /* 0..8 */
    uint8_t data[8];
} srt_rx_frame;

/* A sockaddr for a UDP multicast group (family 4 or 6) in dest[28]; SRT_E_ARG if invalid. */
int srt_link_make_dest(int32_t family, const uint8_t *addr, uint32_t addr_len, uint32_t port,
                       uint8_t dest[28], uint32_t *dest_len);
/* One frame without waiting: 1 got one, 0 nothing pending, 2 a record that is not a classic
 * frame (dropped), -1 a receive error (errno set). */
int srt_link_rx(const srt_link *l, srt_rx_frame *f);
/* Send one frame without waiting: 0, or -1 with errno set. */
int srt_link_send(const srt_link *l, uint32_t cob, uint32_t len, const uint8_t *data);

#define SRT_LINK_BATCH 16   /* frames per batch call */
/* Every pending frame up to cap (<= SRT_LINK_BATCH) in ONE system call (recvmmsg): the
 * count (0: none pending), kind[k] as srt_link_rx's result per frame; -1 with errno on an
 * error. rt_ns (may be NULL): each frame's arrival, CLOCK_REALTIME ns, where the socket
 * has SO_TIMESTAMPNS on, else 0. */
int srt_link_rx_batch(const srt_link *l, srt_rx_frame *f, int32_t *kind, int64_t *rt_ns,
                      uint32_t cap);
/* n (<= SRT_LINK_BATCH) frames, in order, in one system call where the socket takes them
 * all (sendmmsg): the count sent, or -1 with errno if none. */
int srt_link_send_batch(const srt_link *l, const uint32_t *cob, const uint32_t *len,
                        const uint8_t (*data)[8], uint32_t n);

/* A SYNC went out on io's bus: one more TPDO1 owed. An answer beyond the SYNCs sent before
 * it (a drive that answered twice, a late answer after a later one) is not taken for the
 * answer to this one: counted here, not only at the next tick, because a tick computed ahead
 * runs while the answer to the last SYNC is still on its way. */
void srt_canio_sync_sent(srt_canio *io);
/* 1 if cob is one of io's RPDOs (our own frame, looped back by multicast). */
int srt_canio_is_rpdo(const srt_canio *io, uint32_t cob);
/* io's RPDO frames for this tick's result res (final: the shutdown controlword, zero
 * torque and offsets, the measured position as target): cob/len/data[k] for k < the count
 * returned (io->n_rpdo). The one place that writes the RPDO layout. */
uint32_t srt_canio_rpdos(const srt_canio *io, const srt_can_result *res, int final,
                         uint32_t *cob, uint32_t *len, uint8_t (*data)[8]);
/* Index of the TPDO of io with this COB-ID, or -1. */
int srt_canio_tpdo_index(const srt_canio *io, uint32_t cob);
/* 1 while the TPDO1 answering the last SYNC sent is owed (a TPDO1 has been seen before). */
int srt_canio_owed(const srt_canio *io);
/* Decode TPDO i of io from a received frame (a frame shorter than the mapping is counted as
 * dropped and ignored); sets bit i in *received. */
void srt_canio_take(srt_canio *io, uint32_t i, const srt_rx_frame *f, int64_t stamp,
                    uint32_t *received);

/* The decisions of one tick for one axis, after its TPDOs were read (bitmask `received`):
 * the measured position (a fresh one, or the last one kept while it is stale), the feedback
 * guard, and, when `run` and the drive is in Operation enabled, the engagement and the tick
 * (srt_axis_tick on a fresh measurement, srt_axis_tick_stale on a stale one: the PID holds),
 * the guards on its output and the torque per mille. Fills res (received, fresh, position,
 * missing, ticked, tick_rc, engaged_now, guard, controlword, torque_permille, stale). */
void srt_canio_step(srt_canio *io, srt_axis *ax, srt_tick_out *tick, double t, int32_t run,
                    int32_t engaged, uint32_t cw_idle, uint32_t received, srt_can_result *res);

#endif
