/* SRDAC line protocol (see protocol.h). No heap, no stdio: the same file runs on the ATmega2560. */
#include "protocol.h"

#include <string.h>

namespace {

const uint8_t MAX_TOKENS = 2 + SRDAC_CHANNELS; /* seq, command, 16 codes */
const uint16_t SEQ_NONE = 0xFFFF;              /* printed as "-" */
const uint8_t ARG_DIGITS_MAX = 5;              /* 60000 ms is the longest argument */

struct Reply {
  char buf[SRDAC_REPLY_MAX];
  uint8_t len;
};

void put_char(Reply *r, char c) {
  if (r->len < SRDAC_REPLY_MAX - 1) r->buf[r->len++] = c;
}

void put_str(Reply *r, const char *s) {
  while (*s) put_char(r, *s++);
}

void put_uint(Reply *r, uint32_t v) {
  char digits[10];
  uint8_t n = 0;
  do {
    digits[n++] = (char)('0' + v % 10);
    v /= 10;
  } while (v && n < sizeof digits);
  while (n) put_char(r, digits[--n]);
}

const char HEX_DIGITS[] = "0123456789ABCDEF";

/* Starts a reply with the sequence field; `seq` is a real seq or SEQ_NONE. */
void begin(Reply *r, uint16_t seq) {
  r->len = 0;
  if (seq == SEQ_NONE) {
    put_char(r, '-');
  } else {
    put_uint(r, seq);
  }
}

void finish_and_send(srdac_device *d, Reply *r) {
  uint8_t crc = srdac_crc8(r->buf, r->len);
  put_char(r, '*');
  put_char(r, HEX_DIGITS[crc >> 4]);
  put_char(r, HEX_DIGITS[crc & 0x0F]);
  r->buf[r->len] = '\0';
  d->send(d->ctx, r->buf);
}

void send_error(srdac_device *d, uint16_t seq, const char *reason) {
  Reply r;
  begin(&r, seq);
  put_str(&r, " ERR ");
  put_str(&r, reason);
  finish_and_send(d, &r);
}

void send_codes(srdac_device *d, uint16_t seq, char cmd) {
  Reply r;
  begin(&r, seq);
  put_str(&r, " OK ");
  put_char(&r, cmd);
  for (uint8_t ch = 0; ch < SRDAC_CHANNELS; ch++) {
    put_char(&r, ' ');
    put_uint(&r, d->codes[ch]);
  }
  finish_and_send(d, &r);
}

void set_all(srdac_device *d, const uint32_t *codes) {
  for (uint8_t ch = 0; ch < SRDAC_CHANNELS; ch++) {
    d->codes[ch] = codes ? (uint16_t)codes[ch] : 0;
    d->write_dac(d->ctx, ch, d->codes[ch]);
  }
}

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  return -1;
}

/* Decimal digits only (no sign, no spaces), 1..max_digits of them. */
bool parse_uint(const char *s, uint8_t n, uint8_t max_digits, uint32_t *out) {
  if (n == 0 || n > max_digits) return false;
  uint32_t v = 0;
  for (uint8_t i = 0; i < n; i++) {
    if (s[i] < '0' || s[i] > '9') return false;
    v = v * 10 + (uint32_t)(s[i] - '0');
  }
  *out = v;
  return true;
}

bool is_command(char c) {
  return c == 'I' || c == 'A' || c == 'S' || c == 'R' || c == 'V' || c == 'W';
}

bool any_output_on(const srdac_device *d) {
  for (uint8_t ch = 0; ch < SRDAC_CHANNELS; ch++) {
    if (d->codes[ch]) return true;
  }
  return false;
}

void handle_line(srdac_device *d, uint32_t now_ms) {
  const char *line = d->line;
  const uint8_t n = d->len;

  /* 1. Frame: "<payload>*HH" with exactly two hex digits after the last '*'. */
  int star = -1;
  for (int i = (int)n - 1; i >= 0; i--) {
    if (line[i] == '*') {
      star = i;
      break;
    }
  }
  if (star < 0 || (int)n - star - 1 != 2) return send_error(d, SEQ_NONE, "FORMAT");
  int hi = hex_value(line[star + 1]);
  int lo = hex_value(line[star + 2]);
  if (hi < 0 || lo < 0) return send_error(d, SEQ_NONE, "FORMAT");

  /* 2. Checksum before anything in the payload is trusted. */
  if (srdac_crc8(line, (size_t)star) != (uint8_t)(hi * 16 + lo)) return send_error(d, SEQ_NONE, "CRC");

  /* 3. Tokens separated by single spaces. */
  uint8_t tok_start[MAX_TOKENS];
  uint8_t tok_len[MAX_TOKENS];
  uint8_t ntok = 0;
  bool too_many = false;
  bool empty = false;
  uint8_t start = 0;
  for (uint8_t i = 0; i <= (uint8_t)star; i++) {
    if (i == (uint8_t)star || line[i] == ' ') {
      if (i == start) empty = true;
      if (ntok < MAX_TOKENS) {
        tok_start[ntok] = start;
        tok_len[ntok] = (uint8_t)(i - start);
        ntok++;
      } else {
        too_many = true;
      }
      start = (uint8_t)(i + 1);
    }
  }

  uint32_t seq;
  if (!parse_uint(line + tok_start[0], tok_len[0], 3, &seq) || seq > SRDAC_SEQ_MAX) {
    return send_error(d, SEQ_NONE, "FORMAT");
  }
  if (ntok < 2 || empty) return send_error(d, (uint16_t)seq, "FORMAT");
  if (tok_len[1] != 1 || !is_command(line[tok_start[1]])) return send_error(d, (uint16_t)seq, "CMD");
  const char cmd = line[tok_start[1]];
  if (too_many) return send_error(d, (uint16_t)seq, "ARGS");

  uint32_t args[MAX_TOKENS - 2];
  const uint8_t nargs = (uint8_t)(ntok - 2);
  for (uint8_t i = 0; i < nargs; i++) {
    if (!parse_uint(line + tok_start[i + 2], tok_len[i + 2], ARG_DIGITS_MAX, &args[i])) {
      return send_error(d, (uint16_t)seq, "FORMAT");
    }
  }

  /* 4. Argument count and range, then act. Nothing changes unless the request is answered OK. */
  const uint8_t expected = cmd == 'A' ? SRDAC_CHANNELS : cmd == 'S' ? 2 : cmd == 'W' ? 1 : 0;
  if (nargs != expected) return send_error(d, (uint16_t)seq, "ARGS");
  switch (cmd) {
    case 'A':
      for (uint8_t i = 0; i < SRDAC_CHANNELS; i++) {
        if (args[i] > SRDAC_CODE_MAX) return send_error(d, (uint16_t)seq, "RANGE");
      }
      set_all(d, args);
      break;
    case 'S':
      if (args[0] >= SRDAC_CHANNELS || args[1] > SRDAC_CODE_MAX) return send_error(d, (uint16_t)seq, "RANGE");
      d->codes[args[0]] = (uint16_t)args[1];
      d->write_dac(d->ctx, (uint8_t)args[0], (uint16_t)args[1]);
      break;
    case 'V':
      set_all(d, 0);
      break;
    case 'W':
      if (args[0] < SRDAC_WATCHDOG_MIN_MS || args[0] > SRDAC_WATCHDOG_MAX_MS) {
        return send_error(d, (uint16_t)seq, "RANGE");
      }
      d->watchdog_ms = args[0];
      break;
    default: /* I, R: no state change */
      break;
  }
  d->last_valid_ms = now_ms;

  if (cmd == 'I' || cmd == 'W') {
    Reply r;
    begin(&r, (uint16_t)seq);
    put_str(&r, " OK ");
    put_char(&r, cmd);
    if (cmd == 'I') {
      put_str(&r, " " SRDAC_NAME " " SRDAC_VERSION " ");
      put_uint(&r, SRDAC_CHANNELS);
      put_char(&r, ' ');
    } else {
      put_char(&r, ' ');
    }
    put_uint(&r, d->watchdog_ms);
    finish_and_send(d, &r);
  } else {
    send_codes(d, (uint16_t)seq, cmd);
  }
}

}  // namespace

uint8_t srdac_crc8(const char *data, size_t n) {
  uint8_t crc = 0;
  for (size_t i = 0; i < n; i++) {
    crc ^= (uint8_t)data[i];
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

uint16_t srdac_ltc1660_word(uint8_t channel, uint16_t code) {
  const uint16_t control = (uint16_t)((channel & 0x07) + 1); /* 0001 = DAC A ... 1000 = DAC H */
  return (uint16_t)((uint16_t)(control << 12) | (uint16_t)((code & SRDAC_CODE_MAX) << 2));
}

void srdac_init(srdac_device *d, srdac_write_dac_fn write_dac, srdac_send_fn send, void *ctx,
                uint32_t now_ms) {
  memset(d, 0, sizeof *d);
  d->write_dac = write_dac;
  d->send = send;
  d->ctx = ctx;
  d->watchdog_ms = SRDAC_WATCHDOG_DEFAULT_MS;
  d->last_valid_ms = now_ms;
  set_all(d, 0); /* the DACs clear at power-on; a reset of the MCU alone must clear them too */
  Reply r;
  begin(&r, SEQ_NONE);
  put_str(&r, " BOOT " SRDAC_NAME " " SRDAC_VERSION);
  finish_and_send(d, &r);
}

void srdac_feed(srdac_device *d, char c, uint32_t now_ms) {
  if (c == '\n') {
    if (d->overflow) {
      send_error(d, SEQ_NONE, "LONG");
    } else if (d->len > 0) {
      handle_line(d, now_ms);
    }
    d->len = 0;
    d->overflow = 0;
  } else if (c == '\r' || d->overflow) {
    /* '\r' is dropped so CRLF terminals work; an overlong line is skipped up to its '\n'. */
  } else if (d->len >= SRDAC_LINE_MAX) {
    d->overflow = 1;
  } else {
    d->line[d->len++] = c;
  }
}

void srdac_tick(srdac_device *d, uint32_t now_ms) {
  if (!any_output_on(d)) return;
  if ((uint32_t)(now_ms - d->last_valid_ms) < d->watchdog_ms) return;
  set_all(d, 0);
  Reply r;
  begin(&r, SEQ_NONE);
  put_str(&r, " WD");
  finish_and_send(d, &r);
}
