/* The cyclic CANopen exchange of one CiA 402 drive in one call per tick (see canio_cdef.h). */
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <poll.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>

#include <linux/can.h>

#include "canlink.h"

#define NS_PER_S 1000000000LL

#define UDP_RX_BUF 512        /* a python-can FD datagram is < 300 bytes */
#define SYNC_COB 0x080u

_Static_assert(sizeof(struct can_frame) == 16, "struct can_frame is 16 bytes (CAN_MTU)");
_Static_assert(sizeof(struct sockaddr_in6) <= 28, "srt_canio.dest holds a sockaddr_in6");

static uint32_t rd_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint32_t type_size(uint8_t type)
{
    switch (type) {
    case SRT_CAN_T_U8: case SRT_CAN_T_I8: return 1;
    case SRT_CAN_T_U16: case SRT_CAN_T_I16: return 2;
    case SRT_CAN_T_U32: case SRT_CAN_T_I32: case SRT_CAN_T_F32: return 4;
    default: return 0;
    }
}

int srt_canio_init(srt_canio *io, int32_t fd, int32_t node_id)
{
    if (!io || fd < 0 || node_id < 1 || node_id > 127) return SRT_E_ARG;
    memset(io, 0, sizeof *io);
    io->fd = fd;
    io->node_id = node_id;
    io->cw_fault = SRT_CWV_SHUTDOWN;
    io->cw_run = SRT_CWV_ENABLE_OPERATION;
    io->fb.link_q = NAN;
    io->fb.link_acc = NAN;
    io->ferr_limit = INFINITY;
    io->mode = SRT_MODE_CST;
    io->tpdo_sync_mask = 1u;
    return SRT_OK;
}

int srt_canio_set_sync(srt_canio *io, uint32_t tpdo_mask, int32_t rpdo_sync)
{
    if (!io) return SRT_E_ARG;
    io->tpdo_sync_mask = tpdo_mask | 1u;
    io->rpdo_sync = rpdo_sync ? 1 : 0;
    return SRT_OK;
}

int srt_link_make_dest(int32_t family, const uint8_t *addr, uint32_t addr_len, uint32_t port,
                       uint8_t dest[28], uint32_t *dest_len)
{
    if (!addr || !dest || !dest_len || port == 0 || port > 65535) return SRT_E_ARG;
    memset(dest, 0, 28);
    if (family == 4 && addr_len == 4) {
        struct sockaddr_in a;
        memset(&a, 0, sizeof a);
        a.sin_family = AF_INET;
        a.sin_port = htons((uint16_t)port);
        memcpy(&a.sin_addr, addr, 4);
        memcpy(dest, &a, sizeof a);
        *dest_len = (uint32_t)sizeof a;
    } else if (family == 6 && addr_len == 16) {
        struct sockaddr_in6 a;
        memset(&a, 0, sizeof a);
        a.sin6_family = AF_INET6;
        a.sin6_port = htons((uint16_t)port);
        memcpy(&a.sin6_addr, addr, 16);
        memcpy(dest, &a, sizeof a);
        *dest_len = (uint32_t)sizeof a;
    } else {
        return SRT_E_ARG;
    }
    return SRT_OK;
}

int srt_canio_set_udp(srt_canio *io, int32_t family, const uint8_t *addr, uint32_t addr_len,
                      uint32_t port)
{
    if (!io) return SRT_E_ARG;
    const int rc = srt_link_make_dest(family, addr, addr_len, port, io->dest, &io->dest_len);
    if (rc != SRT_OK) return rc;
    io->transport = SRT_CAN_TR_UDPMC;
    return SRT_OK;
}

/* Lay out n entries packed in order into *p (<= 8 bytes); TPDO fields SRT_CAN_F_*, RPDO
 * fields SRT_CAN_R_* (no REAL32 there: the values sent are integers). */
static int lay_out(srt_can_pdo *p, uint32_t cob_id, uint32_t n, const uint8_t *types,
                   const uint8_t *fields, int rpdo)
{
    if (!types || !fields || n == 0 || n > SRT_CAN_MAX_ENTRIES || cob_id > 0x7FF) return SRT_E_ARG;
    uint32_t off = 0;
    for (uint32_t i = 0; i < n; ++i) {
        const uint32_t sz = type_size(types[i]);
        if (sz == 0 || off + sz > 8) return SRT_E_ARG;
        if (rpdo) {
            if (fields[i] > SRT_CAN_R_MODE || types[i] == SRT_CAN_T_F32) return SRT_E_ARG;
        } else if (fields[i] > SRT_CAN_F_MODE) {
            return SRT_E_ARG;
        } else if (fields[i] == SRT_CAN_F_LINK_Q || fields[i] == SRT_CAN_F_LINK_ACC) {
            if (types[i] != SRT_CAN_T_F32) return SRT_E_ARG;
        } else if (fields[i] != SRT_CAN_F_NONE && types[i] == SRT_CAN_T_F32) {
            return SRT_E_ARG;
        }
        p->e[i] = (srt_can_entry){types[i], fields[i], (uint8_t)off, (uint8_t)sz};
        off += sz;
    }
    p->cob_id = cob_id;
    p->n = n;
    p->size = off;
    return SRT_OK;
}

int srt_canio_add_tpdo(srt_canio *io, uint32_t cob_id, uint32_t n, const uint8_t *types,
                       const uint8_t *fields)
{
    if (!io || io->n_tpdo >= SRT_CAN_MAX_TPDO) return SRT_E_ARG;
    for (uint32_t i = 0; i < io->n_tpdo; ++i)
        if (io->tpdo[i].cob_id == cob_id) return SRT_E_ARG;
    const int rc = lay_out(&io->tpdo[io->n_tpdo], cob_id, n, types, fields, 0);
    if (rc == SRT_OK) ++io->n_tpdo;
    return rc;
}

int srt_canio_add_rpdo(srt_canio *io, uint32_t cob_id, uint32_t n, const uint8_t *types,
                       const uint8_t *fields)
{
    if (!io || io->configured || io->n_rpdo >= SRT_CAN_MAX_RPDO) return SRT_E_ARG;
    for (uint32_t i = 0; i < io->n_rpdo; ++i)
        if (io->rpdo[i].cob_id == cob_id) return SRT_E_ARG;
    const int rc = lay_out(&io->rpdo[io->n_rpdo], cob_id, n, types, fields, 1);
    if (rc == SRT_OK) ++io->n_rpdo;
    return rc;
}

int srt_canio_set_mode(srt_canio *io, int32_t mode, double csv_gain)
{
    if (!io || io->configured || !(isfinite(csv_gain) && csv_gain >= 0.0)) return SRT_E_ARG;
    if (mode != SRT_MODE_IP && mode != SRT_MODE_CSP && mode != SRT_MODE_CSV &&
        mode != SRT_MODE_CST)
        return SRT_E_ARG;
    io->mode = mode;
    io->csv_gain = csv_gain;
    /* IP: controlword bit 4 (enable ip mode) while ticking: the drive interpolates then */
    io->cw_run = (uint16_t)(SRT_CWV_ENABLE_OPERATION | (mode == SRT_MODE_IP ? SRT_CW_IP_ENABLE : 0));
    return SRT_OK;
}

int srt_canio_is_rpdo(const srt_canio *io, uint32_t cob)
{
    for (uint32_t i = 0; i < io->n_rpdo; ++i)
        if (io->rpdo[i].cob_id == cob) return 1;
    return 0;
}

/* The value an RPDO entry carries this tick (see SRT_CAN_R_*). */
static int64_t rpdo_value(const srt_canio *io, const srt_can_result *res, uint8_t field,
                          int final)
{
    switch (field) {
    case SRT_CAN_R_CONTROLWORD: return final ? SRT_CWV_SHUTDOWN : res->controlword;
    case SRT_CAN_R_TARGET_TORQUE: return final ? 0 : res->torque_permille;
    case SRT_CAN_R_TARGET_POSITION:
    case SRT_CAN_R_IP_POSITION: return final ? io->fb.position : res->target_counts;
    case SRT_CAN_R_TARGET_VELOCITY:
    case SRT_CAN_R_VELOCITY_OFFSET: return final ? 0 : res->velocity_counts;
    case SRT_CAN_R_TORQUE_OFFSET: return final ? 0 : res->offset_permille;
    case SRT_CAN_R_MODE: return io->mode;
    default: return 0;
    }
}

uint32_t srt_canio_rpdos(const srt_canio *io, const srt_can_result *res, int final,
                         uint32_t *cob, uint32_t *len, uint8_t (*data)[8])
{
    for (uint32_t k = 0; k < io->n_rpdo; ++k) {
        const srt_can_pdo *p = &io->rpdo[k];
        memset(data[k], 0, 8);
        for (uint32_t i = 0; i < p->n; ++i) {
            const srt_can_entry *e = &p->e[i];
            const uint64_t v = (uint64_t)rpdo_value(io, res, e->field, final);
            for (uint32_t b = 0; b < e->size; ++b)       /* little endian, two's complement */
                data[k][e->offset + b] = (uint8_t)(v >> (8 * b));
        }
        cob[k] = p->cob_id;
        len[k] = p->size;
    }
    return io->n_rpdo;
}

int srt_canio_configure(srt_canio *io, uint32_t rpdo_cob, uint32_t sync_overflow,
                        uint32_t sync_index, double rad_per_count, double gear_ratio,
                        int32_t link_side, double rated_torque, double period, int64_t wait_ns,
                        int32_t feedback_timeout, int32_t sat_ticks, double ferr_limit)
{
    if (!io || rpdo_cob > 0x7FF) return SRT_E_ARG;
    if (io->n_rpdo == 0) {          /* the CST RPDO1: controlword, target torque */
        const uint8_t types[2] = {SRT_CAN_T_U16, SRT_CAN_T_I16};
        const uint8_t fields[2] = {SRT_CAN_R_CONTROLWORD, SRT_CAN_R_TARGET_TORQUE};
        const int rc = lay_out(&io->rpdo[0], rpdo_cob, 2, types, fields, 1);
        if (rc != SRT_OK) return rc;
        io->n_rpdo = 1;
    } else if (io->rpdo[0].cob_id != rpdo_cob) {
        return SRT_E_ARG;
    }
    if (sync_overflow == 1 || sync_overflow > 240) return SRT_E_ARG;
    if (sync_overflow >= 2 ? sync_index >= sync_overflow : sync_index != 0) return SRT_E_ARG;
    if (!(isfinite(rad_per_count) && rad_per_count > 0.0)) return SRT_E_ARG;
    if (!(isfinite(gear_ratio) && gear_ratio > 0.0)) return SRT_E_ARG;
    if (!(isfinite(rated_torque) && rated_torque > 0.0)) return SRT_E_ARG;
    if (!(isfinite(period) && period > 0.0)) return SRT_E_ARG;
    if (wait_ns < 0 || feedback_timeout < 0 || sat_ticks < 0) return SRT_E_ARG;
    if (isnan(ferr_limit) || ferr_limit <= 0.0) return SRT_E_ARG;
    if (link_side != 0 && link_side != 1) return SRT_E_ARG;
    io->rpdo_cob = rpdo_cob;
    io->sync_overflow = sync_overflow;
    io->sync_index = sync_index;
    io->rad_per_count = rad_per_count;
    io->gear_ratio = gear_ratio;
    io->link_side = link_side;
    io->rated_torque = rated_torque;
    io->period = period;
    io->wait_ns = wait_ns;
    io->feedback_timeout = feedback_timeout;
    io->sat_ticks = sat_ticks;
    io->ferr_limit = ferr_limit;
    io->configured = 1;
    return SRT_OK;
}

int srt_canio_permille(const srt_canio *io, double tau_axis, int32_t *permille)
{
    if (!io || !permille) return SRT_E_ARG;
    *permille = 0;
    if (!isfinite(tau_axis)) return SRT_E_ARG;
    /* the same operations, in the same order, as servo_rt.cia402.units.Scaling */
    const double tau_motor = io->link_side ? tau_axis / io->gear_ratio : tau_axis;
    const double x = tau_motor * 1000.0 / io->rated_torque;
    if (x <= -32768.0) *permille = -32768;
    else if (x >= 32767.0) *permille = 32767;
    else *permille = (int32_t)nearbyint(x);   /* default rounding: to nearest, ties to even */
    return SRT_OK;
}

static void decode_tpdo(srt_canio *io, const srt_can_pdo *p, const uint8_t *d)
{
    srt_can_feedback *fb = &io->fb;
    for (uint32_t i = 0; i < p->n; ++i) {
        const srt_can_entry *e = &p->e[i];
        const uint8_t *b = d + e->offset;
        int32_t iv = 0;
        uint32_t uv = 0;
        float fv = 0.0f;
        switch (e->type) {
        case SRT_CAN_T_U8: uv = b[0]; iv = (int32_t)uv; break;
        case SRT_CAN_T_I8: iv = (int8_t)b[0]; break;
        case SRT_CAN_T_U16: uv = (uint32_t)b[0] | (uint32_t)b[1] << 8; iv = (int32_t)uv; break;
        case SRT_CAN_T_I16: iv = (int16_t)(uint16_t)((uint32_t)b[0] | (uint32_t)b[1] << 8); break;
        case SRT_CAN_T_U32: uv = rd_u32(b); iv = (int32_t)uv; break;
        case SRT_CAN_T_I32: iv = (int32_t)rd_u32(b); break;
        case SRT_CAN_T_F32: uv = rd_u32(b); memcpy(&fv, &uv, sizeof fv); break;
        default: break;
        }
        if (e->type != SRT_CAN_T_U8 && e->type != SRT_CAN_T_U16 && e->type != SRT_CAN_T_U32)
            uv = (uint32_t)iv;
        switch (e->field) {
        case SRT_CAN_F_STATUSWORD: fb->statusword = uv; break;
        case SRT_CAN_F_POSITION: fb->position = iv; break;
        case SRT_CAN_F_VELOCITY: fb->velocity = iv; break;
        case SRT_CAN_F_TORQUE: fb->torque = iv; break;
        case SRT_CAN_F_LINK_Q: fb->link_q = (double)fv; break;
        case SRT_CAN_F_LINK_ACC: fb->link_acc = (double)fv; break;
        case SRT_CAN_F_ERROR_CODE: fb->error_code = uv; break;
        case SRT_CAN_F_MODE: fb->mode = iv; break;
        default: break;
        }
    }
}

/* One recv() without waiting, EINTR retried: its byte count, or -1 with errno set (EAGAIN /
 * EWOULDBLOCK: nothing pending). */
static ssize_t recv_now(int fd, void *buf, size_t cap, int flags)
{
    for (;;) {
        const ssize_t n = recv(fd, buf, cap, MSG_DONTWAIT | flags);
        if (n >= 0 || errno != EINTR) return n;
    }
}

static int nothing_pending(void)
{
    return errno == EAGAIN || errno == EWOULDBLOCK;
}

/* One received record or datagram of n bytes (truncated: it did not fit) as a frame:
 * 1 a frame, 2 not a classic frame. */
static int decode_rx(const srt_link *l, const uint8_t *buf, ssize_t n, int truncated,
                     srt_rx_frame *f)
{
    memset(f->data, 0, sizeof f->data);
    if (l->transport == SRT_CAN_TR_UDPMC) {
        if (n <= 0 || truncated) return 2;   /* empty or truncated datagram */
        srt_udpmc_frame m;
        if (srt_udpmc_decode(buf, (uint32_t)n, &m) != SRT_OK || m.fd || m.len > 8) return 2;
        f->id = m.can_id;
        f->eff = m.extended != 0;
        f->rtr = m.remote != 0;
        f->err = m.error != 0;
        f->len = m.len;
        memcpy(f->data, m.data, m.len);
        return 1;
    }
    struct can_frame cf;
    if (n != (ssize_t)CAN_MTU || truncated) return 2;   /* FD frames, odd records */
    memcpy(&cf, buf, sizeof cf);
    if (cf.len > 8) return 2;
    const canid_t id = cf.can_id;
    f->eff = (id & CAN_EFF_FLAG) != 0;
    f->rtr = (id & CAN_RTR_FLAG) != 0;
    f->err = (id & CAN_ERR_FLAG) != 0;
    f->id = f->eff ? (id & CAN_EFF_MASK) : (id & CAN_SFF_MASK);
    f->len = cf.len;
    memcpy(f->data, cf.data, 8);
    return 1;
}

int srt_link_rx(const srt_link *l, srt_rx_frame *f)
{
    uint8_t buf[UDP_RX_BUF];
    const ssize_t n = recv_now(l->fd, buf, sizeof buf, MSG_TRUNC);
    if (n < 0) return nothing_pending() ? 0 : -1;
    if (n == 0 && l->transport != SRT_CAN_TR_UDPMC) return 0;   /* end of a stand-in */
    return decode_rx(l, buf, n, n > (ssize_t)sizeof buf, f);
}

int srt_link_rx_batch(const srt_link *l, srt_rx_frame *f, int32_t *kind, int64_t *rt_ns,
                      uint32_t cap)
{
    enum { MAX = SRT_LINK_BATCH, CTL = CMSG_SPACE(sizeof(struct timespec)) };
    uint8_t buf[MAX][UDP_RX_BUF];
    union {
        struct cmsghdr h;
        uint8_t b[CTL];
    } ctl[MAX];
    struct iovec iov[MAX];
    struct mmsghdr mm[MAX];
    if (cap > MAX) cap = MAX;
    memset(mm, 0, sizeof mm[0] * cap);
    for (uint32_t k = 0; k < cap; ++k) {
        iov[k] = (struct iovec){.iov_base = buf[k], .iov_len = sizeof buf[k]};
        mm[k].msg_hdr.msg_iov = &iov[k];
        mm[k].msg_hdr.msg_iovlen = 1;
        if (rt_ns) {
            mm[k].msg_hdr.msg_control = ctl[k].b;
            mm[k].msg_hdr.msg_controllen = sizeof ctl[k].b;
        }
    }
    int n;
    do n = recvmmsg(l->fd, mm, cap, MSG_DONTWAIT, NULL);
    while (n < 0 && errno == EINTR);
    if (n < 0) return nothing_pending() ? 0 : -1;
    for (int k = 0; k < n; ++k) {
        const ssize_t len = (ssize_t)mm[k].msg_len;
        if (len == 0 && l->transport != SRT_CAN_TR_UDPMC) {   /* end of a stand-in */
            n = k;
            break;
        }
        kind[k] = decode_rx(l, buf[k], len, (mm[k].msg_hdr.msg_flags & MSG_TRUNC) != 0, &f[k]);
        if (!rt_ns) continue;
        rt_ns[k] = 0;
        for (struct cmsghdr *c = CMSG_FIRSTHDR(&mm[k].msg_hdr); c;
             c = CMSG_NXTHDR(&mm[k].msg_hdr, c)) {
            if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) {
                struct timespec ts;
                memcpy(&ts, CMSG_DATA(c), sizeof ts);
                rt_ns[k] = (int64_t)ts.tv_sec * 1000000000 + ts.tv_nsec;
            }
        }
    }
    return n;
}

/* Send one record or datagram whole without waiting (EINTR retried), to the UDPMC group or
 * on the socket's own binding (sendto with no address is send). 0, or -1 with errno set. */
static int send_whole(const srt_link *l, const void *buf, size_t n)
{
    const int udp = l->transport == SRT_CAN_TR_UDPMC;
    const struct sockaddr *to = udp ? (const struct sockaddr *)l->dest : NULL;
    const socklen_t to_len = udp ? (socklen_t)l->dest_len : 0;
    for (;;) {
        const ssize_t w = sendto(l->fd, buf, n, MSG_DONTWAIT | MSG_NOSIGNAL, to, to_len);
        if (w == (ssize_t)n) return 0;
        if (w < 0 && errno == EINTR) continue;
        if (w >= 0) errno = EMSGSIZE;
        return -1;
    }
}

int srt_link_send(const srt_link *l, uint32_t cob, uint32_t len, const uint8_t *data)
{
    if (l->transport == SRT_CAN_TR_UDPMC) {
        uint8_t buf[SRT_UDPMC_MAX_DATAGRAM];
        const int n = srt_udpmc_encode(cob, 0, data, len, 0.0, buf, (uint32_t)sizeof buf);
        if (n <= 0) {
            errno = EINVAL;
            return -1;
        }
        return send_whole(l, buf, (size_t)n);
    }
    struct can_frame cf;
    memset(&cf, 0, sizeof cf);
    cf.can_id = cob;
    cf.len = (uint8_t)len;
    if (len) memcpy(cf.data, data, len);
    return send_whole(l, &cf, sizeof cf);
}

int srt_link_send_batch(const srt_link *l, const uint32_t *cob, const uint32_t *len,
                        const uint8_t (*data)[8], uint32_t n)
{
    enum { MAX = SRT_LINK_BATCH };
    if (n > MAX) {
        errno = EINVAL;
        return -1;
    }
    const int udp = l->transport == SRT_CAN_TR_UDPMC;
    uint8_t dgram[MAX][SRT_UDPMC_MAX_DATAGRAM];
    struct can_frame cf[MAX];
    struct iovec iov[MAX];
    struct mmsghdr mm[MAX];
    memset(mm, 0, sizeof mm[0] * n);
    for (uint32_t k = 0; k < n; ++k) {
        if (udp) {
            const int w = srt_udpmc_encode(cob[k], 0, data[k], len[k], 0.0, dgram[k],
                                           (uint32_t)sizeof dgram[k]);
            if (w <= 0) {
                errno = EINVAL;
                return -1;
            }
            iov[k] = (struct iovec){.iov_base = dgram[k], .iov_len = (size_t)w};
            mm[k].msg_hdr.msg_name = (void *)l->dest;
            mm[k].msg_hdr.msg_namelen = (socklen_t)l->dest_len;
        } else {
            memset(&cf[k], 0, sizeof cf[k]);
            cf[k].can_id = cob[k];
            cf[k].len = (uint8_t)len[k];
            if (len[k]) memcpy(cf[k].data, data[k], len[k]);
            iov[k] = (struct iovec){.iov_base = &cf[k], .iov_len = sizeof cf[k]};
        }
        mm[k].msg_hdr.msg_iov = &iov[k];
        mm[k].msg_hdr.msg_iovlen = 1;
    }
    uint32_t done = 0;
    while (done < n) {
        const int w = sendmmsg(l->fd, mm + done, n - done, MSG_DONTWAIT | MSG_NOSIGNAL);
        if (w < 0) {
            if (errno == EINTR) continue;
            return (int)done > 0 ? (int)done : -1;
        }
        done += (uint32_t)w;
    }
    return (int)done;
}

int srt_canio_tpdo_index(const srt_canio *io, uint32_t cob)
{
    for (uint32_t i = 0; i < io->n_tpdo; ++i)
        if (io->tpdo[i].cob_id == cob) return (int)i;
    return -1;
}

void srt_canio_take(srt_canio *io, uint32_t i, const srt_rx_frame *f, int64_t stamp,
                    uint32_t *received)
{
    if (f->len < io->tpdo[i].size) {
        ++io->stats.dropped;
        return;
    }
    decode_tpdo(io, &io->tpdo[i], f->data);
    io->fb.stamp_ns = stamp;
    *received |= 1u << i;
    ++io->stats.tpdos;
    if (i == 0) ++io->answers;
}

void srt_canio_sync_sent(srt_canio *io)
{
    if (io->answers > io->syncs) io->answers = io->syncs;
    ++io->syncs;
}

int srt_canio_owed(const srt_canio *io)
{
    return io->feedback_seen && io->answers < io->syncs;
}

static srt_link link_of(const srt_canio *io)
{
    return (srt_link){io->fd, io->transport, io->dest_len, io->dest};
}

/* Read every pending frame. Returns 0, or -1 with errno set on a receive error. */
static int drain(srt_canio *io, uint32_t *received)
{
    const srt_link l = link_of(io);
    for (;;) {
        srt_rx_frame fr;
        const int got = srt_link_rx(&l, &fr);
        if (got < 0) return -1;
        if (got == 0) return 0;
        if (got == 2) {
            ++io->stats.dropped;
            continue;
        }
        const int64_t stamp = srt_rt_now_ns();
        if (fr.eff || fr.rtr || fr.err) {
            ++io->stats.other_frames;   /* error, remote or extended frames: not CANopen's */
            continue;
        }
        const uint32_t cob = fr.id;
        const int i = srt_canio_tpdo_index(io, cob);
        if (i >= 0) {
            srt_canio_take(io, (uint32_t)i, &fr, stamp, received);
            continue;
        }
        if (io->transport == SRT_CAN_TR_UDPMC && (srt_canio_is_rpdo(io, cob) || cob == SYNC_COB)) {
            ++io->stats.own;            /* multicast loops our own frames back */
            continue;
        }
        ++io->stats.other_frames;
        if (io->n_other < SRT_CAN_OTHER_CAP) {
            srt_can_rx *r = &io->other[io->n_other++];
            r->can_id = cob;
            r->len = fr.len;
            memcpy(r->data, fr.data, 8);
            r->stamp_ns = stamp;
        } else {
            ++io->stats.other_lost;
        }
    }
}

static int32_t sat_i32(double x)
{
    if (x <= -2147483648.0) return INT32_MIN;
    if (x >= 2147483647.0) return INT32_MAX;
    return (int32_t)nearbyint(x);
}

/* CSP/CSV/IP: the reference in the drive's units (counts, counts/s, motor side; the
 * position the PID would compare with, so the deflection compensation is kept) and the
 * feed-forward as torque offset; in CSV the velocity corrected by the following error of a
 * fresh measurement. GUARD_NAN when one is not finite. */
static int32_t reference_values(const srt_canio *io, const srt_tick_out *tick, int stale,
                                srt_can_result *res)
{
    const double to_motor = io->link_side ? io->gear_ratio : 1.0;
    const double q = tick->q_cmp * to_motor / io->rad_per_count;
    double v_axis = tick->ref.v;
    if (io->mode == SRT_MODE_CSV && !stale) v_axis += io->csv_gain * tick->error;
    const double v = v_axis * to_motor / io->rad_per_count;
    if (!isfinite(q) || !isfinite(v)) return SRT_CAN_GUARD_NAN;
    if (srt_canio_permille(io, tick->tau_ff, &res->offset_permille) < 0) return SRT_CAN_GUARD_NAN;
    res->target_counts = sat_i32(q);
    res->velocity_counts = sat_i32(v);
    return SRT_CAN_GUARD_NONE;
}

void srt_canio_step(srt_canio *io, srt_axis *ax, srt_tick_out *tick, double t, int32_t run,
                    int32_t engaged, uint32_t cw_idle, uint32_t got, srt_can_result *res)
{
    ++io->stats.cycles;
    if (got & 1u) ++io->stats.complete;
    else ++io->stats.incomplete;
    res->received = got;

    /* the position: a fresh one, else the last one, marked stale (never fed to the PID) */
    int32_t guard = SRT_CAN_GUARD_NONE;
    int stale = 0;
    if (io->answers > io->syncs) io->answers = io->syncs;      /* a drive that answers twice */
    if ((got & 1u) && io->answers < io->syncs) {
        /* an answer came, but not the one to the last SYNC (yet) */
        if (++io->lag_runs >= 2) {
            io->answers = io->syncs;                            /* the owed one was lost */
            io->lag_runs = 0;
            ++io->stats.resyncs;
        } else {
            got &= ~1u;
        }
    } else if (got & 1u) {
        io->lag_runs = 0;
    }
    if (got & 1u) {
        const double motor = (double)io->fb.position * io->rad_per_count;
        io->meas = io->link_side ? motor / io->gear_ratio : motor;
        io->missing = 0;
        io->feedback_seen = 1;
        res->fresh = 1;
    } else if (io->feedback_seen) {
        stale = 1;
        ++io->missing;
        if (io->feedback_timeout && io->missing >= io->feedback_timeout)
            guard = SRT_CAN_GUARD_FEEDBACK;
    }
    res->position = io->meas;
    res->missing = io->missing;

    /* the tick */
    uint32_t cw = cw_idle;
    int32_t permille = 0;
    if (run && guard == SRT_CAN_GUARD_NONE) {
        const uint32_t sw = io->fb.statusword;
        if (sw & SRT_SW_FAULT) {
            guard = SRT_CAN_GUARD_DRIVE_FAULT;
        } else if (srt_cia402_state(sw) == SRT_DS_OPERATION_ENABLED) {
            if (!engaged) {
                const srt_state hold = {.q = io->meas};
                const int rc = srt_queue_reset(&ax->queue, t, &hold);
                srt_pid_reset(&ax->pid);
                memset(tick, 0, sizeof *tick);
                res->engaged_now = 1;
                if (rc < 0) res->tick_rc = rc;
            }
            int rc = res->tick_rc;
            if (rc >= 0) {
                if (stale) {
                    rc = srt_axis_tick_stale(ax, t, io->meas, tick);
                    ++io->stats.stale;
                    res->stale = 1;
                } else {
                    rc = srt_axis_tick(ax, t, io->meas, tick);
                }
            }
            res->ticked = 1;
            res->tick_rc = rc;
            if (rc < 0) {
                guard = SRT_CAN_GUARD_TICK;
            } else {
                if (!stale && fabs(tick->error) > io->ferr_limit) guard = SRT_CAN_GUARD_FOLLOWING;
                if (tick->saturated) {
                    ++io->saturated;
                    if (io->sat_ticks && io->saturated >= io->sat_ticks && !guard)
                        guard = SRT_CAN_GUARD_SATURATED;
                } else {
                    io->saturated = 0;
                }
                if (!guard && io->mode == SRT_MODE_CST &&
                    srt_canio_permille(io, tick->tau, &permille) < 0)
                    guard = SRT_CAN_GUARD_NAN;
                if (!guard && io->mode != SRT_MODE_CST)
                    guard = reference_values(io, tick, stale, res);
                if (!guard) cw = io->cw_run;
            }
        }
    }
    if (guard != SRT_CAN_GUARD_NONE) {
        cw = io->cw_fault;
        permille = 0;
    }
    if (guard != SRT_CAN_GUARD_NONE || !res->ticked) {   /* not moving: hold where it is */
        res->target_counts = io->fb.position;
        res->velocity_counts = 0;
        res->offset_permille = 0;
    }
    res->guard = guard;
    res->controlword = cw;
    res->torque_permille = permille;
}

int srt_can_cycle(srt_canio *io, srt_axis *ax, srt_tick_out *tick, double t, int32_t run,
                  int32_t engaged, uint32_t cw_idle, srt_can_result *res)
{
    if (!io || !res) return SRT_E_ARG;
    memset(res, 0, sizeof *res);
    if (!io->configured) return SRT_E_STATE;
    if (run && (!ax || !tick || !isfinite(t))) return SRT_E_ARG;
    if (cw_idle > 0xFFFF) return SRT_E_ARG;
    if (io->transport == SRT_CAN_TR_UDPMC && io->dest_len == 0) return SRT_E_STATE;
    const int64_t t_entry = srt_rt_now_ns();
    res->t = t;
    res->start_ns = t_entry;

    /* 1. receive */
    io->n_other = 0;
    uint32_t got = 0;
    if (drain(io, &got) < 0) {
        res->sys_errno = errno;
        res->sys_where = 1;
        return SRT_E_SYS;
    }
    if (io->wait_ns > 0 && srt_canio_owed(io)) {
        const int64_t deadline = t_entry + io->wait_ns;
        for (;;) {
            const int64_t left = deadline - srt_rt_now_ns();
            if (left <= 0) break;
            struct pollfd pfd = {.fd = io->fd, .events = POLLIN};
            const struct timespec ts = {.tv_sec = left / NS_PER_S, .tv_nsec = left % NS_PER_S};
            ++io->stats.polls;
            const int r = ppoll(&pfd, 1, &ts, NULL);
            if (r < 0) {
                if (errno == EINTR) continue;
                res->sys_errno = errno;
                res->sys_where = 2;
                return SRT_E_SYS;
            }
            if (r == 0) break;
            if (drain(io, &got) < 0) {
                res->sys_errno = errno;
                res->sys_where = 1;
                return SRT_E_SYS;
            }
            if (!srt_canio_owed(io)) break;
            if (pfd.revents & (POLLERR | POLLHUP | POLLNVAL)) break;
        }
    }

    /* 2. position, guards, tick */
    srt_canio_step(io, ax, tick, t, run, engaged, cw_idle, got, res);

    /* 3. the RPDOs, then SYNC */
    const srt_link l = link_of(io);
    uint32_t cob[SRT_CAN_MAX_RPDO], len[SRT_CAN_MAX_RPDO];
    uint8_t data[SRT_CAN_MAX_RPDO][8];
    const uint32_t n = srt_canio_rpdos(io, res, 0, cob, len, data);
    for (uint32_t k = 0; k < n; ++k) {
        if (srt_link_send(&l, cob[k], len[k], data[k]) < 0) {
            res->sys_errno = errno;
            res->sys_where = 3;
            return SRT_E_SYS;
        }
        ++res->sent;
    }
    uint8_t counter = 0;
    if (io->sync_overflow >= 2) counter = (uint8_t)(io->sync_index + 1);
    if (srt_link_send(&l, SYNC_COB, counter ? 1 : 0, &counter) < 0) {
        res->sys_errno = errno;
        res->sys_where = 4;
        return SRT_E_SYS;
    }
    if (io->sync_overflow >= 2) io->sync_index = (io->sync_index + 1) % io->sync_overflow;
    srt_canio_sync_sent(io);
    res->sync_counter = counter;
    ++res->sent;
    res->done_ns = srt_rt_now_ns();
    return SRT_OK;
}
