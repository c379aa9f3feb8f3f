/* Host test of the firmware's protocol code against the golden vectors written by
 * vhmpc_jax.deploy.golden (the Python implementation is tested against the same file).
 *
 *   cc -std=c99 -O1 -o host_test host_test.c vhmpc_protocol.c -lm && ./host_test golden_vectors.txt
 *
 * Prints "ok <checks>" and exits 0, or names the first failing line and exits 1. */
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "vhmpc_protocol.h"

static int checks = 0;

#define CHECK(cond, ...)                        \
  do {                                          \
    checks++;                                   \
    if (!(cond)) {                              \
      fprintf(stderr, "FAIL: " __VA_ARGS__);    \
      fprintf(stderr, "\n");                    \
      exit(1);                                  \
    }                                           \
  } while (0)

static size_t unhex(const char *s, uint8_t *out, size_t cap) {
  size_t n = strlen(s) / 2;
  if (n > cap) n = cap;
  for (size_t i = 0; i < n; i++) {
    unsigned v;
    sscanf(s + 2 * i, "%2x", &v);
    out[i] = (uint8_t)v;
  }
  return n;
}

static float bits(unsigned long b) {
  uint32_t v = (uint32_t)b;
  float f;
  memcpy(&f, &v, 4);
  return f;
}

static const char *names[] = {"ok", "short", "oversized", "malformed", "forged", "replayed"};

static void behaviour(const uint8_t *key) {
  vhmpc_limits lim = {-0.1f, 0.1f, -1.5f, 1.5f, 300};
  vhmpc_robot r;
  uint8_t p[VHMPC_CMD_BYTES];
  vhmpc_robot_init(&r, &lim);
  vhmpc_robot_tick(&r, 0);
  CHECK(r.v == 0.0f && (r.status & VHMPC_STATUS_WATCHDOG), "motors off before the first command");
  vhmpc_command c = {1000, 0, 0.5f, -3.0f, 0};
  vhmpc_encode_command(key, &c, p);
  CHECK(vhmpc_robot_receive(&r, key, p, sizeof p, 10) == VHMPC_OK, "valid command accepted");
  CHECK(r.v == 0.1f && r.omega == -1.5f && (r.status & VHMPC_STATUS_CLAMPED), "command clamped");
  CHECK(vhmpc_robot_receive(&r, key, p, sizeof p, 20) == VHMPC_REPLAYED, "replay rejected");
  CHECK(r.dropped[VHMPC_REPLAYED] == 1, "replay counted");
  vhmpc_robot_tick(&r, 300);
  CHECK(r.v == 0.1f, "still driving within the watchdog");
  vhmpc_robot_tick(&r, 311);
  CHECK(r.v == 0.0f && r.omega == 0.0f && (r.status & VHMPC_STATUS_WATCHDOG), "watchdog zeroes the motors");
  c.seq = 1001, c.v = 0.05f, c.omega = 0.0f;
  vhmpc_encode_command(key, &c, p);
  vhmpc_robot_receive(&r, key, p, sizeof p, 400);
  CHECK(r.v == 0.05f && !(r.status & VHMPC_STATUS_WATCHDOG), "a new command drives again");
  p[21] ^= 0x40;
  CHECK(vhmpc_robot_receive(&r, key, p, sizeof p, 401) == VHMPC_FORGED, "tampered command rejected");
  CHECK(r.v == 0.05f, "a forged command changes nothing");
  c.seq = 1002, c.flags = VHMPC_FLAG_ESTOP;
  vhmpc_encode_command(key, &c, p);
  vhmpc_robot_receive(&r, key, p, sizeof p, 402);
  CHECK(r.v == 0.0f && (r.status & VHMPC_STATUS_ESTOP), "e-stop stops at once");
  c.seq = 1003, c.flags = 0, c.v = 0.08f;
  vhmpc_encode_command(key, &c, p);
  vhmpc_robot_receive(&r, key, p, sizeof p, 403);
  CHECK(r.v == 0.0f, "e-stop is latched");
  /* replay window: out of order within 64 accepted once, older rejected */
  vhmpc_window w = {-1, 0};
  CHECK(vhmpc_window_accept(&w, 100) && vhmpc_window_accept(&w, 98) && !vhmpc_window_accept(&w, 98),
        "window: out of order once");
  CHECK(vhmpc_window_accept(&w, 200) && !vhmpc_window_accept(&w, 136) && vhmpc_window_accept(&w, 137),
        "window: 64 behind the highest");
}

int main(int argc, char **argv) {
  if (argc != 2) {
    fprintf(stderr, "usage: %s golden_vectors.txt\n", argv[0]);
    return 2;
  }
  FILE *f = fopen(argv[1], "r");
  if (!f) {
    perror(argv[1]);
    return 2;
  }
  char line[1024], kind[32], hex[512], expect[32], what[32];
  uint8_t key[VHMPC_KEY_BYTES] = {0}, pkt[256], out[256];
  int have_key = 0, lineno = 0;
  while (fgets(line, sizeof line, f)) {
    lineno++;
    if (line[0] == '#' || line[0] == '\n') continue;
    sscanf(line, "%31s", kind);
    if (strcmp(kind, "key") == 0) {
      sscanf(line, "%*s %511s", hex);
      unhex(hex, key, sizeof key);
      have_key = 1;
    } else if (strcmp(kind, "command") == 0) {
      unsigned long long seq, t;
      unsigned long vb, wb, flags;
      sscanf(line, "%*s %llu %llu %lx %lx %lu %511s", &seq, &t, &vb, &wb, &flags, hex);
      size_t n = unhex(hex, pkt, sizeof pkt);
      vhmpc_command c = {seq, t, bits(vb), bits(wb), (uint32_t)flags}, d;
      vhmpc_encode_command(key, &c, out);
      CHECK(n == VHMPC_CMD_BYTES && memcmp(out, pkt, n) == 0, "line %d: command encodes to the vector", lineno);
      CHECK(vhmpc_decode_command(key, pkt, n, &d) == VHMPC_OK && d.seq == c.seq && d.time_us == c.time_us &&
                d.v == c.v && d.omega == c.omega && d.flags == c.flags,
            "line %d: command decodes", lineno);
    } else if (strcmp(kind, "telemetry") == 0) {
      unsigned long long seq, t, cs;
      unsigned long xb, yb, hb, vb, wb, st;
      sscanf(line, "%*s %llu %llu %lx %lx %lx %lx %lx %lu %llu %511s", &seq, &t, &xb, &yb, &hb, &vb, &wb, &st,
             &cs, hex);
      size_t n = unhex(hex, pkt, sizeof pkt);
      vhmpc_telemetry tm = {seq, t, bits(xb), bits(yb), bits(hb), bits(vb), bits(wb), (uint32_t)st, cs}, d;
      vhmpc_encode_telemetry(key, &tm, out);
      CHECK(n == VHMPC_TEL_BYTES && memcmp(out, pkt, n) == 0, "line %d: telemetry encodes to the vector", lineno);
      CHECK(vhmpc_decode_telemetry(key, pkt, n, &d) == VHMPC_OK && d.seq == tm.seq && d.x == tm.x &&
                d.theta == tm.theta && d.cmd_seq == tm.cmd_seq && d.status == tm.status,
            "line %d: telemetry decodes", lineno);
    } else if (strcmp(kind, "reject") == 0) {
      hex[0] = 0;
      sscanf(line, "%*s %31s %31s %511s", what, expect, hex);
      size_t n = strcmp(hex, "-") == 0 ? 0 : unhex(hex, pkt, sizeof pkt);
      vhmpc_command c;
      vhmpc_telemetry t;
      vhmpc_result r = strcmp(what, "command") == 0 ? vhmpc_decode_command(key, pkt, n, &c)
                                                     : vhmpc_decode_telemetry(key, pkt, n, &t);
      CHECK(strcmp(names[r], expect) == 0, "line %d: expected %s, got %s", lineno, expect, names[r]);
    }
  }
  fclose(f);
  CHECK(have_key, "the vectors name a key");
  behaviour(key);
  printf("ok %d\n", checks);
  return 0;
}
