// Byte offsets of every value in a JSON text, so that errors found after parsing (a param
// out of range, say) still name the line and column of the offending value.
#include <algorithm>

#include "kestrel/graph.hpp"

namespace kestrel {

namespace {

class Scanner {
 public:
  Scanner(const std::string& t, std::map<std::string, std::size_t>& out) : t_(t), out_(out) {}
  void value(const std::string& pointer) {
    ws();
    if (i_ >= t_.size()) return;
    out_[pointer] = i_;
    char c = t_[i_];
    if (c == '{') {
      ++i_;
      for (;;) {
        ws();
        if (i_ >= t_.size() || t_[i_] == '}') break;
        std::string key = string();
        ws();
        if (i_ < t_.size() && t_[i_] == ':') ++i_;
        value(pointer + "/" + escape(key));
        ws();
        if (i_ < t_.size() && t_[i_] == ',') ++i_;
      }
      ++i_;
    } else if (c == '[') {
      ++i_;
      for (std::size_t n = 0;; ++n) {
        ws();
        if (i_ >= t_.size() || t_[i_] == ']') break;
        value(pointer + "/" + std::to_string(n));
        ws();
        if (i_ < t_.size() && t_[i_] == ',') ++i_;
      }
      ++i_;
    } else if (c == '"') {
      string();
    } else {
      while (i_ < t_.size() && std::string_view(",]} \t\r\n").find(t_[i_]) == std::string::npos)
        ++i_;
    }
  }

 private:
  void ws() {
    while (i_ < t_.size() && std::string_view(" \t\r\n").find(t_[i_]) != std::string::npos) ++i_;
  }
  // Raw key text; graph keys never need unescaping to be found again.
  std::string string() {
    std::string s;
    if (i_ >= t_.size() || t_[i_] != '"') return s;
    ++i_;
    while (i_ < t_.size() && t_[i_] != '"') {
      if (t_[i_] == '\\' && i_ + 1 < t_.size()) s += t_[i_++];
      s += t_[i_++];
    }
    ++i_;
    return s;
  }
  static std::string escape(const std::string& key) {  // RFC 6901
    std::string out;
    for (char c : key) {
      if (c == '~')
        out += "~0";
      else if (c == '/')
        out += "~1";
      else
        out += c;
    }
    return out;
  }

  const std::string& t_;
  std::map<std::string, std::size_t>& out_;
  std::size_t i_ = 0;
};

}  // namespace

SourceMap::SourceMap(const std::string& text) {
  line_starts_.push_back(0);
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '\n') line_starts_.push_back(i + 1);
  }
  Scanner(text, offsets_).value("");
}

std::pair<int, int> SourceMap::line_col(std::size_t offset) const {
  if (line_starts_.empty()) return {1, 1};
  auto it = std::upper_bound(line_starts_.begin(), line_starts_.end(), offset);
  std::size_t line = static_cast<std::size_t>(it - line_starts_.begin());
  return {static_cast<int>(line), static_cast<int>(offset - line_starts_[line - 1] + 1)};
}

std::string SourceMap::where(const std::string& file, const std::string& pointer) const {
  std::string p = pointer;
  for (;;) {
    auto it = offsets_.find(p);
    if (it != offsets_.end()) {
      auto [line, col] = line_col(it->second);
      return file + ":" + std::to_string(line) + ":" + std::to_string(col);
    }
    if (p.empty()) return file;
    p.erase(p.rfind('/'));
  }
}

}  // namespace kestrel
