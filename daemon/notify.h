// Messages to the service manager (READY=1, STATUS=…, WATCHDOG=1,
// STOPPING=1) on $NOTIFY_SOCKET, sent without ever waiting.
//
// libsystemd's sd_notify() blocks while the receiver's queue is full (the
// kernel's net.unix.max_dgram_qlen, as low as 10), and vodomd calls it from
// its network thread: a manager that reads late would stop every client and
// even the shutdown. This is the same datagram sent with MSG_DONTWAIT; a
// message that does not fit is dropped and counted (the watchdog and the
// status are sent again on the next tick).
#pragma once

#include <string>

namespace vodom {

enum class NotifyResult { sent, no_manager, dropped, failed };

// Sends `text` to the socket named by $NOTIFY_SOCKET (a path, or "@name" for
// the abstract namespace); no_manager when it is unset.
NotifyResult notify_manager(const std::string& text);

}  // namespace vodom
