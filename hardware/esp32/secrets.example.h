// Copy to secrets.h (ignored by git) and fill in. The link key is the same 64 hex
// characters as the controller's --key-file, written here as 32 bytes.
#pragma once
#define WIFI_SSID "your-network"
#define WIFI_PASSWORD "your-password"
#define VHMPC_PORT 9870
static const uint8_t VHMPC_KEY[32] = {0};  // never commit a real key
