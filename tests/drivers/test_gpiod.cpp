// libgpiod laser backend: spec parsing and the errors a technician sees without GPIO hardware.
#include <filesystem>
#include <string>

#include <gtest/gtest.h>

#include "drivers/error.h"
#include "drivers/registry.h"

#if STATION_DRIVERS_WITH_GPIOD
#include "drivers/gpiod/gpiod_line.h"
#endif

namespace station::drivers {
namespace {

#if STATION_DRIVERS_WITH_GPIOD

bool host_has_gpio_chip() {
  std::error_code ec;
  for (const auto& entry : std::filesystem::directory_iterator("/dev", ec)) {
    if (entry.path().filename().string().rfind("gpiochip", 0) == 0) return true;
  }
  return false;
}

TEST(GpiodSpec, ParsesChipLineAndPolarity) {
  const auto a = gpiod::parse_line_spec("gpiochip0:17");
  EXPECT_EQ(a.chip, "gpiochip0");
  EXPECT_EQ(a.line, "17");
  EXPECT_FALSE(a.active_low);
  const auto b = gpiod::parse_line_spec("/dev/gpiochip1:LASER_EN:active-low");
  EXPECT_EQ(b.chip, "/dev/gpiochip1");
  EXPECT_EQ(b.line, "LASER_EN");
  EXPECT_TRUE(b.active_low);
}

TEST(GpiodSpec, MalformedSpecsSayTheForm) {
  for (const std::string bad : {"", "gpiochip0", "gpiochip0:", ":4", "gpiochip0:4:upside-down",
                                "gpiochip0:4:active-low:extra"}) {
    try {
      gpiod::parse_line_spec(bad);
      ADD_FAILURE() << "accepted '" << bad << "'";
    } catch (const DeviceError& e) {
      EXPECT_EQ(e.kind(), ErrorKind::kConfig) << bad;
      const std::string message = e.what();
      EXPECT_TRUE(message.find("gpiod:CHIP:LINE") != std::string::npos ||
                  message.find("active-low") != std::string::npos)
          << message;
    }
  }
}

TEST(GpiodLaser, MissingChipIsNotFoundAndNamesIt) {
  try {
    open_laser("gpiod:gpiochip97:3");
    FAIL() << "opened a chip that does not exist";
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    const std::string message = e.what();
    EXPECT_NE(message.find("gpiochip97"), std::string::npos) << message;
    EXPECT_NE(message.find("chips on this host"), std::string::npos) << message;
    if (!host_has_gpio_chip()) {
      EXPECT_NE(message.find("none"), std::string::npos) << message;
    }
    EXPECT_EQ(e.device(), "gpiod:gpiochip97:3");
  }
}

TEST(GpiodLaser, MissingChipByPathIsNotFound) {
  try {
    open_laser("gpiod:/dev/gpiochip97:3:active-low");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    EXPECT_NE(std::string(e.what()).find("/dev/gpiochip97"), std::string::npos);
  }
}

TEST(GpiodLaser, TriggerOutputOnMissingChipIsNotFound) {
  try {
    open_trigger_output("gpiod:gpiochip97:5");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
  }
}

TEST(GpiodLaser, MissingLineOnARealChipNamesTheRange) {
  if (!host_has_gpio_chip()) {
    GTEST_SKIP() << "no /dev/gpiochip* on this host (no GPIO controller or gpio-sim): the "
                    "missing-line error needs a chip to ask";
  }
  try {
    open_laser("gpiod:gpiochip0:100000");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    EXPECT_NE(std::string(e.what()).find("has lines 0.."), std::string::npos) << e.what();
  }
}

#else

TEST(GpiodLaser, NotBuilt) {
  try {
    open_laser("gpiod:gpiochip0:1");
    FAIL();
  } catch (const DeviceError& e) {
    EXPECT_EQ(e.kind(), ErrorKind::kNotFound);
    EXPECT_NE(std::string(e.what()).find("STATION_WITH_GPIOD"), std::string::npos);
  }
}

#endif

}  // namespace
}  // namespace station::drivers
