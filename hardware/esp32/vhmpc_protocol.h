/* vhmpc protocol version 1 (hardware/PROTOCOL.md): packets, HMAC-SHA256 tags, replay
 * window, command clamping and the motor watchdog. Plain C99, no Arduino calls, so the
 * test suite compiles it with the host compiler (tests/test_deploy.py). */
#ifndef VHMPC_PROTOCOL_H
#define VHMPC_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#define VHMPC_TAG_BYTES 16
#define VHMPC_KEY_BYTES 32
#define VHMPC_CMD_BYTES 48
#define VHMPC_TEL_BYTES 68
#define VHMPC_WINDOW 64

#define VHMPC_FLAG_ESTOP 1u
#define VHMPC_FLAG_HOLD 2u
#define VHMPC_STATUS_WATCHDOG 1u
#define VHMPC_STATUS_ESTOP 2u
#define VHMPC_STATUS_CLAMPED 4u

typedef enum {
  VHMPC_OK = 0,
  VHMPC_SHORT,
  VHMPC_OVERSIZED,
  VHMPC_MALFORMED,
  VHMPC_FORGED,
  VHMPC_REPLAYED,
  VHMPC_NUM_RESULTS
} vhmpc_result;

typedef struct {
  uint64_t seq, time_us;
  float v, omega;
  uint32_t flags;
} vhmpc_command;

typedef struct {
  uint64_t seq, time_us;
  float x, y, theta, v, omega;
  uint32_t status;
  uint64_t cmd_seq;
} vhmpc_telemetry;

typedef struct {
  int64_t highest; /* -1: nothing seen */
  uint64_t bits;   /* bit i: highest - i seen */
} vhmpc_window;

typedef struct {
  float v_min, v_max, omega_min, omega_max;
  uint32_t watchdog_ms; /* default 300 */
} vhmpc_limits;

/* The robot side's state: what the motors get, and why. */
typedef struct {
  vhmpc_window window;
  vhmpc_limits limits;
  float v, omega;           /* command applied to the motors */
  uint32_t status;          /* VHMPC_STATUS_* bits */
  uint64_t last_cmd_seq;
  uint32_t last_valid_ms;   /* time of the last valid command */
  int has_command;
  uint32_t dropped[VHMPC_NUM_RESULTS];
} vhmpc_robot;

void vhmpc_hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t len, uint8_t out[32]);
size_t vhmpc_encode_command(const uint8_t key[VHMPC_KEY_BYTES], const vhmpc_command *c, uint8_t out[VHMPC_CMD_BYTES]);
size_t vhmpc_encode_telemetry(const uint8_t key[VHMPC_KEY_BYTES], const vhmpc_telemetry *t,
                              uint8_t out[VHMPC_TEL_BYTES]);
vhmpc_result vhmpc_decode_command(const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data, size_t len,
                                  vhmpc_command *out);
vhmpc_result vhmpc_decode_telemetry(const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data, size_t len,
                                    vhmpc_telemetry *out);
int vhmpc_window_accept(vhmpc_window *w, uint64_t seq);

void vhmpc_robot_init(vhmpc_robot *r, const vhmpc_limits *limits);
/* A datagram arrived at now_ms: verify, de-duplicate, clamp, apply. Returns why it was dropped. */
vhmpc_result vhmpc_robot_receive(vhmpc_robot *r, const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data,
                                 size_t len, uint32_t now_ms);
/* Called every control tick: zeroes the motors when no valid command came within the watchdog. */
void vhmpc_robot_tick(vhmpc_robot *r, uint32_t now_ms);

#endif
