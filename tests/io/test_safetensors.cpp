// safetensors: the official fixtures read correctly, our files round-trip bit for bit and are
// deterministic, writes are atomic, and every kind of corrupt file is refused with its path named.
// Corrupt files are written into a fresh temp dir per test, never into shared/.
#include <doctest/doctest.h>
#include <sys/resource.h>
#include <unistd.h>

#include <csignal>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>

#include "tests/shared_path.h"
#include "tensor/half.h"
#include "tensor/random.h"
#include "tensor/safetensors.h"
#include "tensor/view.h"

using namespace vigt;
namespace fs = std::filesystem;

namespace {

const std::string kMicro = "fixtures/official-micro/";

// A fresh directory under the system temp dir, removed with everything in it at scope exit.
struct TempDir {
  fs::path dir;
  TempDir() {
    static int counter = 0;
    dir = fs::temp_directory_path() / ("vigt-test-io-" + std::to_string(::getpid()) + "-" + std::to_string(counter++));
    fs::remove_all(dir);
    fs::create_directories(dir);
  }
  ~TempDir() {
    std::error_code ec;
    fs::remove_all(dir, ec);
  }
  std::string file(const std::string& name) const { return (dir / name).string(); }
};

std::string read_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  REQUIRE(in.good());
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), std::streamsize(bytes.size()));
  REQUIRE(out.good());
}

// A safetensors file from a literal header (its length is the u64 prefix) and `data_bytes` bytes.
std::string make_file(const std::string& header, size_t data_bytes) {
  std::string out(8, '\0');
  const uint64_t n = header.size();
  std::memcpy(out.data(), &n, 8);
  out += header;
  for (size_t i = 0; i < data_bytes; ++i) out.push_back(char(i * 37 + 11));
  return out;
}

// The message SafetensorsFile::open throws for `path`, or "" when it opens.
std::string open_error(const std::string& path) {
  try {
    SafetensorsFile::open(path);
  } catch (const SafetensorsError& e) {
    return e.what();
  }
  return "";
}

// Writes the file, expects open() to refuse it with a message naming the path and `fragment`.
void check_rejected(const TempDir& tmp, const std::string& bytes, const std::string& fragment) {
  const std::string p = tmp.file("corrupt.safetensors");
  write_bytes(p, bytes);
  const std::string msg = open_error(p);
  INFO("message: ", msg);
  CHECK(!msg.empty());
  CHECK(msg.find(p) != std::string::npos);
  CHECK(msg.find(fragment) != std::string::npos);
}

// The tensor's elements as raw bytes, row-major.
std::string tensor_bytes(const Tensor& t) {
  Tensor c = contiguous_copy(t);
  return std::string(static_cast<const char*>(c.raw_data()), size_t(c.numel()) * c.element_size());
}

// A tensor whose bytes are arbitrary bit patterns (for f16/bf16/f32/f64 that includes NaNs with
// payloads, infinities and subnormals), so a round trip through any float conversion would show.
Tensor random_bits(const Shape& shape, DType dtype, uint64_t seed) {
  Tensor t = empty(shape, dtype);
  Generator gen(seed);
  auto* p = static_cast<uint8_t*>(t.raw_data());
  for (int64_t i = 0; i < t.numel() * int64_t(t.element_size()); ++i) p[i] = uint8_t(gen.next_u64());
  return t;
}

const std::string kValidHeader = R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})";

}  // namespace

// --- the official fixtures -----------------------------------------------------------------------

TEST_CASE("io/fixture weights: every parameter, F32, shapes consistent with io and adamw") {
  const SafetensorsFile w = SafetensorsFile::open(test::shared_path(kMicro + "weights.safetensors").string());
  // The expected counts come from config.json ("573825 parameters in 279 tensors"), not from us.
  std::ifstream cfg_in(test::shared_path(kMicro + "config.json"));
  REQUIRE(cfg_in.good());
  const auto cfg = nlohmann::json::parse(cfg_in);
  long long n_params = 0, n_tensors = 0;
  REQUIRE(std::sscanf(cfg["sizes_in_words"]["parameters"].get<std::string>().c_str(), "%lld parameters in %lld tensors",
                      &n_params, &n_tensors) == 2);
  const auto names = w.names();
  CHECK(int64_t(names.size()) == n_tensors);
  int64_t total = 0;
  for (const auto& name : names) {
    CHECK(w.dtype(name) == DType::f32);
    const Tensor t = w.get(name);
    CHECK(t.dtype() == DType::f32);
    CHECK(t.shape() == w.shape(name));
    CHECK(t.is_contiguous());
    total += t.numel();
  }
  CHECK(total == n_params);
  CHECK(w.metadata().at("variant") == "official-micro");

  // Every trainable parameter has a grad/ entry of its shape in io.safetensors, and the frozen ones
  // appear in adamw.safetensors: the state dict assembled from the other two files matches.
  const SafetensorsFile io = SafetensorsFile::open(test::shared_path(kMicro + "io.safetensors").string());
  const SafetensorsFile aw = SafetensorsFile::open(test::shared_path(kMicro + "adamw.safetensors").string());
  std::map<std::string, Shape> expected;
  for (const auto& name : io.names())
    if (name.rfind("grad/model.", 0) == 0) expected[name.substr(5)] = io.shape(name);
  for (const auto& frozen : cfg["frozen_parameters"]) {
    const std::string key = frozen.get<std::string>();
    expected[key] = aw.shape("adamw1/" + key);
  }
  CHECK(int64_t(expected.size()) == n_tensors);
  CHECK_NOTHROW(check_state_dict(expected, w));
  for (const auto& key : cfg["adamw_keys"]) CHECK(aw.contains("adamw2/" + key.get<std::string>()));
}

TEST_CASE("io/fixture io: u8 images, 0-d loss, values consistent with each other") {
  const SafetensorsFile io = SafetensorsFile::open(test::shared_path(kMicro + "io.safetensors").string());
  const Tensor u8 = io.get("images_u8");
  CHECK(u8.dtype() == DType::u8);
  CHECK(u8.shape() == Shape{6, 3, 56, 99});
  const Tensor loss = io.get("loss");
  CHECK(loss.dtype() == DType::f32);
  CHECK(loss.dim() == 0);
  CHECK(loss.numel() == 1);

  // images_norm = (u8 * float(1/255) - mean[c]) / std[c] in float32 (fixture README). Recomputing it
  // from the U8 bytes checks both dtypes' data are read from the right offsets. Same float32 ops
  // in the same order are exact; 1e-6 leaves room for a compiler contracting into an FMA.
  const Tensor norm = io.get("images_norm");
  const float mean[3] = {0.485f, 0.456f, 0.406f}, stdv[3] = {0.229f, 0.224f, 0.225f};
  const uint8_t* px = u8.data<uint8_t>();
  const float* nv = norm.data<float>();
  const int64_t plane = 56 * 99;
  double worst = 0;
  for (int64_t i = 0; i < u8.numel(); ++i) {
    const int c = int((i / plane) % 3);
    const float x = (float(px[i]) * (1.0f / 255.0f) - mean[c]) / stdv[c];
    worst = std::max(worst, std::abs(double(x) - double(nv[i])));
  }
  CHECK(worst < 1e-6);

  // loss = mean BCE-with-logits(logits, labels): 4096 terms summed in double, against a float32
  // reference whose own rounding is ~1e-7 relative (README noise floor); 1e-5 relative is ample.
  const Tensor logits = io.get("decoder/logits"), labels = io.get("labels");
  REQUIRE(logits.numel() == labels.numel());
  double sum = 0;
  for (int64_t i = 0; i < logits.numel(); ++i) {
    const double z = logits.data<float>()[i], y = labels.data<uint8_t>()[i];
    sum += std::max(z, 0.0) - z * y + std::log1p(std::exp(-std::abs(z)));
  }
  const double bce = sum / double(logits.numel());
  CHECK(std::abs(bce - loss.item()) < 1e-5 * std::abs(bce));
}

TEST_CASE("io/zero-copy views keep the map alive and share memory") {
  const std::string p = test::shared_path(kMicro + "weights.safetensors").string();
  Tensor kept;
  std::vector<double> values;
  {
    const SafetensorsFile f = SafetensorsFile::open(p);
    const std::string name = f.names().back();
    const Tensor a = f.get(name), b = f.get(name);
    CHECK(a.raw_data() == b.raw_data());  // both views of the same mapped bytes, no copy
    CHECK(reinterpret_cast<uintptr_t>(a.raw_data()) % 4 == 0);
    kept = a;
    values = to_vector(a);
  }
  // The SafetensorsFile is gone; the view's storage still holds the map.
  CHECK(to_vector(kept) == values);
  const auto all = load_safetensors(p);
  CHECK(all.size() == SafetensorsFile::open(p).names().size());
}

TEST_CASE("io/misaligned data is copied into an aligned tensor") {
  TempDir tmp;
  // Header length 57 (not a multiple of 4 or 8): the reference reader accepts any length, so must we.
  std::string header = R"({"d":{"dtype":"F64","shape":[2],"data_offsets":[0,16]},"f":{"dtype":"F32","shape":[3],"data_offsets":[16,28]}})";
  while ((8 + header.size()) % 8 != 3) header += ' ';
  std::string bytes = make_file(header, 0);
  const double d[2] = {1.25, -3.5};
  const float f[3] = {0.5f, 2.0f, -7.0f};
  bytes.append(reinterpret_cast<const char*>(d), 16);
  bytes.append(reinterpret_cast<const char*>(f), 12);
  const std::string p = tmp.file("misaligned.safetensors");
  write_bytes(p, bytes);
  const SafetensorsFile file = SafetensorsFile::open(p);
  const Tensor td = file.get("d"), tf = file.get("f");
  CHECK(reinterpret_cast<uintptr_t>(td.raw_data()) % 8 == 0);
  CHECK(reinterpret_cast<uintptr_t>(tf.raw_data()) % 4 == 0);
  CHECK(to_vector(td) == std::vector<double>{1.25, -3.5});
  CHECK(to_vector(tf) == std::vector<double>{0.5, 2.0, -7.0});
}

// --- writing -------------------------------------------------------------------------------------

TEST_CASE("io/round trip is bitwise for every dtype, 0-d and empty tensors") {
  TempDir tmp;
  std::vector<std::pair<std::string, Tensor>> tensors;
  uint64_t seed = 1;
  for (DType t : {DType::f32, DType::f64, DType::f16, DType::bf16, DType::i32, DType::i64, DType::u8}) {
    tensors.emplace_back(std::string("x_") + dtype_name(t), random_bits({3, 5, 7}, t, seed++));
    tensors.emplace_back(std::string("scalar_") + dtype_name(t), random_bits({}, t, seed++));
    tensors.emplace_back(std::string("empty_") + dtype_name(t), random_bits({0, 4}, t, seed++));
  }
  const std::string p = tmp.file("all.safetensors");
  save_safetensors(p, tensors, {{"k", "v"}, {"format", "pt"}});
  const SafetensorsFile f = SafetensorsFile::open(p);
  CHECK(f.names().size() == tensors.size());
  CHECK(f.metadata() == std::map<std::string, std::string>{{"k", "v"}, {"format", "pt"}});
  for (const auto& [name, t] : tensors) {
    INFO(name);
    const Tensor r = f.get(name);
    CHECK(r.dtype() == t.dtype());
    CHECK(r.shape() == t.shape());
    CHECK(tensor_bytes(r) == tensor_bytes(t));
    CHECK(reinterpret_cast<uintptr_t>(r.raw_data()) % r.element_size() == 0);  // our layout keeps views aligned
  }
}

TEST_CASE("io/non-contiguous inputs are written contiguous") {
  TempDir tmp;
  const Tensor base = arange(0, 60, 1, DType::f32);
  const Tensor grid = view::reshape_view(base, {3, 4, 5});
  const Tensor transposed = view::transpose(grid, 0, 2);                // [5, 4, 3]
  const Tensor strided = view::slice(grid, 2, 1, 5, 2);                 // [3, 4, 2], step 2
  const Tensor expanded = view::expand(view::reshape_view(arange(0, 3, 1, DType::f64), {3, 1}), {3, 4});
  const Tensor half = view::transpose(random_bits({4, 6}, DType::bf16, 99), 0, 1);
  REQUIRE(!transposed.is_contiguous());
  REQUIRE(!strided.is_contiguous());
  REQUIRE(!expanded.is_contiguous());
  REQUIRE(!half.is_contiguous());
  const std::vector<std::pair<std::string, Tensor>> tensors = {
      {"transposed", transposed}, {"strided", strided}, {"expanded", expanded}, {"half", half}};
  const std::string p = tmp.file("views.safetensors");
  save_safetensors(p, tensors);
  const SafetensorsFile f = SafetensorsFile::open(p);
  for (const auto& [name, t] : tensors) {
    INFO(name);
    const Tensor r = f.get(name);
    CHECK(r.shape() == t.shape());
    CHECK(r.is_contiguous());
    CHECK(tensor_bytes(r) == tensor_bytes(t));
  }
  CHECK(to_vector(f.get("transposed")) == to_vector(transposed));  // row-major order of the view, not of the storage
}

TEST_CASE("io/files are deterministic and laid out like the reference writer's") {
  TempDir tmp;
  // Name order (a, b, c, z) differs from the reference order, so the test tells them apart.
  const std::vector<std::pair<std::string, Tensor>> a = {{"a", random_bits({5}, DType::u8, 1)},
                                                         {"b", random_bits({3}, DType::f32, 2)},
                                                         {"z", random_bits({2, 2}, DType::f64, 3)},
                                                         {"c", random_bits({3}, DType::bf16, 4)}};
  const std::vector<std::pair<std::string, Tensor>> reversed(a.rbegin(), a.rend());
  save_safetensors(tmp.file("1.safetensors"), a, {{"m", "1"}});
  save_safetensors(tmp.file("2.safetensors"), reversed, {{"m", "1"}});
  const std::string b1 = read_bytes(tmp.file("1.safetensors"));
  CHECK(b1 == read_bytes(tmp.file("2.safetensors")));
  uint64_t n = 0;
  std::memcpy(&n, b1.data(), 8);
  CHECK(n % 8 == 0);
  // Larger elements first, then by name: z (8 bytes), b (4), c (2), a (1).
  CHECK(SafetensorsFile::open(tmp.file("1.safetensors")).names() == std::vector<std::string>{"z", "b", "c", "a"});
  const auto header = nlohmann::json::parse(b1.substr(8, n));
  CHECK(header["z"]["data_offsets"] == nlohmann::json::array({0, 32}));
  CHECK(header["a"]["data_offsets"] == nlohmann::json::array({50, 55}));
  // The padding is spaces after the JSON, fewer than 8 of them.
  const std::string text = b1.substr(8, n);
  const size_t json_end = text.find_last_of('}') + 1;
  CHECK(text.find_first_not_of(' ', json_end) == std::string::npos);
  CHECK(n - json_end < 8);
  CHECK(b1.compare(8, 16, R"({"__metadata__":)") == 0);  // metadata first, as the reference writer puts it
  CHECK(b1.size() == 8 + n + 55);
}

TEST_CASE("io/fixtures re-written by us read back identical") {
  TempDir tmp;
  for (const char* name : {"weights.safetensors", "io.safetensors", "adamw.safetensors"}) {
    INFO(name);
    const std::string src = test::shared_path(kMicro + name).string();
    const SafetensorsFile orig = SafetensorsFile::open(src);
    std::vector<std::pair<std::string, Tensor>> tensors;
    for (const auto& n : orig.names()) tensors.emplace_back(n, orig.get(n));
    const std::string dst = tmp.file(name);
    save_safetensors(dst, tensors, orig.metadata());
    const SafetensorsFile back = SafetensorsFile::open(dst);
    CHECK(back.names() == orig.names());  // the fixture writer used the reference order too
    CHECK(back.metadata() == orig.metadata());
    for (const auto& n : orig.names()) {
      CHECK(back.dtype(n) == orig.dtype(n));
      CHECK(back.shape(n) == orig.shape(n));
      CHECK(tensor_bytes(back.get(n)) == tensor_bytes(orig.get(n)));
    }
    // Same order and no gaps: the data sections are byte-identical (only the header's metadata
    // key order may differ).
    const std::string a = read_bytes(src), b = read_bytes(dst);
    uint64_t na = 0, nb = 0;
    std::memcpy(&na, a.data(), 8);
    std::memcpy(&nb, b.data(), 8);
    CHECK(a.compare(8 + na, std::string::npos, b, 8 + nb, std::string::npos) == 0);
  }
}

TEST_CASE("io/a failed write names the path and leaves the previous file intact") {
  TempDir tmp;
  const std::string p = tmp.file("model.safetensors");
  save_safetensors(p, {{"old", full({4}, 1.0)}});
  const std::string before = read_bytes(p);

  // Simulate a full disk: a file-size limit makes write() fail with EFBIG past 4 KiB (SIGXFSZ,
  // which would kill us, ignored). The limit is restored before any check can bail out.
  struct rlimit old_limit {};
  REQUIRE(getrlimit(RLIMIT_FSIZE, &old_limit) == 0);
  auto old_handler = std::signal(SIGXFSZ, SIG_IGN);
  struct rlimit small = old_limit;
  small.rlim_cur = 4096;
  REQUIRE(setrlimit(RLIMIT_FSIZE, &small) == 0);
  std::string msg;
  try {
    save_safetensors(p, {{"new", zeros({100000})}});
  } catch (const SafetensorsError& e) {
    msg = e.what();
  }
  setrlimit(RLIMIT_FSIZE, &old_limit);
  std::signal(SIGXFSZ, old_handler);

  INFO("message: ", msg);
  CHECK(msg.find(p) != std::string::npos);
  CHECK(msg.find("write failed") != std::string::npos);
  CHECK(read_bytes(p) == before);
  CHECK(SafetensorsFile::open(p).contains("old"));
  int files = 0;
  for ([[maybe_unused]] const auto& entry : fs::directory_iterator(tmp.dir)) ++files;
  CHECK(files == 1);  // the temp file was removed

  const std::string nowhere = tmp.file("no/such/dir/x.safetensors");
  CHECK_THROWS_WITH_AS(save_safetensors(nowhere, {{"a", zeros({1})}}), doctest::Contains(nowhere.c_str()), SafetensorsError);
}

TEST_CASE("io/save rejects bad arguments") {
  TempDir tmp;
  const std::string p = tmp.file("bad.safetensors");
  CHECK_THROWS_WITH_AS(save_safetensors(p, {{"a", zeros({1})}, {"a", zeros({2})}}), doctest::Contains("duplicate tensor name 'a'"),
                       SafetensorsError);
  CHECK_THROWS_WITH_AS(save_safetensors(p, {{"__metadata__", zeros({1})}}), doctest::Contains(p.c_str()), SafetensorsError);
  CHECK_THROWS_WITH_AS(save_safetensors(p, {{"", zeros({1})}}), doctest::Contains("empty name"), SafetensorsError);
  CHECK_THROWS_WITH_AS(save_safetensors(p, {{"u", Tensor()}}), doctest::Contains("undefined"), SafetensorsError);
  CHECK(!fs::exists(p));
}

TEST_CASE("io/check_state_dict lists every missing, unexpected and mismatched key") {
  TempDir tmp;
  const std::string p = tmp.file("sd.safetensors");
  save_safetensors(p, {{"enc.w", zeros({4, 3})}, {"enc.b", zeros({4})}, {"extra.x", zeros({1})}, {"extra.y", zeros({2})}});
  const SafetensorsFile f = SafetensorsFile::open(p);
  CHECK_NOTHROW(check_state_dict({{"enc.w", {4, 3}}, {"enc.b", {4}}, {"extra.x", {1}}, {"extra.y", {2}}}, f));
  std::string msg;
  try {
    check_state_dict({{"enc.w", {3, 4}}, {"enc.b", {4}}, {"dec.w", {2}}, {"dec.b", {1}}}, f);
  } catch (const SafetensorsError& e) {
    msg = e.what();
  }
  INFO("message: ", msg);
  CHECK(msg.find(p) != std::string::npos);
  CHECK(msg.find("missing key: dec.w") != std::string::npos);
  CHECK(msg.find("missing key: dec.b") != std::string::npos);
  CHECK(msg.find("unexpected key: extra.x") != std::string::npos);
  CHECK(msg.find("unexpected key: extra.y") != std::string::npos);
  CHECK(msg.find("enc.w: expected [3, 4] vs found [4, 3]") != std::string::npos);
  CHECK(msg.find("enc.b:") == std::string::npos);  // matching keys are not reported
}

// --- corrupt files -------------------------------------------------------------------------------

TEST_CASE("io/reject: the valid base file used below opens") {
  TempDir tmp;
  const std::string p = tmp.file("base.safetensors");
  write_bytes(p, make_file(kValidHeader, 8));
  CHECK(open_error(p).empty());
  CHECK(SafetensorsFile::open(p).shape("a") == Shape{2});
}

TEST_CASE("io/reject: file shorter than 8 bytes") {
  TempDir tmp;
  check_rejected(tmp, "", "shorter than the 8-byte header length");
  check_rejected(tmp, std::string(7, '\0'), "shorter than the 8-byte header length");
  const std::string missing = tmp.file("does-not-exist.safetensors");
  CHECK(open_error(missing).find(missing) != std::string::npos);
}

TEST_CASE("io/reject: header length past the file or absurd") {
  TempDir tmp;
  std::string past = make_file(kValidHeader, 8);
  const uint64_t too_long = past.size() - 8 + 1;  // one byte more than the whole rest of the file
  std::memcpy(past.data(), &too_long, 8);
  check_rejected(tmp, past, "runs past the end of the file");
  std::string absurd = make_file(kValidHeader, 8);
  const uint64_t huge = 100'000'001;
  std::memcpy(absurd.data(), &huge, 8);
  check_rejected(tmp, absurd, "absurd");
  const uint64_t max = UINT64_MAX;
  std::memcpy(absurd.data(), &max, 8);
  check_rejected(tmp, absurd, "absurd");
}

TEST_CASE("io/reject: header not JSON or not an object") {
  TempDir tmp;
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32",)", 8), "not valid JSON");
  check_rejected(tmp, make_file(kValidHeader + " x", 8), "not valid JSON");
  check_rejected(tmp, make_file(std::string("{\"a\xff\":1}"), 8), "not valid JSON");  // invalid UTF-8
  check_rejected(tmp, make_file("[1, 2]", 0), "expected an object");
  check_rejected(tmp, make_file(R"("text")", 0), "expected an object");
}

TEST_CASE("io/reject: entry missing a field or of the wrong JSON type") {
  TempDir tmp;
  check_rejected(tmp, make_file(R"({"a":3})", 0), "tensor 'a': header entry is a JSON number");
  check_rejected(tmp, make_file(R"({"a":{"shape":[2],"data_offsets":[0,8]}})", 8), "no \"dtype\"");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","data_offsets":[0,8]}})", 8), "no \"shape\"");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2]}})", 8), "no \"data_offsets\"");
  check_rejected(tmp, make_file(R"({"a":{"dtype":5,"shape":[2],"data_offsets":[0,8]}})", 8), "\"dtype\" is a JSON number");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":"2","data_offsets":[0,8]}})", 8), "\"shape\" is a JSON string");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":"0"}})", 8), "\"data_offsets\" is \"0\"");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0]}})", 8), "expected [begin, end]");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8,8]}})", 8), "expected [begin, end]");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0.0,8]}})", 8), "expected [begin, end]");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"__metadata__":3})", 8),
                 "\"__metadata__\" is a JSON number");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"__metadata__":{"k":1}})", 8),
                 "\"__metadata__\" entry 'k'");
}

TEST_CASE("io/reject: unknown dtype, naming the tensor and the dtype") {
  TempDir tmp;
  for (const char* dt : {"BOOL", "F8_E4M3", "U16", "f32"}) {
    const std::string header = std::string(R"({"t1":{"dtype":")") + dt + R"(","shape":[2],"data_offsets":[0,8]}})";
    check_rejected(tmp, make_file(header, 8), std::string("tensor 't1': dtype \"") + dt + "\" is not supported");
  }
}

TEST_CASE("io/reject: negative, fractional or overflowing shape") {
  TempDir tmp;
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", 8), "not a non-negative integer");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2.5],"data_offsets":[0,8]}})", 8), "not a non-negative integer");
  // 2^62 * 4 elements: numel fits in 64 bits unsigned but not the byte count in 63.
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[4611686018427387904,4],"data_offsets":[0,8]}})", 8), "overflows");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"U8","shape":[18446744073709551615],"data_offsets":[0,8]}})", 8), "overflows");
}

TEST_CASE("io/reject: data_offsets size, order and bounds") {
  TempDir tmp;
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[3],"data_offsets":[0,8]}})", 8), "hold 8 bytes, but shape [3] of F32 needs 12");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[0],"data_offsets":[8,0]}})", 8), "end before they begin");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}})", 8), "run past the data section (8 bytes)");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]}})", 4), "run past the data section (4 bytes)");
}

TEST_CASE("io/reject: overlapping tensors and duplicate names") {
  TempDir tmp;
  check_rejected(tmp,
                 make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})", 12),
                 "'a' [0, 8) and 'b' [4, 12) overlap");
  // An empty tensor inside another one overlaps it too (the reference rejects it: it does not start
  // where the previous tensor ended).
  check_rejected(tmp,
                 make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"e":{"dtype":"F32","shape":[0],"data_offsets":[4,4]}})", 8),
                 "overlap");
  check_rejected(tmp,
                 make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"a":{"dtype":"F32","shape":[2],"data_offsets":[8,16]}})", 16),
                 "duplicate tensor name 'a'");
}

TEST_CASE("io/reject: data section not fully covered") {
  TempDir tmp;
  check_rejected(tmp,
                 make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"b":{"dtype":"F32","shape":[2],"data_offsets":[12,20]}})", 20),
                 "bytes [8, 12) of the data section, before tensor 'b', belong to no tensor");
  check_rejected(tmp, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[4,12]}})", 12), "bytes [0, 4)");
  check_rejected(tmp, make_file(kValidHeader, 12), "bytes [8, 12) at the end of the data section belong to no tensor");
  // Empty tensors at a tensor boundary and an empty header with no data are fine.
  const std::string ok = tmp.file("ok.safetensors");
  write_bytes(ok, make_file(R"({"a":{"dtype":"F32","shape":[2],"data_offsets":[0,8]},"e":{"dtype":"F32","shape":[0,3],"data_offsets":[8,8]}})", 8));
  CHECK(open_error(ok).empty());
  write_bytes(ok, make_file("{}", 0));
  CHECK(open_error(ok).empty());
}
