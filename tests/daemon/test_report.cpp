// What people are told from the odometer's measures (daemon/report.h).
#include <gtest/gtest.h>

#include "daemon/report.h"

namespace vodom {
namespace {

TEST(RowsText, SaysHowFarTheRowsDifferAndWhatToDo) {
  RowAgreement r;
  r.matches = 1830;
  r.offset_px = -0.3;
  r.worst_px = 0.7478;
  EXPECT_EQ(describe_rows(r),
            "the cameras' rows differ by 0.30 px at the image centre and up to 0.75 px at its corners (1830 matches)");
  const std::string problem = rows_problem(r);
  EXPECT_EQ(problem.rfind(describe_rows(r) + ", beyond the 0.5 px a calibrated rig keeps", 0), 0u) << problem;
  EXPECT_NE(problem.find("calibrate again (vodom calibrate)"), std::string::npos) << problem;
}

}  // namespace
}  // namespace vodom
