/* The leg protocol's frame codec: see proto.h and firmware/PROTOCOL.md. */
#include "proto.h"

#ifdef __AVR__
#include <util/crc16.h>
#endif

uint16_t proto_crc16(uint16_t crc, const uint8_t *data, uint8_t n)
{
    while (n--) {
#ifdef __AVR__
        /* avr-libc's hand-written assembly: about 20 cycles a byte and no table in flash */
        crc = _crc_xmodem_update(crc, *data++);
#else
        crc ^= (uint16_t)(*data++) << 8;
        for (uint8_t bit = 0; bit < 8; bit++)
            crc = (crc & 0x8000) ? (uint16_t)((crc << 1) ^ 0x1021) : (uint16_t)(crc << 1);
#endif
    }
    return crc;
}

int8_t proto_payload_len(uint8_t type)
{
    switch (type) {
    case PROTO_HELLO:
    case PROTO_PING:
    case PROTO_RELAX:
    case PROTO_STATUS_REQ:
    case PROTO_IMU_REQ:
        return 0;
    case PROTO_IMU_SETUP:
        return 3;
    case PROTO_IMU:
        return 19;
    case PROTO_SET_PULSES:
        return 6;
    case PROTO_CONFIGURE:
        return 22;
    case PROTO_SET_BAUD:
        return 4;
    case PROTO_HELLO_REPLY:
        return 9;
    case PROTO_PONG:
        return 4;
    case PROTO_STATUS:
        return 20;
    default:
        return -1;
    }
}

int16_t proto_cobs_decode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t i = 0, o = 0;
    if (n == 0)
        return -1;
    while (i < n) {
        uint8_t code = in[i++];
        if (code == 0 || (uint16_t)i + code - 1 > n)
            return -1;
        for (uint8_t k = 1; k < code; k++) {
            if (in[i] == 0)
                return -1;
            out[o++] = in[i++];
        }
        /* a block shorter than 255 stands for its data and a zero, except at the very end */
        if (code != 0xFF && i < n)
            out[o++] = 0;
    }
    return o;
}

uint8_t proto_cobs_encode(const uint8_t *in, uint8_t n, uint8_t *out)
{
    uint8_t code_at = 0, o = 1, code = 1;
    for (uint8_t i = 0; i < n; i++) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

enum proto_result proto_decode(const uint8_t *wire, uint8_t n, proto_frame *out)
{
    uint8_t body[PROTO_MAX_WIRE];
    if (n > PROTO_MAX_WIRE)
        return PROTO_ERR_FRAME;
    int16_t len = proto_cobs_decode(wire, n, body);
    if (len < PROTO_OVERHEAD)
        return PROTO_ERR_FRAME;
    uint8_t data_len = (uint8_t)(len - 2);
    if (proto_crc16(0xFFFF, body, data_len) != proto_get_u16(body + data_len))
        return PROTO_ERR_CRC;
    int8_t want = proto_payload_len(body[0]);
    if (want < 0 || want != data_len - 3)
        return PROTO_ERR_FRAME;
    out->type = body[0];
    out->seq = proto_get_u16(body + 1);
    out->len = (uint8_t)want;
    for (uint8_t k = 0; k < out->len; k++)
        out->payload[k] = body[3 + k];
    return PROTO_OK;
}

uint8_t proto_encode(uint8_t type, uint16_t seq, const uint8_t *payload, uint8_t len,
                     uint8_t *wire)
{
    uint8_t body[PROTO_MAX_BODY];
    if (len > PROTO_MAX_PAYLOAD)
        return 0;
    body[0] = type;
    proto_put_u16(body + 1, seq);
    for (uint8_t k = 0; k < len; k++)
        body[3 + k] = payload[k];
    proto_put_u16(body + 3 + len, proto_crc16(0xFFFF, body, (uint8_t)(3 + len)));
    uint8_t n = proto_cobs_encode(body, (uint8_t)(len + PROTO_OVERHEAD), wire);
    wire[n] = 0;
    return (uint8_t)(n + 1);
}
