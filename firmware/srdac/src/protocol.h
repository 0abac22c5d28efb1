/*
 * SRDAC line protocol: the part of the firmware that has no hardware in it, so it compiles and is
 * unit-tested on the host (firmware/test/) and mirrored in Python (src/rig/emulated.py).
 *
 * Request  (host -> device):  SEQ SP CMD [SP ARG]... '*' HH '\n'
 * Reply    (device -> host):  SEQ SP "OK" SP CMD [SP VALUE]... '*' HH '\n'
 *                             SEQ SP "ERR" SP REASON '*' HH '\n'
 * Unsolicited:                "- BOOT SRDAC <version>"  at power-up
 *                             "- WD"                    the watchdog zeroed the outputs
 *
 * SEQ is 0..255, echoed in the reply ("-" when the request could not be trusted: bad checksum,
 * malformed frame, line too long). HH is the CRC-8 (poly 0x07, init 0, "CRC-8/SMBUS") of every
 * byte before '*', two hex digits. Commands:
 *   I            identify       -> OK I SRDAC <version> <channels> <watchdog_ms>
 *   A c0..c15    set all codes  -> OK A c0..c15   (the codes now on the outputs)
 *   S ch code    set one code   -> OK S c0..c15
 *   R            read back      -> OK R c0..c15
 *   V            vent (all 0)   -> OK V c0..c15
 *   W ms         watchdog time  -> OK W ms
 * Errors: CRC, FORMAT, LONG, CMD, ARGS, RANGE. A request that gets an ERR changes nothing.
 *
 * Watchdog: when any output is non-zero and no valid (OK-answered) request has arrived for
 * watchdog_ms, every output is set to 0 and "- WD" is sent.
 */
#ifndef SRDAC_PROTOCOL_H
#define SRDAC_PROTOCOL_H

#include <stddef.h>
#include <stdint.h>

#define SRDAC_NAME "SRDAC"
#define SRDAC_VERSION "1.0"
#define SRDAC_CHANNELS 16
#define SRDAC_CODE_MAX 1023
#define SRDAC_LINE_MAX 127 /* request bytes before '\n' ('\r' is dropped) */
#define SRDAC_REPLY_MAX 160
#define SRDAC_SEQ_MAX 255
#define SRDAC_WATCHDOG_DEFAULT_MS 3000
#define SRDAC_WATCHDOG_MIN_MS 100
#define SRDAC_WATCHDOG_MAX_MS 60000

/* Puts `code` on DAC output `channel` (0..15). */
typedef void (*srdac_write_dac_fn)(void *ctx, uint8_t channel, uint16_t code);
/* Sends one reply line; `line` has no trailing newline (the transport adds '\n'). */
typedef void (*srdac_send_fn)(void *ctx, const char *line);

typedef struct {
  uint16_t codes[SRDAC_CHANNELS];
  uint32_t watchdog_ms;
  uint32_t last_valid_ms;
  char line[SRDAC_LINE_MAX + 1];
  uint8_t len;
  uint8_t overflow;
  srdac_write_dac_fn write_dac;
  srdac_send_fn send;
  void *ctx;
} srdac_device;

/* Zeroes every output, sends the boot line and starts the watchdog clock at `now_ms`. */
void srdac_init(srdac_device *d, srdac_write_dac_fn write_dac, srdac_send_fn send, void *ctx,
                uint32_t now_ms);
/* Feeds one received byte; a complete line is handled (and answered) at once. */
void srdac_feed(srdac_device *d, char c, uint32_t now_ms);
/* Runs the watchdog; call it often (every loop). Wrap-around of the ms clock is harmless. */
void srdac_tick(srdac_device *d, uint32_t now_ms);

uint8_t srdac_crc8(const char *data, size_t n);
/* The LTC1660 16-bit input word for output `channel % 8` of its chip: A3..A0 D9..D0 X1 X0. */
uint16_t srdac_ltc1660_word(uint8_t channel, uint16_t code);

#endif
