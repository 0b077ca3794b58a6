// Fuzz target: config files (configs/*.json, a fixture's config.json, a run's config.json): the
// model sections (ViGTConfig) and the "train" section (TrainConfig). The input is the file's text.
// Both readers must return a config that passed its checks or throw a std::runtime_error naming
// the file; the returned config must survive TrainConfig's to_json() round trip.
#include <stdexcept>
#include <string>

#include "fuzz/fuzz_util.h"
#include "vigt/apps/train_config.h"
#include "vigt/config.h"

using namespace vigt;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  const std::string name = "fuzz-config.json";
  const std::string text(reinterpret_cast<const char*>(data), size);
  try {
    const model::ViGTConfig c = model::ViGTConfig::from_json_text(text, name);
    c.validate(name);
  } catch (const std::runtime_error& e) {
    fuzz::require_names(e.what(), name);
  }
  try {
    const apps::TrainConfig t = apps::TrainConfig::from_json_text(text, name);
    const std::string again = "{\"train\": " + t.to_json() + "}";
    const apps::TrainConfig u = apps::TrainConfig::from_json_text(again, name + " (round trip)");
    if (u.to_json() != t.to_json()) fuzz::broken("TrainConfig::to_json does not round-trip");
  } catch (const std::runtime_error& e) {
    fuzz::require_names(e.what(), name);
  }
  return 0;
}
