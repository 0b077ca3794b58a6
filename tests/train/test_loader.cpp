// The batch loader: batches are a pure function of (seed, step) whether prefetched or not,
// training draws rig families equally often, and camera dropout keeps the front camera.
#include <doctest/doctest.h>

#include <algorithm>
#include <map>

#include "data/frame.h"
#include "tests/shared_path.h"
#include "vigt/apps/dataset.h"

using namespace vigt;
using namespace vigt::apps;

TEST_CASE("loader/batches depend only on (seed, step), families are balanced") {
  auto source = open_source("synth:seed=2,scenes=16");
  TrainConfig cfg;
  cfg.queries.positives = cfg.queries.negatives = 64;
  BatchLoader a(*source, 28, cfg, 4), b(*source, 28, cfg, 4);
  std::map<std::string, int> families;
  for (int64_t step = 0; step < 6; ++step) {
    Batch x = a.get(step);                     // prefetched path after the first
    Batch y = b.make(step);                    // computed directly
    CHECK(to_vector(x.queries) == to_vector(y.queries));
    CHECK(to_vector(x.labels) == to_vector(y.labels));
    REQUIRE(x.cameras.size() == 1);
    CHECK(to_vector(x.cameras[0].images[0]) == to_vector(y.cameras[0].images[0]));
    families[x.infos[0].family]++;
    CHECK(x.infos[0].split == "train");
  }
  // Three training families (the fourth is held out), each drawn twice in six steps.
  CHECK(families.size() == 3);
  for (auto& [f, n] : families) CHECK(n == 2);
  CHECK(families.count("waymo5") == 0);
  Batch other = BatchLoader(*source, 28, cfg, 5).make(0);  // another seed: other queries
  CHECK(to_vector(other.queries) != to_vector(a.make(0).queries));
}

TEST_CASE("loader/several workers give the same batches in the same order, also after a jump") {
  auto source = open_source("synth:seed=2,scenes=16");
  TrainConfig cfg;
  cfg.queries.positives = cfg.queries.negatives = 64;
  BatchLoader one(*source, 28, cfg, 4), three(*source, 28, cfg, 4, 0, 1, 3), none(*source, 28, cfg, 4, 0, 1, 0);
  // 0..4 in order (served from three threads, or prepared in get() with none), then a jump back to 2
  // (a resume) and on.
  for (int64_t step : {0, 1, 2, 3, 4, 2, 3, 7}) {
    CAPTURE(step);
    const Batch y = one.make(step);
    for (BatchLoader* loader : {&three, &none}) {
      const Batch x = loader->get(step);
      CHECK(to_vector(x.queries) == to_vector(y.queries));
      CHECK(to_vector(x.labels) == to_vector(y.labels));
      CHECK(to_vector(x.cameras[0].images[0]) == to_vector(y.cameras[0].images[0]));
    }
  }
  CHECK_THROWS_WITH_AS(BatchLoader(*source, 28, cfg, 4, 0, 1, -1), doctest::Contains("workers must be >= 0"), std::invalid_argument);
}

TEST_CASE("loader/camera dropout drops only non-front cameras, deterministically") {
  auto source = open_source("synth:seed=2,scenes=4");
  TrainConfig cfg;
  cfg.queries.positives = cfg.queries.negatives = 16;
  cfg.camera_dropout = 0.5;
  const data::Frame f = source->frame(0);
  int64_t dropped = 0;
  for (uint64_t key = 0; key < 8; ++key) {
    TrainSample s = make_sample(f, source->info(0), 28, cfg, 1, key);
    TrainSample again = make_sample(f, source->info(0), 28, cfg, 1, key);
    CHECK(s.cameras.images.size() == again.cameras.images.size());
    REQUIRE(s.cameras.front_index >= 0);
    dropped += int64_t(f.cameras.size()) - int64_t(s.cameras.images.size());
  }
  CHECK(dropped > 0);
  CHECK(dropped < 8 * int64_t(f.cameras.size() - 1));
}

TEST_CASE("loader/family=F trains on one rig family only") {
  auto all = open_source("synth:seed=2,scenes=32"), one = open_source("synth:seed=2,scenes=32,family=av2_7");
  REQUIRE(one->size() == all->size());
  const auto train = one->indices("train");
  REQUIRE(!train.empty());
  for (int64_t i : train) CHECK(one->info(i).family == "av2_7");
  for (int64_t i : all->indices("train"))  // every av2_7 training scene is still there, no other
    CHECK((all->info(i).family == "av2_7") == (std::find(train.begin(), train.end(), i) != train.end()));
  TrainConfig cfg;
  cfg.queries.positives = cfg.queries.negatives = 16;
  BatchLoader loader(*one, 28, cfg, 1);
  CHECK(loader.families() == std::vector<std::string>{"av2_7"});
}

TEST_CASE("loader/bad data specs are explained") {
  CHECK_THROWS_WITH_AS(open_source("synth:seed=1,scenez=2"), doctest::Contains("keys: seed, scenes, res, family"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(open_source("synth:seed=1,family=kitti"), doctest::Contains("bad or unknown setting 'family=kitti'"), std::invalid_argument);
  CHECK_THROWS_WITH_AS(open_source("/no/such/folder"), doctest::Contains("/no/such/folder: no such folder"), std::runtime_error);
}

TEST_CASE("loader/the synthetic frame cache returns the frames a fresh render gives, within its budget") {
  auto cached = open_source("synth:seed=2,scenes=4"), fresh = open_source("synth:seed=2,scenes=4,cache=0");
  for (int pass = 0; pass < 2; ++pass)
    for (int64_t i = 0; i < 4; ++i) {
      const data::Frame a = cached->frame(i), b = fresh->frame(i);
      CHECK(to_vector(a.points) == to_vector(b.points));
      CHECK(to_vector(a.ray_origins) == to_vector(b.ray_origins));
      REQUIRE(a.cameras.size() == b.cameras.size());
      for (size_t c = 0; c < a.cameras.size(); ++c) CHECK(to_vector(a.cameras[c].image) == to_vector(b.cameras[c].image));
    }
  // The cache hands out the kept frame itself (the same storage); cache=0 renders again.
  CHECK(cached->frame(1).points.raw_data() == cached->frame(1).points.raw_data());
  CHECK(fresh->frame(1).points.raw_data() != fresh->frame(1).points.raw_data());
  CHECK_THROWS_WITH_AS(open_source("synth:seed=1,cache=-1"), doctest::Contains("cache must be >= 0"), std::invalid_argument);
}

TEST_CASE("loader/a folder source keeps its frames: a revisit reads no files") {
  const auto dir = test::shared_path("data/nuscenes-sample");
  auto source = open_source(dir.string());
  const data::Frame first = source->frame(0), again = source->frame(0), fresh = data::load_frame(dir);
  CHECK(again.points.raw_data() == first.points.raw_data());  // the kept frame itself
  CHECK(to_vector(first.points) == to_vector(fresh.points));
  REQUIRE(first.cameras.size() == fresh.cameras.size());
  for (size_t c = 0; c < first.cameras.size(); ++c) CHECK(to_vector(first.cameras[c].image) == to_vector(fresh.cameras[c].image));
}
