// The `vodom` client commands that talk to a running vodomd.
#pragma once

#include <string>
#include <vector>

namespace vodom {

// pose | watch | snapshot | snapshots | reset | health | view | load, with
// their arguments; returns the process exit code.
int client_command(const std::string& command, const std::vector<std::string>& args);

}  // namespace vodom
