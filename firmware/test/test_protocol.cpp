// Host tests of the SRDAC protocol unit: the shared vectors (vectors.txt), the checksum and DAC
// word, and a fuzz run that checks no input can overflow a buffer or move an output unanswered.
//
//   test_protocol VECTORS               run the checks (make test)
//   test_protocol --transcript SCRIPT   print every reply and the outputs after each step of SCRIPT
//                                       (tests/test_hardware_emulator.py diffs it with the Python twin)
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "../srdac/src/protocol.h"

namespace {

struct Mock {
  uint16_t outputs[SRDAC_CHANNELS] = {};
  std::deque<std::string> replies;
};

void mock_write(void *ctx, uint8_t channel, uint16_t code) {
  Mock *m = static_cast<Mock *>(ctx);
  if (channel >= SRDAC_CHANNELS || code > SRDAC_CODE_MAX) {
    std::fprintf(stderr, "FAIL: DAC write out of range: channel %u code %u\n", channel, code);
    std::exit(1);
  }
  m->outputs[channel] = code;
}

void mock_send(void *ctx, const char *line) { static_cast<Mock *>(ctx)->replies.push_back(line); }

int failures = 0;

void fail(const std::string &where, const std::string &what) {
  std::fprintf(stderr, "FAIL %s: %s\n", where.c_str(), what.c_str());
  failures++;
}

void feed_line(srdac_device *d, const std::string &s, uint32_t now) {
  for (char c : s) srdac_feed(d, c, now);
  srdac_feed(d, '\n', now);
}

std::string outputs_text(const Mock &m) {
  std::string s;
  for (int i = 0; i < SRDAC_CHANNELS; i++) s += (i ? " " : "") + std::to_string(m.outputs[i]);
  return s;
}

std::string hex_bytes(const std::string &hex) {
  std::string out;
  for (size_t i = 0; i + 1 < hex.size(); i += 2) out += (char)std::strtoul(hex.substr(i, 2).c_str(), nullptr, 16);
  return out;
}

// In transcript mode nothing is checked: replies and outputs are printed after every step.
void run_vectors(const char *path, bool transcript) {
  std::ifstream in(path);
  if (!in) {
    fail(path, "cannot open");
    return;
  }
  Mock mock;
  srdac_device dev;
  uint32_t now = 0;
  bool booted = false;
  std::string line;
  for (int lineno = 1; std::getline(in, line); lineno++) {
    const std::string where = std::string(path) + ":" + std::to_string(lineno);
    if (line.empty() || line[0] == '#') continue;
    std::string op = line.substr(0, line.find(' '));
    std::string arg = line.size() > op.size() ? line.substr(op.size() + 1) : "";
    if (transcript && booted) {
      while (!mock.replies.empty()) {
        std::printf("< %s\n", mock.replies.front().c_str());
        mock.replies.pop_front();
      }
      std::printf("= %s\n", outputs_text(mock).c_str());
    }
    if (op != "<" && op != "=" && !mock.replies.empty()) {
      fail(where, "unexpected reply before this step: " + mock.replies.front());
      mock.replies.clear();
    }
    if (op == "boot") {
      now = (uint32_t)std::strtoul(arg.c_str(), nullptr, 10);
      mock = Mock();
      srdac_init(&dev, mock_write, mock_send, &mock, now);
      booted = true;
    } else if (!booted) {
      fail(where, "step before the first 'boot'");
      return;
    } else if (op == ">") {
      size_t cr;
      while ((cr = arg.find("\\r")) != std::string::npos) arg.replace(cr, 2, "\r");
      feed_line(&dev, arg, now);
    } else if (op == "x") {
      for (char c : hex_bytes(arg)) srdac_feed(&dev, c, now);
    } else if (op == "long") {
      feed_line(&dev, std::string(std::strtoul(arg.c_str(), nullptr, 10), 'x'), now);
    } else if (op == "<") {
      if (mock.replies.empty()) {
        fail(where, "expected reply '" + arg + "', got none");
      } else {
        if (mock.replies.front() != arg) fail(where, "expected '" + arg + "', got '" + mock.replies.front() + "'");
        mock.replies.pop_front();
      }
    } else if (op == "t") {
      now += (uint32_t)std::strtoul(arg.c_str(), nullptr, 10);
      srdac_tick(&dev, now);
    } else if (op == "=") {
      if (outputs_text(mock) != arg) fail(where, "outputs are '" + outputs_text(mock) + "', expected '" + arg + "'");
    } else {
      fail(where, "unknown step '" + op + "'");
    }
  }
  if (transcript) {
    for (const std::string &r : mock.replies) std::printf("< %s\n", r.c_str());
    std::printf("= %s\n", outputs_text(mock).c_str());
  } else if (!mock.replies.empty()) {
    fail(path, "unmatched reply at the end: " + mock.replies.front());
  }
}

void test_crc_and_dac_word() {
  const char *check = "123456789";
  if (srdac_crc8(check, std::strlen(check)) != 0xF4) fail("crc8", "check value of '123456789' is not 0xF4");
  struct Case {
    uint8_t channel;
    uint16_t code;
    uint16_t word;
  } cases[] = {{0, 0, 0x1000}, {0, 1023, 0x1FFC}, {7, 1023, 0x8FFC}, {8, 1, 0x1004}, {15, 512, 0x8800}};
  for (const Case &c : cases) {
    uint16_t w = srdac_ltc1660_word(c.channel, c.code);
    if (w != c.word) {
      char msg[80];
      std::snprintf(msg, sizeof msg, "channel %u code %u gave 0x%04X, expected 0x%04X", c.channel, c.code, w,
                    c.word);
      fail("ltc1660_word", msg);
    }
  }
}

// Random lines built from protocol characters (and some noise), valid checksums half the time.
void test_fuzz() {
  Mock mock;
  srdac_device dev;
  uint32_t now = 0;
  srdac_init(&dev, mock_write, mock_send, &mock, now);
  mock.replies.clear();
  std::srand(12345);
  const char alphabet[] = "0123456789 IASRVWQ*-+\r\x01\xff";
  for (int i = 0; i < 20000; i++) {
    std::string payload;
    int n = std::rand() % 150;
    for (int k = 0; k < n; k++) payload += alphabet[std::rand() % (sizeof alphabet - 1)];
    if (std::rand() % 2) {
      char tail[4];
      std::snprintf(tail, sizeof tail, "*%02X", srdac_crc8(payload.data(), payload.size()));
      payload += tail;
    }
    uint16_t before[SRDAC_CHANNELS];
    std::memcpy(before, mock.outputs, sizeof before);
    feed_line(&dev, payload, now);
    now += (uint32_t)(std::rand() % 50);
    bool ok = false;
    while (!mock.replies.empty()) {
      const std::string r = mock.replies.front();
      mock.replies.pop_front();
      if (r.size() >= SRDAC_REPLY_MAX) fail("fuzz", "reply too long: " + r);
      size_t star = r.rfind('*');
      char hex[3];
      std::snprintf(hex, sizeof hex, "%02X", srdac_crc8(r.data(), star == std::string::npos ? 0 : star));
      if (star == std::string::npos || r.substr(star + 1) != hex) fail("fuzz", "reply with a bad checksum: " + r);
      ok = ok || r.find(" OK ") != std::string::npos;
    }
    if (!ok && std::memcmp(before, mock.outputs, sizeof before) != 0) {
      fail("fuzz", "outputs changed without an OK reply after '" + payload + "'");
    }
    srdac_tick(&dev, now);
    mock.replies.clear();
  }
}

}  // namespace

int main(int argc, char **argv) {
  if (argc == 3 && std::strcmp(argv[1], "--transcript") == 0) {
    run_vectors(argv[2], true);
    return failures ? 1 : 0;
  }
  if (argc != 2) {
    std::fprintf(stderr, "usage: %s VECTORS | --transcript SCRIPT\n", argv[0]);
    return 2;
  }
  run_vectors(argv[1], false);
  test_crc_and_dac_word();
  test_fuzz();
  if (failures) {
    std::fprintf(stderr, "%d failure(s)\n", failures);
    return 1;
  }
  std::printf("firmware protocol tests passed\n");
  return 0;
}
