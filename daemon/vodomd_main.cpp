// vodomd: the odometer service on the real cameras (daemon/vodomd.h).
#include "daemon/vodomd.h"

int main(int argc, char** argv) { return vodom::vodomd_main(argc, argv); }
