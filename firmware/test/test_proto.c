/* Host test of the firmware's frame codec (quadarm_leg/proto.c).
 *
 *   test_proto VECTORS.txt     every line of the shared vectors, byte for byte (PROTOCOL.md)
 *   test_proto --random N      N random frames: round trips, and mutations that must never be
 *                              accepted as a different frame
 * Exit 0 when all pass; each failure is a line on stderr. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "proto.h"

static int failures;

#define FAIL(...)                                                                                  \
    do {                                                                                           \
        fprintf(stderr, __VA_ARGS__);                                                              \
        fputc('\n', stderr);                                                                       \
        failures++;                                                                                \
    } while (0)

/* ---- field layouts, as PROTOCOL.md's tables give them --------------------------------------- */
typedef struct field {
    const char *name;
    int size, count; /* a negative size: a signed integer of -size bytes */
} field;

static const field *fields_of(int type)
{
    static const field none[] = {{0, 0, 0}};
    static const field set_pulses[] = {{"pulse_us", 2, 3}, {0, 0, 0}};
    static const field configure[] = {{"min_us", 2, 3}, {"max_us", 2, 3}, {"slew_us_s", 2, 3},
                                      {"hold_ms", 2, 1}, {"relax_ms", 2, 1}, {0, 0, 0}};
    static const field set_baud[] = {{"baud", 4, 1}, {0, 0, 0}};
    static const field hello_reply[] = {{"protocol", 1, 1}, {"fw_major", 1, 1}, {"fw_minor", 1, 1},
                                        {"fw_patch", 1, 1}, {"n_servos", 1, 1}, {"pins", 1, 3},
                                        {"f_cpu_mhz", 1, 1}, {0, 0, 0}};
    static const field pong[] = {{"uptime_ms", 4, 1}, {0, 0, 0}};
    static const field status[] = {{"pulse_us", 2, 3}, {"flags", 1, 1}, {"last_error", 1, 1},
                                   {"crc_errors", 2, 1}, {"frame_errors", 2, 1},
                                   {"rx_overruns", 2, 1}, {"rejected", 2, 1}, {"uptime_ms", 4, 1},
                                   {0, 0, 0}};
    static const field imu_setup[] = {{"address", 1, 1}, {"rate_hz", 2, 1}, {0, 0, 0}};
    static const field imu[] = {{"accel", -2, 3}, {"gyro", -2, 3}, {"t_ms", 4, 1}, {"count", 2, 1},
                                {"state", 1, 1}, {0, 0, 0}};
    switch (type) {
    case PROTO_IMU_SETUP: return imu_setup;
    case PROTO_IMU: return imu;
    case PROTO_SET_PULSES: return set_pulses;
    case PROTO_CONFIGURE: return configure;
    case PROTO_SET_BAUD: return set_baud;
    case PROTO_HELLO_REPLY: return hello_reply;
    case PROTO_PONG: return pong;
    case PROTO_STATUS: return status;
    default: return none;
    }
}

/* the payload written as FIELDS of the vector file: name=v or name=a/b/c, comma-separated */
static void format_fields(int type, const uint8_t *p, int len, char *out, size_t room)
{
    const field *f = fields_of(type);
    int at = 0;
    size_t n = 0;
    out[0] = 0;
    if (!f->name) {
        snprintf(out, room, "-");
        return;
    }
    for (; f->name; f++) {
        n += (size_t)snprintf(out + n, room - n, "%s%s=", n ? "," : "", f->name);
        int size = f->size < 0 ? -f->size : f->size;
        for (int k = 0; k < f->count; k++) {
            unsigned long v = 0;
            for (int b = size - 1; b >= 0; b--)
                v = (v << 8) | (at + b < len ? p[at + b] : 0);
            at += size;
            if (f->size < 0) {
                long sv = v >= (1UL << (8 * size - 1)) ? (long)v - (long)(1UL << (8 * size)) : (long)v;
                n += (size_t)snprintf(out + n, room - n, "%s%ld", k ? "/" : "", sv);
            } else {
                n += (size_t)snprintf(out + n, room - n, "%s%lu", k ? "/" : "", v);
            }
        }
    }
    if (at != len)
        snprintf(out, room, "<the table has %d bytes, the type %d>", at, len);
}

static int unhex(const char *s, uint8_t *out, int room)
{
    int n = 0;
    if (!strcmp(s, "-"))
        return 0;
    for (; s[0] && s[1]; s += 2) {
        unsigned v;
        if (n == room || sscanf(s, "%2x", &v) != 1)
            return -1;
        out[n++] = (uint8_t)v;
    }
    return s[0] ? -1 : n;
}

/* split WIRE_HEX into the bytes before its single 0x00 delimiter */
static int wire_body(const char *name, const char *hex, uint8_t *wire, int room)
{
    int n = unhex(hex, wire, room);
    if (n < 1 || wire[n - 1] != 0) {
        FAIL("%s: WIRE_HEX %s does not end with the 00 delimiter", name, hex);
        return -1;
    }
    for (int i = 0; i < n - 1; i++)
        if (!wire[i]) {
            FAIL("%s: WIRE_HEX has a 00 before its end", name);
            return -1;
        }
    return n - 1;
}

static void check_ok(const char *name, const char *hex, const char *type_hex, const char *seq_s,
                     const char *payload_hex, const char *fields)
{
    uint8_t wire[128], payload[64], again[PROTO_MAX_WIRE + 1];
    int n = wire_body(name, hex, wire, sizeof wire);
    int plen = unhex(payload_hex, payload, sizeof payload);
    unsigned type = (unsigned)strtoul(type_hex, NULL, 16);
    unsigned long seq = strtoul(seq_s, NULL, 10);
    if (n < 0 || plen < 0) {
        FAIL("%s: unreadable line", name);
        return;
    }
    proto_frame f;
    enum proto_result r = proto_decode(wire, (uint8_t)n, &f);
    if (r != PROTO_OK) {
        FAIL("%s: decoding gave error %d, the vector says ok", name, r);
        return;
    }
    if (f.type != type || f.seq != seq || f.len != plen || memcmp(f.payload, payload, (size_t)plen))
        FAIL("%s: decoded type %02x seq %u len %u, the vector says %02x %lu %d", name, f.type, f.seq,
             f.len, type, seq, plen);
    uint8_t m = proto_encode((uint8_t)type, (uint16_t)seq, payload, (uint8_t)plen, again);
    if (m != n + 1 || memcmp(again, wire, (size_t)m)) {
        fprintf(stderr, "%s: encoding gave ", name);
        for (int i = 0; i < m; i++)
            fprintf(stderr, "%02x", again[i]);
        FAIL(", the vector says %s", hex);
    }
    char got[512];
    format_fields((int)type, payload, plen, got, sizeof got);
    if (strcmp(got, fields))
        FAIL("%s: the payload reads %s with PROTOCOL.md's layout, the vector says %s", name, got, fields);
}

static void check_bad(const char *name, const char *hex, const char *reason)
{
    uint8_t wire[128];
    int n = wire_body(name, hex, wire, sizeof wire);
    if (n < 0)
        return;
    proto_frame f;
    enum proto_result want = !strcmp(reason, "crc") ? PROTO_ERR_CRC : PROTO_ERR_FRAME;
    if (strcmp(reason, "crc") && strcmp(reason, "frame")) {
        FAIL("%s: REASON %s is neither crc nor frame", name, reason);
        return;
    }
    /* a frame too long for the firmware's receiver is cut off there; decode sees its length */
    enum proto_result r = n > 255 ? PROTO_ERR_FRAME : proto_decode(wire, (uint8_t)n, &f);
    if (r != want)
        FAIL("%s: decoding gave %d (0 ok, 1 crc, 2 frame), the vector says %s", name, r, reason);
}

static int run_vectors(const char *path)
{
    FILE *fp = fopen(path, "r");
    if (!fp) {
        fprintf(stderr, "cannot read %s\n", path);
        return 2;
    }
    char line[2048];
    int ok = 0, bad = 0, lineno = 0;
    while (fgets(line, sizeof line, fp)) {
        lineno++;
        line[strcspn(line, "\r\n")] = 0;
        if (!line[0] || line[0] == '#')
            continue;
        char *tok[8];
        int nt = 0;
        for (char *t = strtok(line, " "); t && nt < 8; t = strtok(NULL, " "))
            tok[nt++] = t;
        if (nt == 7 && !strcmp(tok[0], "ok")) {
            check_ok(tok[1], tok[2], tok[3], tok[4], tok[5], tok[6]);
            ok++;
        } else if (nt == 4 && !strcmp(tok[0], "bad")) {
            check_bad(tok[1], tok[2], tok[3]);
            bad++;
        } else {
            FAIL("%s:%d: neither an ok line of 7 fields nor a bad line of 4", path, lineno);
        }
    }
    fclose(fp);
    if (ok < 1 || bad < 1)
        FAIL("%s: %d ok and %d bad vectors: expected some of both", path, ok, bad);
    printf("vectors: %d ok, %d bad, %d failures\n", ok, bad, failures);
    return failures ? 1 : 0;
}

/* ---- random ----------------------------------------------------------------------------------- */
static uint32_t rng = 12345;
static uint32_t rnd(void)
{
    rng ^= rng << 13;
    rng ^= rng >> 17;
    rng ^= rng << 5;
    return rng;
}

static const uint8_t types[] = {0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07, 0x08, 0x09, 0x81, 0x82, 0x83, 0x84};

static int run_random(long count)
{
    long accepted_mutants = 0;
    for (long i = 0; i < count && failures < 20; i++) {
        uint8_t type = types[rnd() % sizeof types], payload[PROTO_MAX_PAYLOAD];
        uint16_t seq = (uint16_t)rnd();
        uint8_t len = (uint8_t)proto_payload_len(type);
        for (int k = 0; k < len; k++) /* zeros often: they are what COBS is about */
            payload[k] = rnd() % 4 ? (uint8_t)rnd() : 0;
        uint8_t wire[PROTO_MAX_WIRE + 1];
        uint8_t n = proto_encode(type, seq, payload, len, wire);
        proto_frame f;
        if (n < 2 || n > PROTO_MAX_WIRE + 1 || memchr(wire, 0, n - 1) || wire[n - 1]) {
            FAIL("random %ld: type %02x encoded into %u bytes with a misplaced 00", i, type, n);
            continue;
        }
        if (proto_decode(wire, n - 1, &f) != PROTO_OK || f.type != type || f.seq != seq ||
            f.len != len || memcmp(f.payload, payload, len))
            FAIL("random %ld: type %02x seq %u did not survive encode + decode", i, type, seq);
        /* mutate: flip a bit, drop, insert or replace a byte; the result must be refused, or be
         * the exact encoding of what it decodes to (COBS and CRC leave no other way in) */
        uint8_t m[PROTO_MAX_WIRE + 8];
        int mn = n - 1;
        memcpy(m, wire, (size_t)mn);
        int pos = (int)(rnd() % (uint32_t)mn);
        switch (rnd() % 4) {
        case 0: m[pos] ^= (uint8_t)(1u << (rnd() % 8)); break;
        case 1: memmove(m + pos, m + pos + 1, (size_t)(mn - pos - 1)); mn--; break;
        case 2: memmove(m + pos + 1, m + pos, (size_t)(mn - pos)); m[pos] = (uint8_t)rnd(); mn++; break;
        default: m[pos] = (uint8_t)rnd(); break;
        }
        if (proto_decode(m, (uint8_t)mn, &f) == PROTO_OK) {
            uint8_t again[PROTO_MAX_WIRE + 1];
            uint8_t an = proto_encode(f.type, f.seq, f.payload, f.len, again);
            if (an != mn + 1 || memcmp(again, m, (size_t)mn))
                FAIL("random %ld: a mutant decoded to a frame that does not encode back to it", i);
            if (an == n && !memcmp(again, wire, n))
                continue; /* the mutation changed nothing */
            accepted_mutants++;
        }
    }
    /* a 16-bit CRC lets about 1 in 65536 corrupted frames through */
    if (accepted_mutants > count / 20000 + 2)
        FAIL("random: %ld of %ld mutated frames were accepted, far more than the CRC allows",
             accepted_mutants, count);
    printf("random: %ld frames, %ld mutants accepted, %d failures\n", count, accepted_mutants, failures);
    return failures ? 1 : 0;
}

int main(int argc, char **argv)
{
    const uint8_t check[] = "123456789";
    if (proto_crc16(0xFFFF, check, 9) != 0x29B1) {
        fprintf(stderr, "CRC-16/CCITT-FALSE of \"123456789\" is %04x, not 29b1\n",
                proto_crc16(0xFFFF, check, 9));
        return 1;
    }
    if (argc == 3 && !strcmp(argv[1], "--random"))
        return run_random(atol(argv[2]));
    if (argc == 2)
        return run_vectors(argv[1]);
    fprintf(stderr, "usage: test_proto VECTORS.txt | test_proto --random N\n");
    return 2;
}
