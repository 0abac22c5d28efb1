/*
 * SRDAC: 16 pressure-command outputs for the soft robot (Arduino Mega 2560 + two LTC1660 DACs).
 *
 * All protocol logic lives in src/protocol.cpp (host-tested); this sketch only wires it to the
 * serial port, the SPI bus and millis(). Wiring and flashing: docs/hardware.md.
 *
 *   DAC 0 (outputs 0..7)  CS/LD on pin 53      DAC 1 (outputs 8..15)  CS/LD on pin 49
 *   SPI: MOSI 51 -> DIN, SCK 52 -> SCK (both DACs); MISO unused.
 */
#include <SPI.h>
#include <avr/wdt.h>

#include "src/protocol.h"

static const uint8_t CS_PINS[2] = {53, 49};
static const uint32_t BAUD = 115200;
// The LTC1660 shifts on the rising edge of SCK with SCK low when CS/LD falls: SPI mode 0.
// 1 MHz is well inside its timing limits and still only 16 us per output.
static const SPISettings DAC_SPI(1000000, MSBFIRST, SPI_MODE0);

static srdac_device device;

static void write_dac(void *, uint8_t channel, uint16_t code) {
  const uint16_t word = srdac_ltc1660_word(channel, code);
  const uint8_t cs = CS_PINS[channel >> 3];
  SPI.beginTransaction(DAC_SPI);
  digitalWrite(cs, LOW);
  SPI.transfer16(word);
  digitalWrite(cs, HIGH);  // rising CS/LD loads the word and updates the output
  SPI.endTransaction();
}

static void send_line(void *, const char *line) {
  Serial.print(line);
  Serial.print('\n');
}

void setup() {
  // A watchdog reset leaves the MCU watchdog running; stop it before anything slow happens.
  MCUSR = 0;
  wdt_disable();
  // Chip selects high before SPI starts, so no half word reaches a DAC.
  for (uint8_t i = 0; i < 2; i++) {
    digitalWrite(CS_PINS[i], HIGH);
    pinMode(CS_PINS[i], OUTPUT);
  }
  SPI.begin();
  Serial.begin(BAUD);
  srdac_init(&device, write_dac, send_line, 0, millis());  // zeroes all 16 outputs first
  // If this loop ever hangs, the MCU resets and setup() zeroes the outputs again.
  wdt_enable(WDTO_1S);
}

void loop() {
  wdt_reset();
  while (Serial.available() > 0) {
    srdac_feed(&device, (char)Serial.read(), millis());
  }
  srdac_tick(&device, millis());
}
