/* servo-rt C core: codec for the datagrams of python-can's udp_multicast interface.
 * One datagram = one frame = msgpack.packb(dict, use_bin_type=True) of the 11 keys of
 * can.interfaces.udp_multicast.utils.pack_message (timestamp, arbitration_id, is_extended_id,
 * is_remote_frame, is_error_frame, channel, dlc, data, is_fd, bitrate_switch,
 * error_state_indicator). Pure codec: no allocation, no global state, no system calls.
 * cffi cdef header: plain declarations only (see build_core.py). */

/* Bytes: at least the longest datagram srt_udpmc_encode() writes. That is 164 (a 29-bit id
 * >= 0x10000 with 8 data bytes; 162 for an 11-bit id >= 0x100 with 8 bytes), so 160 would be
 * too small. Not enough to receive every python-can frame: a 64-byte FD frame is 220 bytes,
 * plus the channel if it is a string. */
#define SRT_UDPMC_MAX_DATAGRAM 192

typedef struct srt_udpmc_frame {
    uint32_t can_id;        /* arbitration_id (11 or 29 bit) */
    int32_t extended;       /* is_extended_id (0/1; default 1 as in can.Message) */
    int32_t remote;         /* is_remote_frame (0/1) */
    int32_t error;          /* is_error_frame (0/1) */
    int32_t fd;             /* is_fd (0/1) */
    int32_t brs;            /* bitrate_switch (0/1) */
    int32_t esi;            /* error_state_indicator (0/1) */
    uint32_t dlc;           /* as sent (python-can's dlc is the data length in bytes) */
    uint32_t len;           /* bytes in data (0..64); 0 for remote frames */
    uint8_t data[64];       /* data[len..63] are zero */
    double timestamp;       /* s, as sent (0.0 if absent); may be negative, NaN or inf:
                             * python-can's receiver replaces it and never checks it */
} srt_udpmc_frame;

/* Encode a classic (non-FD) data frame exactly as python-can's pack_message() packs
 * can.Message(timestamp=timestamp, arbitration_id=can_id, is_extended_id=extended,
 * dlc=len, data=data[:len]) with channel=None, remote/error/fd/brs/esi False: the same bytes.
 * extended: nonzero = 29-bit id. data may be NULL when len == 0. The timestamp's bits are
 * written as they are (python-can packs NaN/inf too).
 * Returns the datagram length (> 0), or SRT_E_ARG (len > 8, id out of range for its format,
 * buf too small, NULL pointers); buf is not written on error. */
int srt_udpmc_encode(uint32_t can_id, int32_t extended, const uint8_t *data, uint32_t len,
                     double timestamp, uint8_t *buf, uint32_t cap);

/* Decode one datagram: SRT_OK iff python-can's receiver, unpack_message(buf,
 * replace={"timestamp": ...}, check=True), accepts it as a can.Message, within these bounds:
 * - the datagram is exactly one msgpack map (no trailing bytes) with str keys (valid UTF-8);
 *   any key order, any msgpack width of each value; a repeated key: the last one counts;
 * - timestamp: int or float32/float64; arbitration_id, dlc: int (dlc also nil = absent);
 *   flags: bool or the ints 0/1; data: nil, bin8/16/32, or an array of ints 0..255 (for a
 *   remote frame, whose data can.Message drops unseen, any scalar, str, bin or array of them);
 *   channel and unknown keys (python-can would refuse these; is_rx is one): any scalar, str
 *   or bin (not array/map/ext), skipped;
 * - missing keys take can.Message's defaults (timestamp 0, id 0, extended 1, dlc = len);
 * - python-can's Message._check: id < 2^29 (extended) or < 2^11, dlc <= 8 (<= 64 for FD),
 *   dlc == len for non-remote frames, remote frames neither error nor FD (their data is
 *   dropped, len 0, dlc kept), bitrate_switch and error_state_indicator only with FD.
 * Returns SRT_OK, or SRT_E_ARG for anything malformed, truncated or refused (never reads
 * past n; *out is written only on SRT_OK). */
int srt_udpmc_decode(const uint8_t *buf, uint32_t n, srt_udpmc_frame *out);
