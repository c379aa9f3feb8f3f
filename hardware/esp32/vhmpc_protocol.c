/* vhmpc protocol version 1: see vhmpc_protocol.h and hardware/PROTOCOL.md. */
#include "vhmpc_protocol.h"

#include <math.h>
#include <string.h>

/* ---------------------------------------------------------------- SHA-256 (FIPS 180-4) */

typedef struct {
  uint32_t h[8];
  uint8_t buf[64];
  uint64_t bytes;
  size_t fill;
} sha256_ctx;

static const uint32_t K[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2};

#define ROR(x, n) (((x) >> (n)) | ((x) << (32 - (n))))

static void sha256_block(sha256_ctx *c, const uint8_t *p) {
  uint32_t w[64], a, b, d, e, f, g, h, cc, t1, t2;
  for (int i = 0; i < 16; i++)
    w[i] = (uint32_t)p[4 * i] << 24 | (uint32_t)p[4 * i + 1] << 16 | (uint32_t)p[4 * i + 2] << 8 | p[4 * i + 3];
  for (int i = 16; i < 64; i++) {
    uint32_t s0 = ROR(w[i - 15], 7) ^ ROR(w[i - 15], 18) ^ (w[i - 15] >> 3);
    uint32_t s1 = ROR(w[i - 2], 17) ^ ROR(w[i - 2], 19) ^ (w[i - 2] >> 10);
    w[i] = w[i - 16] + s0 + w[i - 7] + s1;
  }
  a = c->h[0], b = c->h[1], cc = c->h[2], d = c->h[3], e = c->h[4], f = c->h[5], g = c->h[6], h = c->h[7];
  for (int i = 0; i < 64; i++) {
    t1 = h + (ROR(e, 6) ^ ROR(e, 11) ^ ROR(e, 25)) + ((e & f) ^ (~e & g)) + K[i] + w[i];
    t2 = (ROR(a, 2) ^ ROR(a, 13) ^ ROR(a, 22)) + ((a & b) ^ (a & cc) ^ (b & cc));
    h = g, g = f, f = e, e = d + t1, d = cc, cc = b, b = a, a = t1 + t2;
  }
  c->h[0] += a, c->h[1] += b, c->h[2] += cc, c->h[3] += d, c->h[4] += e, c->h[5] += f, c->h[6] += g,
      c->h[7] += h;
}

static void sha256_init(sha256_ctx *c) {
  static const uint32_t h0[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a,
                                 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  memcpy(c->h, h0, sizeof h0);
  c->bytes = 0;
  c->fill = 0;
}

static void sha256_update(sha256_ctx *c, const uint8_t *p, size_t n) {
  c->bytes += n;
  while (n > 0) {
    size_t take = 64 - c->fill < n ? 64 - c->fill : n;
    memcpy(c->buf + c->fill, p, take);
    c->fill += take, p += take, n -= take;
    if (c->fill == 64) sha256_block(c, c->buf), c->fill = 0;
  }
}

static void sha256_final(sha256_ctx *c, uint8_t out[32]) {
  uint64_t bits = c->bytes * 8;
  uint8_t pad = 0x80, zero = 0, len[8];
  sha256_update(c, &pad, 1);
  while (c->fill != 56) sha256_update(c, &zero, 1);
  for (int i = 0; i < 8; i++) len[i] = (uint8_t)(bits >> (56 - 8 * i));
  sha256_update(c, len, 8);
  for (int i = 0; i < 8; i++)
    out[4 * i] = c->h[i] >> 24, out[4 * i + 1] = c->h[i] >> 16, out[4 * i + 2] = c->h[i] >> 8,
            out[4 * i + 3] = c->h[i];
}

void vhmpc_hmac_sha256(const uint8_t *key, size_t key_len, const uint8_t *msg, size_t len, uint8_t out[32]) {
  uint8_t k[64] = {0}, pad[64], inner[32];
  sha256_ctx c;
  if (key_len > 64) {
    sha256_init(&c), sha256_update(&c, key, key_len), sha256_final(&c, k);
  } else {
    memcpy(k, key, key_len);
  }
  for (int i = 0; i < 64; i++) pad[i] = k[i] ^ 0x36;
  sha256_init(&c), sha256_update(&c, pad, 64), sha256_update(&c, msg, len), sha256_final(&c, inner);
  for (int i = 0; i < 64; i++) pad[i] = k[i] ^ 0x5c;
  sha256_init(&c), sha256_update(&c, pad, 64), sha256_update(&c, inner, 32), sha256_final(&c, out);
}

/* ------------------------------------------------------------ little-endian packing */

static void put_u32(uint8_t *p, uint32_t v) {
  for (int i = 0; i < 4; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static void put_u64(uint8_t *p, uint64_t v) {
  for (int i = 0; i < 8; i++) p[i] = (uint8_t)(v >> (8 * i));
}
static void put_f32(uint8_t *p, float f) {
  uint32_t v;
  memcpy(&v, &f, 4);
  put_u32(p, v);
}
static uint32_t get_u32(const uint8_t *p) {
  return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static uint64_t get_u64(const uint8_t *p) { return (uint64_t)get_u32(p) | (uint64_t)get_u32(p + 4) << 32; }
static float get_f32(const uint8_t *p) {
  uint32_t v = get_u32(p);
  float f;
  memcpy(&f, &v, 4);
  return f;
}

static void sign(const uint8_t *key, uint8_t *packet, size_t body) {
  uint8_t mac[32];
  vhmpc_hmac_sha256(key, VHMPC_KEY_BYTES, packet, body, mac);
  memcpy(packet + body, mac, VHMPC_TAG_BYTES);
}

static vhmpc_result verify(const uint8_t *key, const uint8_t *data, size_t len, size_t size, const char *magic) {
  uint8_t mac[32], diff = 0;
  if (len < size) return VHMPC_SHORT;
  if (len > size) return VHMPC_OVERSIZED;
  if (memcmp(data, magic, 4) != 0) return VHMPC_MALFORMED;
  vhmpc_hmac_sha256(key, VHMPC_KEY_BYTES, data, size - VHMPC_TAG_BYTES, mac);
  for (int i = 0; i < VHMPC_TAG_BYTES; i++) diff |= mac[i] ^ data[size - VHMPC_TAG_BYTES + i];
  return diff ? VHMPC_FORGED : VHMPC_OK;
}

size_t vhmpc_encode_command(const uint8_t key[VHMPC_KEY_BYTES], const vhmpc_command *c, uint8_t out[VHMPC_CMD_BYTES]) {
  memcpy(out, "VHC1", 4);
  put_u64(out + 4, c->seq);
  put_u64(out + 12, c->time_us);
  put_f32(out + 20, c->v);
  put_f32(out + 24, c->omega);
  put_u32(out + 28, c->flags);
  sign(key, out, 32);
  return VHMPC_CMD_BYTES;
}

size_t vhmpc_encode_telemetry(const uint8_t key[VHMPC_KEY_BYTES], const vhmpc_telemetry *t,
                              uint8_t out[VHMPC_TEL_BYTES]) {
  memcpy(out, "VHT1", 4);
  put_u64(out + 4, t->seq);
  put_u64(out + 12, t->time_us);
  put_f32(out + 20, t->x);
  put_f32(out + 24, t->y);
  put_f32(out + 28, t->theta);
  put_f32(out + 32, t->v);
  put_f32(out + 36, t->omega);
  put_u32(out + 40, t->status);
  put_u64(out + 44, t->cmd_seq);
  sign(key, out, 52);
  return VHMPC_TEL_BYTES;
}

vhmpc_result vhmpc_decode_command(const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data, size_t len,
                                  vhmpc_command *out) {
  vhmpc_result r = verify(key, data, len, VHMPC_CMD_BYTES, "VHC1");
  if (r != VHMPC_OK) return r;
  out->seq = get_u64(data + 4);
  out->time_us = get_u64(data + 12);
  out->v = get_f32(data + 20);
  out->omega = get_f32(data + 24);
  out->flags = get_u32(data + 28);
  if (!isfinite(out->v) || !isfinite(out->omega)) return VHMPC_MALFORMED;
  return VHMPC_OK;
}

vhmpc_result vhmpc_decode_telemetry(const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data, size_t len,
                                    vhmpc_telemetry *out) {
  vhmpc_result r = verify(key, data, len, VHMPC_TEL_BYTES, "VHT1");
  if (r != VHMPC_OK) return r;
  out->seq = get_u64(data + 4);
  out->time_us = get_u64(data + 12);
  out->x = get_f32(data + 20);
  out->y = get_f32(data + 24);
  out->theta = get_f32(data + 28);
  out->v = get_f32(data + 32);
  out->omega = get_f32(data + 36);
  out->status = get_u32(data + 40);
  out->cmd_seq = get_u64(data + 44);
  if (!isfinite(out->x) || !isfinite(out->y) || !isfinite(out->theta) || !isfinite(out->v) ||
      !isfinite(out->omega))
    return VHMPC_MALFORMED;
  return VHMPC_OK;
}

/* ------------------------------------------------------------------- replay window */

int vhmpc_window_accept(vhmpc_window *w, uint64_t seq) {
  if (w->highest < 0 || seq > (uint64_t)w->highest) {
    uint64_t shift = w->highest < 0 ? VHMPC_WINDOW : seq - (uint64_t)w->highest;
    w->bits = shift < VHMPC_WINDOW ? (w->bits << shift) | 1u : 1u;
    w->highest = (int64_t)seq;
    return 1;
  }
  uint64_t offset = (uint64_t)w->highest - seq;
  if (offset >= VHMPC_WINDOW || (w->bits >> offset & 1u)) return 0;
  w->bits |= (uint64_t)1 << offset;
  return 1;
}

/* -------------------------------------------------------------- robot-side behaviour */

static float clampf(float v, float lo, float hi) { return v < lo ? lo : (v > hi ? hi : v); }

void vhmpc_robot_init(vhmpc_robot *r, const vhmpc_limits *limits) {
  memset(r, 0, sizeof *r);
  r->window.highest = -1;
  r->limits = *limits;
  if (r->limits.watchdog_ms == 0) r->limits.watchdog_ms = 300;
  r->status = VHMPC_STATUS_WATCHDOG; /* no command yet: motors off */
}

vhmpc_result vhmpc_robot_receive(vhmpc_robot *r, const uint8_t key[VHMPC_KEY_BYTES], const uint8_t *data,
                                 size_t len, uint32_t now_ms) {
  vhmpc_command c;
  vhmpc_result res = vhmpc_decode_command(key, data, len, &c);
  if (res == VHMPC_OK && !vhmpc_window_accept(&r->window, c.seq)) res = VHMPC_REPLAYED;
  if (res != VHMPC_OK) {
    r->dropped[res]++;
    return res;
  }
  r->last_valid_ms = now_ms;
  r->has_command = 1;
  r->last_cmd_seq = c.seq;
  r->status &= ~(uint32_t)(VHMPC_STATUS_WATCHDOG | VHMPC_STATUS_CLAMPED);
  if (c.flags & VHMPC_FLAG_ESTOP) r->status |= VHMPC_STATUS_ESTOP;
  if (r->status & VHMPC_STATUS_ESTOP) {
    r->v = 0.0f, r->omega = 0.0f;
    return VHMPC_OK;
  }
  float v = clampf(c.v, r->limits.v_min, r->limits.v_max);
  float w = clampf(c.omega, r->limits.omega_min, r->limits.omega_max);
  if (v != c.v || w != c.omega) r->status |= VHMPC_STATUS_CLAMPED;
  if (c.flags & VHMPC_FLAG_HOLD) v = 0.0f, w = 0.0f;
  r->v = v, r->omega = w;
  return VHMPC_OK;
}

void vhmpc_robot_tick(vhmpc_robot *r, uint32_t now_ms) {
  if (!r->has_command || (uint32_t)(now_ms - r->last_valid_ms) > r->limits.watchdog_ms) {
    r->v = 0.0f, r->omega = 0.0f;
    r->status |= VHMPC_STATUS_WATCHDOG;
  }
}
