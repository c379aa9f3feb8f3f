// vhmpc robot firmware for the ESP32-WROOM-32U (Hawkbot-style differential drive).
//
// Wi-Fi UDP link (hardware/PROTOCOL.md) handled by vhmpc_protocol.c (plain C, tested on
// the host by the project's test suite); this file only holds the Arduino calls: Wi-Fi,
// UDP, two LEDC PWM motor channels with direction pins, quadrature encoders by
// interrupt, and wheel odometry. Pins, wheel geometry and limits are below.
//
// Build: Arduino IDE or arduino-cli with the esp32 core; copy secrets.example.h to
// secrets.h first. The protocol code is compiled from this folder.
#include <WiFi.h>
#include <WiFiUdp.h>

extern "C" {
#include "vhmpc_protocol.h"
}
#include "secrets.h"

// ---- robot geometry and limits (match configs/robot/paper_real.toml) ----
static const float WHEEL_RADIUS = 0.0325f;  // m
static const float WHEEL_BASE = 0.105f;     // m, between the wheels
static const float TICKS_PER_REV = 1320.0f; // encoder ticks per wheel revolution
static const vhmpc_limits LIMITS = {-0.1f, 0.1f, -1.5707963f, 1.5707963f, 300};

// ---- pins ----
static const int PWM_L = 25, DIR_L = 26, PWM_R = 32, DIR_R = 33;
static const int ENC_LA = 34, ENC_LB = 35, ENC_RA = 36, ENC_RB = 39;
static const int PWM_FREQ = 20000, PWM_BITS = 10;

static const uint32_t CONTROL_MS = 10;   // motor and odometry loop
static const uint32_t TELEMETRY_MS = 20; // 50 Hz

static WiFiUDP udp;
static vhmpc_robot robot;
static IPAddress peer_ip;
static uint16_t peer_port = 0;
static volatile long ticks_l = 0, ticks_r = 0;
static float x = 0, y = 0, theta = 0, v_meas = 0, w_meas = 0;
static uint64_t tel_seq = 0;

static void IRAM_ATTR on_enc_l() { ticks_l += digitalRead(ENC_LB) ? -1 : 1; }
static void IRAM_ATTR on_enc_r() { ticks_r += digitalRead(ENC_RB) ? 1 : -1; }

static void drive(int pwm_channel, int dir_pin, float wheel_speed) {
  // open-loop feed-forward: duty proportional to the wheel speed at v_max (tune per robot)
  const float max_wheel = LIMITS.v_max / WHEEL_RADIUS * 2.0f;
  float duty = fabsf(wheel_speed) / max_wheel;
  if (duty > 1.0f) duty = 1.0f;
  digitalWrite(dir_pin, wheel_speed >= 0 ? HIGH : LOW);
  ledcWrite(pwm_channel, (uint32_t)(duty * ((1 << PWM_BITS) - 1)));
}

void setup() {
  pinMode(DIR_L, OUTPUT);
  pinMode(DIR_R, OUTPUT);
  ledcSetup(0, PWM_FREQ, PWM_BITS);
  ledcSetup(1, PWM_FREQ, PWM_BITS);
  ledcAttachPin(PWM_L, 0);
  ledcAttachPin(PWM_R, 1);
  pinMode(ENC_LA, INPUT);
  pinMode(ENC_LB, INPUT);
  pinMode(ENC_RA, INPUT);
  pinMode(ENC_RB, INPUT);
  attachInterrupt(digitalPinToInterrupt(ENC_LA), on_enc_l, RISING);
  attachInterrupt(digitalPinToInterrupt(ENC_RA), on_enc_r, RISING);
  vhmpc_robot_init(&robot, &LIMITS);
  WiFi.mode(WIFI_STA);
  WiFi.begin(WIFI_SSID, WIFI_PASSWORD);
  while (WiFi.status() != WL_CONNECTED) delay(100);
  udp.begin(VHMPC_PORT);
  // sequence numbers start from the boot time in µs since the epoch if NTP is set up;
  // otherwise from a large random base, so they stay ahead across reboots in practice
  tel_seq = ((uint64_t)esp_random() << 20);
}

void loop() {
  static uint32_t last_control = 0, last_tel = 0;
  static long last_l = 0, last_r = 0;
  uint8_t buf[128];
  uint32_t now = millis();

  int size = udp.parsePacket();
  while (size > 0) {
    int n = udp.read(buf, sizeof buf);
    if (vhmpc_robot_receive(&robot, VHMPC_KEY, buf, (size_t)(size > n ? size : n), now) == VHMPC_OK) {
      peer_ip = udp.remoteIP();
      peer_port = udp.remotePort();
    }
    size = udp.parsePacket();
  }

  if (now - last_control >= CONTROL_MS) {
    float dt = (now - last_control) / 1000.0f;
    last_control = now;
    vhmpc_robot_tick(&robot, now);  // the watchdog
    noInterrupts();
    long l = ticks_l, r = ticks_r;
    interrupts();
    float dl = (l - last_l) * 2.0f * PI * WHEEL_RADIUS / TICKS_PER_REV;
    float dr = (r - last_r) * 2.0f * PI * WHEEL_RADIUS / TICKS_PER_REV;
    last_l = l, last_r = r;
    float ds = 0.5f * (dl + dr), dth = (dr - dl) / WHEEL_BASE;
    x += ds * cosf(theta + 0.5f * dth);
    y += ds * sinf(theta + 0.5f * dth);
    theta = atan2f(sinf(theta + dth), cosf(theta + dth));
    v_meas = dt > 0 ? ds / dt : 0, w_meas = dt > 0 ? dth / dt : 0;
    float wl = (robot.v - 0.5f * WHEEL_BASE * robot.omega) / WHEEL_RADIUS;
    float wr = (robot.v + 0.5f * WHEEL_BASE * robot.omega) / WHEEL_RADIUS;
    drive(0, DIR_L, wl);
    drive(1, DIR_R, wr);
  }

  if (peer_port != 0 && now - last_tel >= TELEMETRY_MS) {
    last_tel = now;
    vhmpc_telemetry t = {++tel_seq, (uint64_t)now * 1000u, x, y, theta, v_meas, w_meas, robot.status,
                         robot.last_cmd_seq};
    uint8_t out[VHMPC_TEL_BYTES];
    vhmpc_encode_telemetry(VHMPC_KEY, &t, out);
    udp.beginPacket(peer_ip, peer_port);
    udp.write(out, sizeof out);
    udp.endPacket();
  }
}
