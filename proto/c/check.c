/* Cross-check of vservo_proto.h against the Rust encoder (run by proto/tests/c_header.rs).
 *
 * stdin: two lines of hex, a VelocityCommand frame and a RobotState frame encoded by Rust.
 * stdout: the decoded fields (floats as their IEEE bit patterns), the frames re-encoded by C,
 * and the C encoding of the documented examples (PROTOCOL.md), one item a line. Exit 1 on any
 * failure of the decoder's error checks. */
#include <stdio.h>
#include <stdlib.h>
#include "vservo_proto.h"

static size_t read_hex_line(uint8_t *out, size_t cap) {
    size_t n = 0;
    unsigned v;
    int c;
    while (n < cap && scanf("%2x", &v) == 1) {
        out[n++] = (uint8_t)v;
        c = getchar();
        if (c == '\n' || c == EOF) break;
        ungetc(c, stdin);
    }
    return n;
}

static void print_hex(const char *label, const uint8_t *p, size_t n) {
    printf("%s", label);
    for (size_t i = 0; i < n; i++) printf("%02x", p[i]);
    printf("\n");
}

static unsigned long long bits(double d) { uint64_t u; memcpy(&u, &d, 8); return (unsigned long long)u; }

static int expect(int got, int want, const char *what) {
    if (got != want) { fprintf(stderr, "%s: got %d, want %d\n", what, got, want); return 1; }
    return 0;
}

int main(void) {
    uint8_t cmd_buf[256], state_buf[256], out[256];
    size_t cn = read_hex_line(cmd_buf, sizeof cmd_buf);
    size_t sn = read_hex_line(state_buf, sizeof state_buf);
    vs_command c;
    vs_state s;
    int fails = 0;
    fails += expect(vs_decode_command(cmd_buf, cn, &c), (int)cn, "decode command");
    fails += expect(vs_decode_state(state_buf, sn, &s), (int)sn, "decode state");
    printf("command %llu %llu %llx %llx %llx %llx %u\n", (unsigned long long)c.seq,
           (unsigned long long)c.send_time_us, bits(c.twist.vx), bits(c.twist.vy),
           bits(c.twist.vz), bits(c.twist.wz), (unsigned)c.ttl_ms);
    printf("state %llu %llu %llx %llx %llx %llx %llx %llx %llx %llx %u %llu\n",
           (unsigned long long)s.seq, (unsigned long long)s.time_us, bits(s.pose.x),
           bits(s.pose.y), bits(s.pose.z), bits(s.pose.theta), bits(s.velocity.vx),
           bits(s.velocity.vy), bits(s.velocity.vz), bits(s.velocity.wz), (unsigned)s.mode,
           (unsigned long long)s.last_command_seq);
    print_hex("reencoded-command ", out, vs_encode_command(&c, out, sizeof out));
    print_hex("reencoded-state ", out, vs_encode_state(&s, out, sizeof out));

    vs_command ec = { 42, 1000000, { 0.01, -0.02, 0.005, 0.1 }, 250 };
    vs_state es = { 7, 2500000, { 0.1, -0.05, 0.25, 0.5 }, { 0.01, 0.0, -0.001, 0.02 },
                    VS_MODE_MOVING, 42 };
    print_hex("example-command ", out, vs_encode_command(&ec, out, sizeof out));
    print_hex("example-state ", out, vs_encode_state(&es, out, sizeof out));

    /* Error paths: incomplete, bad CRC, wrong kind, bad magic, bad version. */
    fails += expect(vs_decode_command(cmd_buf, cn - 1, &c), 0, "truncated command");
    fails += expect(vs_decode_command(cmd_buf, 3, &c), 0, "three bytes of magic");
    cmd_buf[20] ^= 1;
    fails += expect(vs_decode_command(cmd_buf, cn, &c), VS_ERR_CRC, "corrupted command");
    cmd_buf[20] ^= 1;
    fails += expect(vs_decode_state(cmd_buf, cn, &s), VS_ERR_KIND, "command read as state");
    cmd_buf[4] = 2;
    fails += expect(vs_decode_command(cmd_buf, cn, &c), VS_ERR_VERSION, "version 2");
    cmd_buf[0] = 'X';
    fails += expect(vs_decode_command(cmd_buf, cn, &c), VS_ERR_MAGIC, "bad magic");
    printf("errors %s\n", fails ? "FAILED" : "ok");
    return fails ? 1 : 0;
}
