/* The leg protocol's frame codec (firmware/PROTOCOL.md): COBS, CRC-16/CCITT-FALSE, one fixed
 * payload length per type. Plain C with no hardware in it, so the same file is compiled into
 * the firmware and into the host test and fuzz programs. */
#ifndef QUADARM_PROTO_H
#define QUADARM_PROTO_H

#include <stdint.h>

#ifdef __cplusplus
extern "C" {
#endif

#define PROTO_VERSION 2
/* the longest COBS-encoded frame, without its 0x00 delimiter; a longer one is dropped */
#define PROTO_MAX_WIRE 32
/* type, seq and crc around the payload */
#define PROTO_OVERHEAD 5
#define PROTO_MAX_PAYLOAD 22
#define PROTO_MAX_BODY (PROTO_OVERHEAD + PROTO_MAX_PAYLOAD)

enum proto_type {
    PROTO_HELLO = 0x01,
    PROTO_PING = 0x02,
    PROTO_SET_PULSES = 0x03,
    PROTO_RELAX = 0x04,
    PROTO_CONFIGURE = 0x05,
    PROTO_SET_BAUD = 0x06,
    PROTO_STATUS_REQ = 0x07,
    PROTO_IMU_SETUP = 0x08,
    PROTO_IMU_REQ = 0x09,
    PROTO_HELLO_REPLY = 0x81,
    PROTO_PONG = 0x82,
    PROTO_STATUS = 0x83,
    PROTO_IMU = 0x84,
};

enum proto_result {
    PROTO_OK = 0,
    PROTO_ERR_CRC = 1,   /* counted in crc_errors */
    PROTO_ERR_FRAME = 2, /* counted in frame_errors: COBS, length, type, too long */
};

typedef struct proto_frame {
    uint8_t type;
    uint16_t seq;
    uint8_t len;
    uint8_t payload[PROTO_MAX_PAYLOAD];
} proto_frame;

/* CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor) continued from crc */
uint16_t proto_crc16(uint16_t crc, const uint8_t *data, uint8_t n);

/* The payload length of a type, or -1 for a type the protocol does not have. */
int8_t proto_payload_len(uint8_t type);

/* Standard COBS. decode returns the decoded length, or -1 if the input is no valid COBS
 * (a zero byte inside, a block that runs past the end, an empty input). The output needs
 * n bytes (decode) or n + 1 + n / 254 bytes (encode). */
int16_t proto_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out);
uint8_t proto_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out);

/* Decode one frame, wire bytes without the 0x00 delimiter. The checks run in this order:
 * longer than PROTO_MAX_WIRE, broken COBS, a body shorter than 5 bytes (frame); CRC (crc);
 * unknown type, payload length not that of the type (frame). */
enum proto_result proto_decode(const uint8_t *wire, uint8_t n, proto_frame *out);

/* Encode a frame into wire (room for PROTO_MAX_WIRE + 1 bytes), with its 0x00 delimiter.
 * Returns the number of bytes written, or 0 if the payload is longer than PROTO_MAX_PAYLOAD. */
uint8_t proto_encode(uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t len,
                     uint8_t *wire);

static inline uint16_t proto_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t proto_get_u32(const uint8_t *p)
{
    return (uint32_t)proto_get_u16(p) | ((uint32_t)proto_get_u16(p + 2) << 16);
}
static inline void proto_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}
static inline void proto_put_u32(uint8_t *p, uint32_t v)
{
    proto_put_u16(p, (uint16_t)v);
    proto_put_u16(p + 2, (uint16_t)(v >> 16));
}

#ifdef __cplusplus
}
#endif

#endif
