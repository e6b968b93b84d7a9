// stderr logging, one line per message, safe from any thread.
#include "daemon/log.h"

#include <cstdio>
#include <cstdlib>
#include <mutex>

namespace vodom::log {
namespace {

void write(int level, const char* name, const std::string& message) {
  static std::mutex mutex;
  static const bool journal = std::getenv("JOURNAL_STREAM") != nullptr;
  std::lock_guard lock(mutex);
  if (journal) {
    std::fprintf(stderr, "<%d>%s\n", level, message.c_str());
  } else {
    std::fprintf(stderr, "vodomd: %s: %s\n", name, message.c_str());
  }
  std::fflush(stderr);
}

}  // namespace

void error(const std::string& message) { write(3, "error", message); }
void warning(const std::string& message) { write(4, "warning", message); }
void info(const std::string& message) { write(6, "info", message); }

}  // namespace vodom::log
