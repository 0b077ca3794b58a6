// The teaching docs stay true to the code: every docs/derivations/ page a source file links exists,
// every page is linked, every test a page names exists, and every file and function the tour
// (docs/tour.md) cites is there. A rename in the code breaks this test, not the reader.
#include <doctest/doctest.h>

#include <filesystem>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <sstream>
#include <string>
#include <vector>

namespace fs = std::filesystem;

namespace {

const fs::path kRoot = VIGT_SOURCE_DIR;

std::string read(const fs::path& p) {
  std::ifstream in(p, std::ios::binary);
  REQUIRE_MESSAGE(in, p.string() << ": cannot read");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}

std::vector<fs::path> sources(const std::vector<std::string>& dirs, const std::set<std::string>& exts) {
  std::vector<fs::path> out;
  for (const auto& d : dirs) {
    if (!fs::exists(kRoot / d)) continue;
    for (const auto& e : fs::recursive_directory_iterator(kRoot / d))
      if (e.is_regular_file() && exts.count(e.path().extension().string())) out.push_back(e.path());
  }
  return out;
}

// Every test name the suite defines: TEST_CASE("...") literals, the three cases each
// VIGT_OP_TEST("id", ...) expands to, and CTest names from add_test(NAME ...).
struct TestNames {
  std::set<std::string> names;
  TestNames() {
    const std::regex test_case(R"re(TEST_CASE\("((?:[^"\\]|\\.)*)"\))re");
    const std::regex op_test(R"re(VIGT_OP_TEST\("([^"]*)")re");
    const std::regex add_test(R"re(add_test\(NAME\s+([^\s)]+))re");
    for (const auto& f : sources({"tests"}, {".cpp", ".h"})) {
      const std::string text = read(f);
      for (std::sregex_iterator it(text.begin(), text.end(), test_case), end; it != end; ++it) names.insert((*it)[1]);
      for (std::sregex_iterator it(text.begin(), text.end(), op_test), end; it != end; ++it)
        for (const char* kind : {"forward", "gradcheck", "noncontiguous"}) names.insert("op/" + (*it)[1].str() + "/" + kind);
    }
    for (const auto& f : sources({"tests", "examples"}, {".txt"})) {
      const std::string text = read(f);
      for (std::sregex_iterator it(text.begin(), text.end(), add_test), end; it != end; ++it) names.insert((*it)[1]);
    }
  }
  bool has(const std::string& n) const { return names.count(n) > 0; }
};

// The list items of a page's "## Checked by" section: "- `test name`..." (several per item allowed).
std::vector<std::string> checked_by(const std::string& page) {
  std::vector<std::string> out;
  const size_t at = page.find("\n## Checked by");
  if (at == std::string::npos) return out;
  std::istringstream in(page.substr(at + 1));
  std::string line;
  std::getline(in, line);  // the heading
  const std::regex name("`([^`]+)`");
  while (std::getline(in, line)) {
    if (line.rfind("## ", 0) == 0) break;
    if (line.rfind("- ", 0) != 0) continue;
    // Names before the first ':' (what follows explains them).
    const std::string head = line.substr(0, line.find(": "));
    for (std::sregex_iterator it(head.begin(), head.end(), name), end; it != end; ++it) out.push_back((*it)[1]);
  }
  return out;
}

}  // namespace

TEST_CASE("docs/the test-name scanner knows real names and rejects made-up ones") {
  const TestNames t;
  CHECK(t.has("op/softmax/gradcheck"));                  // from VIGT_OP_TEST("softmax", ...)
  CHECK(t.has("op/softmax backward rows sum to zero"));  // a TEST_CASE literal
  CHECK(t.has("examples/attention"));                    // a CTest add_test
  CHECK_FALSE(t.has("op/softmax/made-up"));
  CHECK_FALSE(t.has("op/no_such_op/gradcheck"));
  const auto names = checked_by("x\n## Checked by\n\n- `a b`: why `not this`\n- `c`, `d`\n\n## Next\n- `e`\n");
  CHECK(names == std::vector<std::string>{"a b", "c", "d"});
}

TEST_CASE("docs/derivation links in the sources point at existing pages, and every page is linked") {
  const std::regex link(R"(docs/derivations/[A-Za-z0-9_\-]+\.md)");
  std::map<std::string, std::vector<std::string>> linked;  // page -> files linking it
  for (const auto& f : sources({"tensor", "kernels", "autograd", "nn", "vigt", "data", "examples", "bench"}, {".h", ".cpp", ".cu", ".cuh"})) {
    const std::string text = read(f);
    for (std::sregex_iterator it(text.begin(), text.end(), link), end; it != end; ++it)
      linked[(*it)[0]].push_back(fs::relative(f, kRoot).string());
  }
  // The eight pages of issue 11, at least: a scan that finds nothing must not pass.
  CHECK(linked.size() >= 8);
  for (const auto& [page, files] : linked) CHECK_MESSAGE(fs::exists(kRoot / page), files[0] << " links " << page << ", which does not exist");
  for (const auto& e : fs::directory_iterator(kRoot / "docs/derivations")) {
    if (e.path().extension() != ".md") continue;
    const std::string page = "docs/derivations/" + e.path().filename().string();
    CHECK_MESSAGE(linked.count(page), page << " is linked from no kernel or op source file");
  }
}

TEST_CASE("docs/every test a derivation page names exists in tests/") {
  const TestNames t;
  int pages = 0;
  for (const auto& e : fs::directory_iterator(kRoot / "docs/derivations")) {
    if (e.path().extension() != ".md") continue;
    ++pages;
    const auto names = checked_by(read(e.path()));
    CHECK_MESSAGE(!names.empty(), e.path().filename().string() << ": no '## Checked by' list of tests");
    for (const auto& n : names) CHECK_MESSAGE(t.has(n), e.path().filename().string() << " names the test '" << n << "', which tests/ does not define");
  }
  CHECK(pages >= 8);
}

TEST_CASE("docs/every file and function the tour cites exists") {
  // Each stop of docs/tour.md has a line "**Where:** `path` `name`, `name`...": the path must exist
  // and every name after it must occur in that file (as written, e.g. `ViGT::encode` or `backward_typed`).
  const std::string tour = read(kRoot / "docs/tour.md");
  std::istringstream in(tour);
  std::string line;
  int stops = 0;
  const std::regex tick("`([^`]+)`");
  while (std::getline(in, line)) {
    if (line.rfind("**Where:**", 0) != 0) continue;
    std::vector<std::string> items;
    for (std::sregex_iterator it(line.begin(), line.end(), tick), end; it != end; ++it) items.push_back((*it)[1]);
    REQUIRE_MESSAGE(!items.empty(), "tour: a Where line without names: " << line);
    ++stops;
    const fs::path file = kRoot / items[0];
    REQUIRE_MESSAGE(fs::exists(file), "tour cites " << items[0] << ", which does not exist");
    const std::string text = read(file);
    for (size_t i = 1; i < items.size(); ++i) {
      // A qualified name Class::member is written that way in definitions; look for its last part
      // after the class, or for the whole name.
      std::string name = items[i];
      if (name.size() > 2 && name.substr(name.size() - 2) == "()") name.resize(name.size() - 2);
      bool found = text.find(name) != std::string::npos;
      if (!found && name.find("::") != std::string::npos) found = text.find(name.substr(name.rfind("::") + 2)) != std::string::npos;
      CHECK_MESSAGE(found, "tour cites `" << items[i] << "` in " << items[0] << ", which does not contain it");
    }
  }
  CHECK(stops >= 10);
}
