// Logging to stderr with syslog levels: journald reads the "<N>" prefix when
// stderr is its stream; on a terminal the level is spelled out.
#pragma once

#include <string>

namespace vodom::log {

void error(const std::string& message);
void warning(const std::string& message);
void info(const std::string& message);

}  // namespace vodom::log
