/* libFuzzer target for the firmware's frame codec (quadarm_leg/proto.c): the input is a byte
 * stream cut at 0x00 into frames, as the firmware's receiver cuts it. Whatever comes in,
 * decoding must not fault (ASan, UBSan) and may only accept a frame that encodes back to
 * exactly its wire bytes. The first bytes also seed a COBS round trip of arbitrary data. */
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#include "proto.h"

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    size_t start = 0;
    for (size_t i = 0; i <= size; i++) {
        if (i < size && data[i])
            continue;
        size_t n = i - start;
        if (n && n <= PROTO_MAX_WIRE) {
            uint8_t wire[PROTO_MAX_WIRE];
            memcpy(wire, data + start, n); /* a copy of exactly n bytes: ASan sees overreads */
            proto_frame f;
            if (proto_decode(wire, (uint8_t)n, &f) == PROTO_OK) {
                uint8_t again[PROTO_MAX_WIRE + 1];
                if (f.len != proto_payload_len(f.type))
                    abort();
                uint8_t m = proto_encode(f.type, f.seq, f.payload, f.len, again);
                if (m != n + 1 || memcmp(again, wire, n) || again[n] != 0)
                    abort();
            }
        }
        start = i + 1;
    }
    /* COBS alone, on up to 64 arbitrary bytes (zeros included) */
    size_t n = size < 64 ? size : 64;
    uint8_t enc[64 + 2], dec[64 + 2];
    uint8_t m = proto_cobs_encode(data, (uint8_t)n, enc);
    if (memchr(enc, 0, m) || m != n + 1)
        abort();
    int16_t d = proto_cobs_decode(enc, m, dec);
    if (d != (int16_t)n || memcmp(dec, data, n))
        abort();
    return 0;
}
