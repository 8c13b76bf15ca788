/*
 * vservo_proto.h - the robot side of the vservo link in C99 (see ../PROTOCOL.md).
 *
 * Header-only: encodes and decodes the VelocityCommand (kind 3) and RobotState (kind 4) frames,
 * and reads any frame's header, for an RTLinux/embedded robot PC. No allocation, no I/O, no
 * dependency beyond <stdint.h>, <stddef.h> and <string.h>. Checked byte for byte against the Rust
 * encoder by proto/tests/c_header.rs.
 *
 * Decoders return the frame length (> 0) on success, 0 when more bytes are needed, and a negative
 * VS_ERR_* code when the bytes can never be a valid frame (close the connection then).
 */
#ifndef VSERVO_PROTO_H
#define VSERVO_PROTO_H

#include <stddef.h>
#include <stdint.h>
#include <string.h>

#define VS_VERSION 1u
#define VS_HEADER_LEN 16u
#define VS_KIND_HELLO 1u
#define VS_KIND_REJECT 2u
#define VS_KIND_COMMAND 3u
#define VS_KIND_STATE 4u
#define VS_KIND_FRAME 5u
#define VS_KIND_STOP 6u
#define VS_KIND_HEARTBEAT 7u
#define VS_KIND_FAULT 8u
#define VS_COMMAND_PAYLOAD 52u
#define VS_STATE_PAYLOAD 92u

#define VS_ERR_MAGIC (-1)
#define VS_ERR_VERSION (-2)
#define VS_ERR_KIND (-3)   /* a known kind, but not the one asked for, or an unknown one */
#define VS_ERR_LENGTH (-4) /* payload length wrong for the kind, or over the maximum */
#define VS_ERR_CRC (-5)
#define VS_ERR_VALUE (-6)  /* a field out of range (enum value) */

enum vs_mode { VS_MODE_IDLE = 0, VS_MODE_MOVING = 1, VS_MODE_WATCHDOG_STOP = 2,
               VS_MODE_STOPPED = 3, VS_MODE_FAULT = 4 };

typedef struct { double vx, vy, vz, wz; } vs_twist;            /* m/s, rad/s */
typedef struct { double x, y, z, theta; } vs_pose;              /* m, rad */
typedef struct {
    uint64_t seq;
    uint64_t send_time_us;
    vs_twist twist;
    uint32_t ttl_ms;
} vs_command;
typedef struct {
    uint64_t seq;
    uint64_t time_us;
    vs_pose pose;
    vs_twist velocity;
    uint32_t mode; /* enum vs_mode */
    uint64_t last_command_seq;
} vs_state;
typedef struct {
    uint16_t version, kind;
    uint32_t len, crc;
} vs_header;

/* CRC-32 (IEEE, reflected, as zlib's crc32). Start with crc = 0. */
static inline uint32_t vs_crc32(uint32_t crc, const uint8_t *p, size_t n) {
    crc = ~crc;
    while (n--) {
        crc ^= *p++;
        for (int k = 0; k < 8; k++) crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return ~crc;
}

static inline void vs_put_u16(uint8_t *p, uint16_t v) { p[0] = (uint8_t)v; p[1] = (uint8_t)(v >> 8); }
static inline void vs_put_u32(uint8_t *p, uint32_t v) {
    for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void vs_put_u64(uint8_t *p, uint64_t v) {
    for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static inline void vs_put_f64(uint8_t *p, double v) { uint64_t u; memcpy(&u, &v, 8); vs_put_u64(p, u); }
static inline uint16_t vs_get_u16(const uint8_t *p) { return (uint16_t)(p[0] | (p[1] << 8)); }
static inline uint32_t vs_get_u32(const uint8_t *p) {
    uint32_t v = 0;
    for (int i = 3; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static inline uint64_t vs_get_u64(const uint8_t *p) {
    uint64_t v = 0;
    for (int i = 7; i >= 0; i--) v = (v << 8) | p[i];
    return v;
}
static inline double vs_get_f64(const uint8_t *p) { uint64_t u = vs_get_u64(p); double v; memcpy(&v, &u, 8); return v; }

/* Writes magic, version, kind, length and the CRC over header and the payload already at out+16. */
static inline void vs_finish_frame(uint8_t *out, uint16_t kind, uint32_t len) {
    memcpy(out, "VSRV", 4);
    vs_put_u16(out + 4, VS_VERSION);
    vs_put_u16(out + 6, kind);
    vs_put_u32(out + 8, len);
    uint32_t crc = vs_crc32(0, out, 12);
    crc = vs_crc32(crc, out + VS_HEADER_LEN, len);
    vs_put_u32(out + 12, crc);
}

/* Reads and checks a header (magic, version, kind known, len <= max_payload).
 * Returns VS_HEADER_LEN, 0 if fewer bytes are there (and those are a valid start), or VS_ERR_*. */
static inline int vs_peek_header(const uint8_t *buf, size_t n, uint32_t max_payload, vs_header *h) {
    size_t m = n < 4 ? n : 4;
    if (memcmp(buf, "VSRV", m) != 0) return VS_ERR_MAGIC;
    if (n < VS_HEADER_LEN) return 0;
    h->version = vs_get_u16(buf + 4);
    h->kind = vs_get_u16(buf + 6);
    h->len = vs_get_u32(buf + 8);
    h->crc = vs_get_u32(buf + 12);
    if (h->version != VS_VERSION) return VS_ERR_VERSION;
    if (h->kind < VS_KIND_HELLO || h->kind > VS_KIND_FAULT) return VS_ERR_KIND;
    if (h->len > max_payload) return VS_ERR_LENGTH;
    return (int)VS_HEADER_LEN;
}

/* Checks a whole frame of the given kind and payload length; returns the frame length, 0 or VS_ERR_*. */
static inline int vs_check_frame(const uint8_t *buf, size_t n, uint16_t kind, uint32_t len) {
    vs_header h;
    int r = vs_peek_header(buf, n, UINT32_MAX, &h);
    if (r <= 0) return r;
    if (h.kind != kind) return VS_ERR_KIND;
    if (h.len != len) return VS_ERR_LENGTH;
    if (n < VS_HEADER_LEN + len) return 0;
    uint32_t crc = vs_crc32(vs_crc32(0, buf, 12), buf + VS_HEADER_LEN, len);
    if (crc != h.crc) return VS_ERR_CRC;
    return (int)(VS_HEADER_LEN + len);
}

/* Encodes a VelocityCommand frame into out (cap >= 68 bytes). Returns its length or 0. */
static inline size_t vs_encode_command(const vs_command *c, uint8_t *out, size_t cap) {
    if (cap < VS_HEADER_LEN + VS_COMMAND_PAYLOAD) return 0;
    uint8_t *p = out + VS_HEADER_LEN;
    vs_put_u64(p, c->seq);
    vs_put_u64(p + 8, c->send_time_us);
    vs_put_f64(p + 16, c->twist.vx);
    vs_put_f64(p + 24, c->twist.vy);
    vs_put_f64(p + 32, c->twist.vz);
    vs_put_f64(p + 40, c->twist.wz);
    vs_put_u32(p + 48, c->ttl_ms);
    vs_finish_frame(out, VS_KIND_COMMAND, VS_COMMAND_PAYLOAD);
    return VS_HEADER_LEN + VS_COMMAND_PAYLOAD;
}

/* Decodes a VelocityCommand frame at the start of buf. */
static inline int vs_decode_command(const uint8_t *buf, size_t n, vs_command *c) {
    int r = vs_check_frame(buf, n, VS_KIND_COMMAND, VS_COMMAND_PAYLOAD);
    if (r <= 0) return r;
    const uint8_t *p = buf + VS_HEADER_LEN;
    c->seq = vs_get_u64(p);
    c->send_time_us = vs_get_u64(p + 8);
    c->twist.vx = vs_get_f64(p + 16);
    c->twist.vy = vs_get_f64(p + 24);
    c->twist.vz = vs_get_f64(p + 32);
    c->twist.wz = vs_get_f64(p + 40);
    c->ttl_ms = vs_get_u32(p + 48);
    return r;
}

/* Encodes a RobotState frame into out (cap >= 108 bytes). Returns its length or 0. */
static inline size_t vs_encode_state(const vs_state *s, uint8_t *out, size_t cap) {
    if (cap < VS_HEADER_LEN + VS_STATE_PAYLOAD) return 0;
    uint8_t *p = out + VS_HEADER_LEN;
    vs_put_u64(p, s->seq);
    vs_put_u64(p + 8, s->time_us);
    vs_put_f64(p + 16, s->pose.x);
    vs_put_f64(p + 24, s->pose.y);
    vs_put_f64(p + 32, s->pose.z);
    vs_put_f64(p + 40, s->pose.theta);
    vs_put_f64(p + 48, s->velocity.vx);
    vs_put_f64(p + 56, s->velocity.vy);
    vs_put_f64(p + 64, s->velocity.vz);
    vs_put_f64(p + 72, s->velocity.wz);
    vs_put_u32(p + 80, s->mode);
    vs_put_u64(p + 84, s->last_command_seq);
    vs_finish_frame(out, VS_KIND_STATE, VS_STATE_PAYLOAD);
    return VS_HEADER_LEN + VS_STATE_PAYLOAD;
}

/* Decodes a RobotState frame at the start of buf. */
static inline int vs_decode_state(const uint8_t *buf, size_t n, vs_state *s) {
    int r = vs_check_frame(buf, n, VS_KIND_STATE, VS_STATE_PAYLOAD);
    if (r <= 0) return r;
    const uint8_t *p = buf + VS_HEADER_LEN;
    s->seq = vs_get_u64(p);
    s->time_us = vs_get_u64(p + 8);
    s->pose.x = vs_get_f64(p + 16);
    s->pose.y = vs_get_f64(p + 24);
    s->pose.z = vs_get_f64(p + 32);
    s->pose.theta = vs_get_f64(p + 40);
    s->velocity.vx = vs_get_f64(p + 48);
    s->velocity.vy = vs_get_f64(p + 56);
    s->velocity.vz = vs_get_f64(p + 64);
    s->velocity.wz = vs_get_f64(p + 72);
    s->mode = vs_get_u32(p + 80);
    if (s->mode > VS_MODE_FAULT) return VS_ERR_VALUE;
    s->last_command_seq = vs_get_u64(p + 84);
    return r;
}

#endif /* VSERVO_PROTO_H */
