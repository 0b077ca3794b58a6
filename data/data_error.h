#pragma once
// DataError: the one exception type the data layer throws for bad input on disk (a missing or
// corrupt file, a malformed calibration, non-finite points). Its message always names the file and
// the problem, so a training run that meets a broken frame can say which one.
#include <stdexcept>
#include <string>

namespace vigt::data {

class DataError : public std::runtime_error {
 public:
  DataError(const std::string& file, const std::string& problem)
      : std::runtime_error(file + ": " + problem), file_(file), problem_(problem) {}
  const std::string& file() const { return file_; }
  const std::string& problem() const { return problem_; }

 private:
  std::string file_;
  std::string problem_;
};

}  // namespace vigt::data
