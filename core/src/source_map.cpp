// Byte offsets of every value in a JSON text, so that errors found after parsing (a param
// out of range, say) still name the line and column of the offending value. The same pass
// finds what nlohmann's parser accepts silently or cannot survive: a key given twice in one
// object (the later would win unseen), and nesting so deep that recursive code over the parsed
// value (dump, destruction, our own checks) would overflow the stack.
#include <algorithm>
#include <string_view>

#include "kestrel/graph.hpp"

namespace kestrel {

namespace {

bool is_ws(char c) { return c == ' ' || c == '\t' || c == '\r' || c == '\n'; }

// One open object or array. Frames live in a vector, not on the call stack: the text decides
// how deep it goes, and the scan must survive any text (it runs before the parser judges it).
struct Frame {
  bool object = false;
  std::string pointer;
  std::size_t index = 0;                                 // arrays: the element being read
  bool want_key = true;                                  // objects: a key comes next
  std::string key;                                       // objects: the member being read
  std::map<std::string, std::size_t, std::less<>> keys;  // objects: key -> offset of first
};

class Scanner {
 public:
  Scanner(const std::string& t, std::map<std::string, std::size_t>& offsets,
          std::vector<SourceMap::Duplicate>& duplicates, std::optional<std::size_t>& too_deep)
      : t_(t), offsets_(offsets), duplicates_(duplicates), too_deep_(too_deep) {}

  // Tolerant of malformed text: every step consumes at least one byte, so it ends.
  void scan() {
    std::vector<Frame> stack;
    std::size_t skipped = 0;  // levels open beyond kMaxNesting, scanned but not recorded
    while (i_ < t_.size()) {
      const char c = t_[i_];
      if (is_ws(c)) {
        ++i_;
      } else if (skipped > 0) {
        if (c == '"') {
          skip_string();
        } else {
          if (c == '{' || c == '[') ++skipped;
          if (c == '}' || c == ']') --skipped;
          ++i_;
        }
      } else if (c == '}' || c == ']') {
        if (!stack.empty()) stack.pop_back();
        ++i_;
      } else if (c == ',') {
        if (!stack.empty()) {
          Frame& f = stack.back();
          if (f.object)
            f.want_key = true;
          else
            ++f.index;
        }
        ++i_;
      } else if (c == ':') {
        ++i_;
      } else if (!stack.empty() && stack.back().object && stack.back().want_key) {
        Frame& f = stack.back();
        if (c != '"') {
          ++i_;  // not a key: malformed, the parser says where
          continue;
        }
        const std::size_t at = i_;
        f.key = read_string();
        f.want_key = false;
        auto [it, fresh] = f.keys.emplace(f.key, at);
        if (!fresh) duplicates_.push_back({f.pointer + "/" + escape(f.key), f.key, it->second, at});
      } else {
        std::string pointer;
        if (!stack.empty()) {
          const Frame& f = stack.back();
          pointer = f.pointer + "/" + (f.object ? escape(f.key) : std::to_string(f.index));
        }
        offsets_.insert_or_assign(pointer, i_);  // a repeated key: the value the parser keeps
        if (c == '{' || c == '[') {
          if (stack.size() >= kMaxNesting) {
            if (!too_deep_) too_deep_ = i_;
            skipped = 1;
          } else {
            Frame& f = stack.emplace_back();
            f.object = c == '{';
            f.pointer = std::move(pointer);
          }
          ++i_;
        } else if (c == '"') {
          skip_string();
        } else {  // a number or a literal; c itself is none of the stop bytes
          while (i_ < t_.size() &&
                 std::string_view(",:[]{}\" \t\r\n").find(t_[i_]) == std::string_view::npos)
            ++i_;
        }
      }
    }
  }

 private:
  void skip_string() {
    ++i_;
    while (i_ < t_.size() && t_[i_] != '"') i_ += t_[i_] == '\\' ? 2 : 1;
    ++i_;
  }
  static int hex(char c) {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  }
  // Four hex digits at `at`, or -1.
  long hex4(std::size_t at) const {
    if (at + 4 > t_.size()) return -1;
    long v = 0;
    for (std::size_t k = 0; k < 4; ++k) {
      int h = hex(t_[at + k]);
      if (h < 0) return -1;
      v = v * 16 + h;
    }
    return v;
  }
  static void utf8(std::string& s, unsigned long cp) {
    if (cp < 0x80) {
      s += char(cp);
    } else if (cp < 0x800) {
      s += char(0xC0 | (cp >> 6));
      s += char(0x80 | (cp & 0x3F));
    } else if (cp < 0x10000) {
      s += char(0xE0 | (cp >> 12));
      s += char(0x80 | ((cp >> 6) & 0x3F));
      s += char(0x80 | (cp & 0x3F));
    } else {
      s += char(0xF0 | (cp >> 18));
      s += char(0x80 | ((cp >> 12) & 0x3F));
      s += char(0x80 | ((cp >> 6) & 0x3F));
      s += char(0x80 | (cp & 0x3F));
    }
  }
  // A key as the parser reads it (escapes decoded), so that its pointer is the one later
  // checks build and two spellings of one key count as a repeat. At '"'.
  std::string read_string() {
    std::string s;
    ++i_;
    while (i_ < t_.size() && t_[i_] != '"') {
      if (t_[i_] != '\\' || i_ + 1 >= t_.size()) {
        s += t_[i_++];
        continue;
      }
      const char e = t_[i_ + 1];
      const char* simple = "\"\"\\\\//b\bf\fn\nr\rt\t";
      const char* hit = nullptr;
      for (const char* p = simple; *p; p += 2) {
        if (*p == e) hit = p;
      }
      if (hit) {
        s += hit[1];
        i_ += 2;
        continue;
      }
      long cp = e == 'u' ? hex4(i_ + 2) : -1;
      if (cp < 0) {  // not an escape the parser accepts: it reports the text, keep it raw
        s += t_[i_++];
        continue;
      }
      i_ += 6;
      if (cp >= 0xD800 && cp <= 0xDBFF && i_ + 1 < t_.size() && t_[i_] == '\\' &&
          t_[i_ + 1] == 'u') {
        long lo = hex4(i_ + 2);
        if (lo >= 0xDC00 && lo <= 0xDFFF) {
          cp = 0x10000 + ((cp - 0xD800) << 10) + (lo - 0xDC00);
          i_ += 6;
        }
      }
      utf8(s, static_cast<unsigned long>(cp));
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
  std::map<std::string, std::size_t>& offsets_;
  std::vector<SourceMap::Duplicate>& duplicates_;
  std::optional<std::size_t>& too_deep_;
  std::size_t i_ = 0;
};

}  // namespace

SourceMap::SourceMap(const std::string& text) {
  line_starts_.push_back(0);
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '\n') line_starts_.push_back(i + 1);
  }
  Scanner(text, offsets_, duplicates_, too_deep_).scan();
}

std::pair<int, int> SourceMap::line_col(std::size_t offset) const {
  if (line_starts_.empty()) return {1, 1};
  auto it = std::upper_bound(line_starts_.begin(), line_starts_.end(), offset);
  std::size_t line = static_cast<std::size_t>(it - line_starts_.begin());
  return {static_cast<int>(line), static_cast<int>(offset - line_starts_[line - 1] + 1)};
}

std::string SourceMap::at_offset(const std::string& file, std::size_t offset) const {
  auto [line, col] = line_col(offset);
  return file + ":" + std::to_string(line) + ":" + std::to_string(col);
}

std::string SourceMap::where(const std::string& file, const std::string& pointer) const {
  std::string p = pointer;
  for (;;) {
    auto it = offsets_.find(p);
    if (it != offsets_.end()) return at_offset(file, it->second);
    if (p.empty()) return file;
    auto slash = p.rfind('/');
    p.erase(slash == std::string::npos ? 0 : slash);
  }
}

}  // namespace kestrel
