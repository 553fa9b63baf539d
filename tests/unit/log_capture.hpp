// The runner's log as a test sees it: a capturing default logger. spdlog's registry is
// libspdlog's, shared with libkestrel, so a test that includes this links spdlog::spdlog.
#pragma once

#include <spdlog/sinks/ostream_sink.h>
#include <spdlog/spdlog.h>

#include <memory>
#include <sstream>
#include <string>
#include <vector>

namespace kestrel::test {

// While alive, the default logger writes "[level] message" lines to a string, at `global`
// (the runner's --log-level LEVEL).
class LogCapture {
 public:
  explicit LogCapture(spdlog::level::level_enum global)
      : previous_(spdlog::default_logger()),
        logger_(std::make_shared<spdlog::logger>(
            "test", std::make_shared<spdlog::sinks::ostream_sink_mt>(out_))) {
    logger_->set_level(global);
    logger_->set_pattern("[%l] %v");
    spdlog::set_default_logger(logger_);
  }
  // The capture's logger lives on past the restore, to the end of the destructor: a thread
  // that took it as the default just before (a library's own, logging late) has that long.
  ~LogCapture() { spdlog::set_default_logger(previous_); }
  LogCapture(const LogCapture&) = delete;
  LogCapture& operator=(const LogCapture&) = delete;

  // Every line so far, in order. Read once the threads that log are done.
  std::vector<std::string> lines() const {
    std::vector<std::string> v;
    std::istringstream in(out_.str());
    for (std::string l; std::getline(in, l);) v.push_back(l);
    return v;
  }
  // The lines that start with `prefix`, with the prefix cut off.
  std::vector<std::string> of(const std::string& prefix) const {
    std::vector<std::string> v;
    for (const auto& l : lines()) {
      if (l.rfind(prefix, 0) == 0) v.push_back(l.substr(prefix.size()));
    }
    return v;
  }
  std::string text() const { return out_.str(); }

 private:
  std::ostringstream out_;
  std::shared_ptr<spdlog::logger> previous_, logger_;
};

}  // namespace kestrel::test
