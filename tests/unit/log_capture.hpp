// The runner's log as a test sees it: a capturing default logger. spdlog's registry is
// libspdlog's, shared with libkestrel, so a test that includes this links spdlog::spdlog.
#pragma once

#include <spdlog/sinks/base_sink.h>
#include <spdlog/spdlog.h>

#include <memory>
#include <mutex>
#include <sstream>
#include <string>
#include <vector>

namespace kestrel::test {

// While alive, the default logger writes "[level] message" lines to a string, at `global`
// (the runner's --log-level LEVEL).
//
// A thread of a library (a GStreamer streaming thread, say) may log at any time, and may
// have taken the default logger (spdlog's raw pointer to it) just before the capture restores
// the previous one. So the text lives in the sink, every write and read of it is under the
// sink's lock, and the capture's logger and sink are kept to the end of the process: a late
// line is kept or lost, never written into freed memory or read while half written.
class LogCapture {
 public:
  explicit LogCapture(spdlog::level::level_enum global)
      : previous_(spdlog::default_logger()),
        sink_(std::make_shared<Sink>()),
        logger_(std::make_shared<spdlog::logger>("test", sink_)) {
    logger_->set_level(global);
    logger_->set_pattern("[%l] %v");
    spdlog::set_default_logger(logger_);
  }
  ~LogCapture() {
    spdlog::set_default_logger(previous_);
    static std::mutex mutex;
    static auto* kept = new std::vector<std::shared_ptr<spdlog::logger>>;  // never freed
    std::lock_guard lock(mutex);
    kept->push_back(std::move(logger_));
  }
  LogCapture(const LogCapture&) = delete;
  LogCapture& operator=(const LogCapture&) = delete;

  // Every line so far, in order.
  std::vector<std::string> lines() const {
    std::vector<std::string> v;
    std::istringstream in(text());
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
  std::string text() const { return sink_->text(); }

 private:
  class Sink final : public spdlog::sinks::base_sink<std::mutex> {
   public:
    std::string text() {
      std::lock_guard lock(this->mutex_);
      return text_;
    }

   protected:
    void sink_it_(const spdlog::details::log_msg& msg) override {
      spdlog::memory_buf_t line;
      this->formatter_->format(msg, line);
      text_.append(line.data(), line.size());
    }
    void flush_() override {}

   private:
    std::string text_;
  };

  std::shared_ptr<spdlog::logger> previous_;
  std::shared_ptr<Sink> sink_;
  std::shared_ptr<spdlog::logger> logger_;
};

}  // namespace kestrel::test
