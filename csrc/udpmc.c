/* servo-rt C core: python-can udp_multicast datagrams (msgpack), see udpmc_cdef.h. */
#include "servo_rt.h"

#include <string.h>

/* ---- encode ------------------------------------------------------------------------------ */

typedef struct wr {
    uint8_t *b;
    uint32_t cap;
    uint32_t i;
    int bad;                /* a write did not fit */
} wr;

static void put(wr *w, const void *src, uint32_t k)
{
    /* the caller has checked the total size; this only guards against a miscount */
    if (w->bad || w->cap - w->i < k) { w->bad = 1; return; }
    memcpy(w->b + w->i, src, k);
    w->i += k;
}

static void put1(wr *w, uint8_t v) { put(w, &v, 1); }

/* a fixstr key: every key of pack_message is shorter than 32 bytes */
static void put_key(wr *w, const char *s)
{
    const uint32_t k = (uint32_t)strlen(s);
    put1(w, (uint8_t)(0xa0u | k));
    put(w, s, k);
}

static uint32_t uint_size(uint32_t v)
{
    return v < 0x80u ? 1u : v <= 0xffu ? 2u : v <= 0xffffu ? 3u : 5u;
}

/* msgpack's smallest encoding of a non-negative int, as msgpack-python packs a Python int */
static void put_uint(wr *w, uint32_t v)
{
    if (v < 0x80u) {
        put1(w, (uint8_t)v);
    } else if (v <= 0xffu) {
        const uint8_t b[2] = {0xcc, (uint8_t)v};
        put(w, b, 2);
    } else if (v <= 0xffffu) {
        const uint8_t b[3] = {0xcd, (uint8_t)(v >> 8), (uint8_t)v};
        put(w, b, 3);
    } else {
        const uint8_t b[5] = {0xce, (uint8_t)(v >> 24), (uint8_t)(v >> 16), (uint8_t)(v >> 8),
                              (uint8_t)v};
        put(w, b, 5);
    }
}

static void put_f64(wr *w, double d)
{
    uint64_t u;
    memcpy(&u, &d, sizeof u);
    uint8_t b[9];
    b[0] = 0xcb;
    for (int k = 0; k < 8; k++) b[1 + k] = (uint8_t)(u >> (56 - 8 * k));
    put(w, b, 9);
}

#define MP_NIL   0xc0u
#define MP_FALSE 0xc2u
#define MP_TRUE  0xc3u

static const char K_TIMESTAMP[] = "timestamp";
static const char K_ID[] = "arbitration_id";
static const char K_EXT[] = "is_extended_id";
static const char K_RTR[] = "is_remote_frame";
static const char K_ERR[] = "is_error_frame";
static const char K_CHANNEL[] = "channel";
static const char K_DLC[] = "dlc";
static const char K_DATA[] = "data";
static const char K_FD[] = "is_fd";
static const char K_BRS[] = "bitrate_switch";
static const char K_ESI[] = "error_state_indicator";

/* fixmap header + the 11 fixstr keys (1 + length each) */
#define KEYS_SIZE (1u + 11u + 9u + 14u + 14u + 15u + 14u + 7u + 3u + 4u + 5u + 14u + 21u)

int srt_udpmc_encode(uint32_t can_id, int32_t extended, const uint8_t *data, uint32_t len,
                     double timestamp, uint8_t *buf, uint32_t cap)
{
    if (buf == NULL || (data == NULL && len != 0) || len > 8) return SRT_E_ARG;
    if (can_id >= (extended ? 0x20000000u : 0x800u)) return SRT_E_ARG;
    /* values: float64, id, 3 bools, nil, dlc (fixint), bin8 header + data, 3 bools */
    const uint32_t size = KEYS_SIZE + 9u + uint_size(can_id) + 3u + 1u + 1u + 2u + len + 3u;
    if (cap < size) return SRT_E_ARG;

    wr w = {buf, cap, 0, 0};
    put1(&w, 0x8b);                         /* fixmap, 11 entries, in pack_message's order */
    put_key(&w, K_TIMESTAMP);
    put_f64(&w, timestamp);
    put_key(&w, K_ID);
    put_uint(&w, can_id);
    put_key(&w, K_EXT);
    put1(&w, extended ? MP_TRUE : MP_FALSE);
    put_key(&w, K_RTR);
    put1(&w, MP_FALSE);
    put_key(&w, K_ERR);
    put1(&w, MP_FALSE);
    put_key(&w, K_CHANNEL);
    put1(&w, MP_NIL);
    put_key(&w, K_DLC);
    put_uint(&w, len);
    put_key(&w, K_DATA);
    put1(&w, 0xc4);                         /* bin8: msgpack-python packs a bytearray so */
    put1(&w, (uint8_t)len);
    if (len) put(&w, data, len);
    put_key(&w, K_FD);
    put1(&w, MP_FALSE);
    put_key(&w, K_BRS);
    put1(&w, MP_FALSE);
    put_key(&w, K_ESI);
    put1(&w, MP_FALSE);
    if (w.bad || w.i != size) return SRT_E_ARG;   /* miscount: cannot happen */
    return (int)w.i;
}

/* ---- decode ------------------------------------------------------------------------------ */

typedef struct rd {
    const uint8_t *b;
    uint32_t n;
    uint32_t i;
} rd;

enum { V_NIL, V_BOOL, V_INT, V_FLOAT, V_STR, V_BIN, V_ARRAY, V_MAP };

typedef struct val {
    int kind;
    int neg;                /* V_INT: value < 0, held in s; else held in u */
    uint64_t u;
    int64_t s;
    double f;               /* V_FLOAT */
    int b;                  /* V_BOOL */
    const uint8_t *p;       /* V_STR, V_BIN: the bytes */
    uint32_t len;           /* V_STR, V_BIN: byte count; V_ARRAY, V_MAP: element count */
} val;

static int need(const rd *r, uint32_t k) { return r->n - r->i >= k; }

static uint64_t be(const uint8_t *p, uint32_t k)
{
    uint64_t v = 0;
    for (uint32_t j = 0; j < k; j++) v = (v << 8) | p[j];
    return v;
}

/* k big-endian bytes as an unsigned number; 0 if they are not there */
static int take(rd *r, uint32_t k, uint64_t *v)
{
    if (!need(r, k)) return 0;
    *v = be(r->b + r->i, k);
    r->i += k;
    return 1;
}

static int take_bytes(rd *r, uint32_t k, val *v)
{
    if (!need(r, k)) return 0;
    v->p = r->b + r->i;
    v->len = k;
    r->i += k;
    return 1;
}

static void set_signed(val *v, int64_t s)
{
    v->kind = V_INT;
    if (s < 0) {
        v->neg = 1;
        v->s = s;
    } else {
        v->u = (uint64_t)s;
    }
}

/* One msgpack object; for arrays and maps only the header (their elements follow).
 * 0 for malformed/truncated input, ext types and the never-used byte 0xc1. */
static int read_val(rd *r, val *v)
{
    memset(v, 0, sizeof *v);
    if (!need(r, 1)) return 0;
    const uint8_t t = r->b[r->i++];
    uint64_t x;
    if (t <= 0x7f) { v->kind = V_INT; v->u = t; return 1; }
    if (t >= 0xe0) { set_signed(v, (int64_t)(int8_t)t); return 1; }
    if (t <= 0x8f) { v->kind = V_MAP; v->len = t & 0x0fu; return 1; }
    if (t <= 0x9f) { v->kind = V_ARRAY; v->len = t & 0x0fu; return 1; }
    if (t <= 0xbf) { v->kind = V_STR; return take_bytes(r, t & 0x1fu, v); }
    switch (t) {
    case 0xc0: v->kind = V_NIL; return 1;
    case 0xc2: v->kind = V_BOOL; v->b = 0; return 1;
    case 0xc3: v->kind = V_BOOL; v->b = 1; return 1;
    case 0xc4: case 0xc5: case 0xc6:                    /* bin 8/16/32 */
        v->kind = V_BIN;
        if (!take(r, 1u << (t - 0xc4), &x)) return 0;
        return take_bytes(r, (uint32_t)x, v);
    case 0xd9: case 0xda: case 0xdb:                    /* str 8/16/32 */
        v->kind = V_STR;
        if (!take(r, 1u << (t - 0xd9), &x)) return 0;
        return take_bytes(r, (uint32_t)x, v);
    case 0xca: {                                        /* float32 */
        if (!take(r, 4, &x)) return 0;
        const uint32_t u32 = (uint32_t)x;
        float f;
        memcpy(&f, &u32, sizeof f);
        v->kind = V_FLOAT;
        v->f = (double)f;
        return 1;
    }
    case 0xcb: {                                        /* float64 */
        if (!take(r, 8, &x)) return 0;
        double d;
        memcpy(&d, &x, sizeof d);
        v->kind = V_FLOAT;
        v->f = d;
        return 1;
    }
    case 0xcc: case 0xcd: case 0xce: case 0xcf:         /* uint 8/16/32/64 */
        if (!take(r, 1u << (t - 0xcc), &x)) return 0;
        v->kind = V_INT;
        v->u = x;
        return 1;
    case 0xd0: if (!take(r, 1, &x)) return 0; set_signed(v, (int8_t)(uint8_t)x); return 1;
    case 0xd1: if (!take(r, 2, &x)) return 0; set_signed(v, (int16_t)(uint16_t)x); return 1;
    case 0xd2: if (!take(r, 4, &x)) return 0; set_signed(v, (int32_t)(uint32_t)x); return 1;
    case 0xd3:
        if (!take(r, 8, &x)) return 0;
        /* two's complement without relying on an implementation-defined conversion */
        set_signed(v, x <= (uint64_t)INT64_MAX ? (int64_t)x : -(int64_t)(~x) - 1);
        return 1;
    case 0xdc: case 0xdd:                               /* array 16/32 */
        if (!take(r, t == 0xdc ? 2u : 4u, &x)) return 0;
        v->kind = V_ARRAY;
        v->len = (uint32_t)x;
        return 1;
    case 0xde: case 0xdf:                               /* map 16/32 */
        if (!take(r, t == 0xde ? 2u : 4u, &x)) return 0;
        v->kind = V_MAP;
        v->len = (uint32_t)x;
        return 1;
    default:                                            /* 0xc1, ext, fixext */
        return 0;
    }
}

/* Strict UTF-8 as Python's decoder: no overlong forms, no surrogates, nothing above U+10FFFF */
static int utf8_ok(const uint8_t *p, uint32_t n)
{
    uint32_t i = 0;
    while (i < n) {
        const uint8_t c = p[i];
        if (c < 0x80) { i++; continue; }
        uint32_t k;
        uint8_t lo = 0x80, hi = 0xbf;       /* allowed range of the second byte */
        if (c >= 0xc2 && c <= 0xdf) {
            k = 1;
        } else if (c >= 0xe0 && c <= 0xef) {
            k = 2;
            if (c == 0xe0) lo = 0xa0;
            if (c == 0xed) hi = 0x9f;
        } else if (c >= 0xf0 && c <= 0xf4) {
            k = 3;
            if (c == 0xf0) lo = 0x90;
            if (c == 0xf4) hi = 0x8f;
        } else {
            return 0;
        }
        if (n - i - 1 < k) return 0;
        if (p[i + 1] < lo || p[i + 1] > hi) return 0;
        for (uint32_t j = 2; j <= k; j++)
            if ((p[i + j] & 0xc0) != 0x80) return 0;
        i += k + 1;
    }
    return 1;
}

static int is_key(const val *v, const char *name, uint32_t len)
{
    return v->len == len && memcmp(v->p, name, len) == 0;
}
#define KEY(v, k) is_key((v), (k), (uint32_t)(sizeof(k) - 1))

/* a non-negative int value, at most max */
static int as_uint(const val *v, uint64_t max, uint64_t *out)
{
    if (v->kind != V_INT || v->neg || v->u > max) return 0;
    *out = v->u;
    return 1;
}

/* python-can takes any truthy value; we take bools and the ints 0 and 1 */
static int as_flag(const val *v, int32_t *out)
{
    uint64_t u;
    if (v->kind == V_BOOL) { *out = v->b; return 1; }
    if (as_uint(v, 1, &u)) { *out = (int32_t)u; return 1; }
    return 0;
}

/* a scalar, str or bin whose value we ignore (arrays, maps and ext are refused) */
static int skippable(const val *v)
{
    if (v->kind == V_ARRAY || v->kind == V_MAP) return 0;
    if (v->kind == V_STR) return utf8_ok(v->p, v->len);
    return 1;
}

typedef struct dec {
    srt_udpmc_frame f;
    int dlc_given;
    uint32_t bad;           /* one bit per key whose (last) value can.Message would refuse */
    int data_bad;           /* data can.Message would refuse (> 64 bytes, not bytes): only a
                             * remote frame may have sent that */
} dec;

/* The value of 'data'. A bin or an array of ints 0..255 (at most 64) is the payload; nil is
 * none. Any other scalar or array of scalars is marked bad: can.Message refuses it, unless the
 * frame is a remote one, whose data it drops unseen (we learn that only at the end). */
static int read_data(rd *r, const val *v, dec *d)
{
    memset(d->f.data, 0, sizeof d->f.data);
    d->f.len = 0;
    d->data_bad = 0;
    if (v->kind == V_NIL) return 1;
    if (v->kind == V_BIN) {
        if (v->len > sizeof d->f.data) {
            d->data_bad = 1;
        } else {
            memcpy(d->f.data, v->p, v->len);
            d->f.len = v->len;
        }
        return 1;
    }
    if (v->kind != V_ARRAY) {
        d->data_bad = 1;
        return skippable(v);
    }
    if (v->len > r->n - r->i) return 0;     /* each element is at least one byte */
    for (uint32_t k = 0; k < v->len; k++) {
        val e;
        uint64_t byte;
        if (!read_val(r, &e) || !skippable(&e)) return 0;
        if (!as_uint(&e, 0xff, &byte)) d->data_bad = 1;
        else if (k < sizeof d->f.data) d->f.data[k] = (uint8_t)byte;
    }
    if (v->len > sizeof d->f.data) d->data_bad = 1;
    else d->f.len = v->len;
    if (d->data_bad) {
        memset(d->f.data, 0, sizeof d->f.data);
        d->f.len = 0;
    }
    return 1;
}

/* One key and its value. A value can.Message would refuse only marks its key bad: a later
 * occurrence of the key replaces it (msgpack-python builds a dict, the last one counts). */
static int read_entry(rd *r, dec *d)
{
    val key, v;
    if (!read_val(r, &key) || key.kind != V_STR || !utf8_ok(key.p, key.len)) return 0;
    if (!read_val(r, &v)) return 0;
    if (KEY(&key, K_DATA)) return read_data(r, &v, d);
    if (!skippable(&v)) return 0;                       /* an array or map we cannot skip */
    srt_udpmc_frame *f = &d->f;
    uint64_t u;
    uint32_t bit;
    int ok;
    if (KEY(&key, K_TIMESTAMP)) {
        bit = 1u << 0;
        ok = v.kind == V_FLOAT || v.kind == V_INT;
        if (v.kind == V_FLOAT) f->timestamp = v.f;
        else if (v.kind == V_INT) f->timestamp = v.neg ? (double)v.s : (double)v.u;
    } else if (KEY(&key, K_ID)) {
        bit = 1u << 1;
        ok = as_uint(&v, 0x1fffffffu, &u);              /* python-can: < 2^29 in any case */
        if (ok) f->can_id = (uint32_t)u;
    } else if (KEY(&key, K_DLC)) {
        bit = 1u << 2;
        d->dlc_given = v.kind != V_NIL;
        ok = !d->dlc_given || as_uint(&v, 64, &u);      /* python-can: <= 64 in any case */
        if (ok && d->dlc_given) f->dlc = (uint32_t)u;
    } else if (KEY(&key, K_EXT)) {
        bit = 1u << 3;
        ok = as_flag(&v, &f->extended);
    } else if (KEY(&key, K_RTR)) {
        bit = 1u << 4;
        ok = as_flag(&v, &f->remote);
    } else if (KEY(&key, K_ERR)) {
        bit = 1u << 5;
        ok = as_flag(&v, &f->error);
    } else if (KEY(&key, K_FD)) {
        bit = 1u << 6;
        ok = as_flag(&v, &f->fd);
    } else if (KEY(&key, K_BRS)) {
        bit = 1u << 7;
        ok = as_flag(&v, &f->brs);
    } else if (KEY(&key, K_ESI)) {
        bit = 1u << 8;
        ok = as_flag(&v, &f->esi);
    } else {
        return 1;                                       /* 'channel' and unknown keys */
    }
    if (ok) d->bad &= ~bit;
    else d->bad |= bit;
    return 1;
}

int srt_udpmc_decode(const uint8_t *buf, uint32_t n, srt_udpmc_frame *out)
{
    if (buf == NULL || out == NULL) return SRT_E_ARG;
    rd r = {buf, n, 0};
    val m;
    if (!read_val(&r, &m) || m.kind != V_MAP) return SRT_E_ARG;
    if (m.len > (n - r.i) / 2) return SRT_E_ARG;        /* each entry is at least two bytes */

    dec d;
    memset(&d, 0, sizeof d);
    d.f.extended = 1;                                   /* can.Message's default */
    for (uint32_t k = 0; k < m.len; k++)
        if (!read_entry(&r, &d)) return SRT_E_ARG;
    if (r.i != n) return SRT_E_ARG;                     /* trailing bytes (msgpack: ExtraData) */

    srt_udpmc_frame *f = &d.f;
    if (f->remote) {                                    /* can.Message drops a remote's data */
        memset(f->data, 0, sizeof f->data);
        f->len = 0;
        d.data_bad = 0;
    }
    if (d.bad || d.data_bad) return SRT_E_ARG;
    if (!d.dlc_given) f->dlc = f->len;
    /* can.Message._check */
    if (f->remote && (f->error || f->fd)) return SRT_E_ARG;
    if (f->can_id >= (f->extended ? 0x20000000u : 0x800u)) return SRT_E_ARG;
    if (f->dlc > (f->fd ? 64u : 8u)) return SRT_E_ARG;
    if (!f->remote && f->dlc != f->len) return SRT_E_ARG;
    if (!f->fd && (f->brs || f->esi)) return SRT_E_ARG;
    *out = *f;
    return SRT_OK;
}
