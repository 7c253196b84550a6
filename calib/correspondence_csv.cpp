// Reading correspondence and pixel-pair CSV files, with errors that point at the file and line.
#include "calib/correspondence_csv.h"

#include <cctype>
#include <charconv>
#include <cmath>
#include <sstream>
#include <string_view>
#include <system_error>

#include "calib/error.h"
#include "calib/input_file.h"

namespace station::calib {

namespace {

using Columns = std::vector<std::string_view>;

const Columns kMonoColumns = {"X", "Y", "Z", "u", "v"};
const Columns kStereoColumns = {"X", "Y", "Z", "uL", "vL", "uR", "vR"};
const Columns kPairColumns = {"uL", "vL", "uR", "vR"};

// A parsed file before it is given meaning: which layout it has and its numeric rows.
struct Table {
  const Columns* layout = nullptr;
  std::vector<std::vector<double>> rows;
  std::vector<int> lines;
};

std::string_view trim(std::string_view s) {
  const size_t first = s.find_first_not_of(" \t");
  if (first == std::string_view::npos) return {};
  const size_t last = s.find_last_not_of(" \t");
  return s.substr(first, last - first + 1);
}

std::vector<std::string_view> split_fields(std::string_view line) {
  std::vector<std::string_view> fields;
  size_t start = 0;
  while (true) {
    const size_t comma = line.find(',', start);
    std::string_view field =
        trim(line.substr(start, comma == std::string_view::npos ? comma : comma - start));
    // Spreadsheets quote fields on export; the values here never contain commas, so removing
    // the quotes is all that CSV quoting needs.
    if (field.size() >= 2 && field.front() == '"' && field.back() == '"') {
      field = trim(field.substr(1, field.size() - 2));
    }
    fields.push_back(field);
    if (comma == std::string_view::npos) break;
    start = comma + 1;
  }
  return fields;
}

std::string join(const Columns& columns) {
  std::string s;
  for (const auto& c : columns) {
    if (!s.empty()) s += ',';
    s += c;
  }
  return s;
}

// A field as it appears in a message: control bytes replaced and long fields cut, so that a
// binary file gives a readable error.
std::string shown(std::string_view field) {
  constexpr size_t kMax = 40;
  std::string s = "'";
  for (size_t i = 0; i < field.size() && i < kMax; ++i) {
    const auto c = static_cast<unsigned char>(field[i]);
    s += (c < 0x20 || c == 0x7f) ? '?' : static_cast<char>(c);
  }
  if (field.size() > kMax) s += "...";
  return s + "'";
}

enum class NumberStatus { kOk, kEmpty, kNotANumber, kNotFinite, kOutOfRange };

// The whole field must be one number: "1.5x" or "1.5 2" are errors, not 1.5.
NumberStatus parse_number(std::string_view field, double* value) {
  if (field.empty()) return NumberStatus::kEmpty;
  std::string_view digits = field;
  // std::from_chars does not take the leading '+' that printf("%+g") and spreadsheets write.
  if (digits.front() == '+') {
    digits.remove_prefix(1);
    if (digits.empty() || digits.front() == '+' || digits.front() == '-') {
      return NumberStatus::kNotANumber;
    }
  }
  const char* end = digits.data() + digits.size();
  const auto [ptr, ec] = std::from_chars(digits.data(), end, *value);
  if (ptr != end) return NumberStatus::kNotANumber;
  if (ec == std::errc::result_out_of_range) return NumberStatus::kOutOfRange;
  if (ec != std::errc()) return NumberStatus::kNotANumber;
  if (!std::isfinite(*value)) return NumberStatus::kNotFinite;
  return NumberStatus::kOk;
}

bool iequals(std::string_view a, std::string_view b) {
  if (a.size() != b.size()) return false;
  for (size_t i = 0; i < a.size(); ++i) {
    if (std::tolower(static_cast<unsigned char>(a[i])) !=
        std::tolower(static_cast<unsigned char>(b[i]))) {
      return false;
    }
  }
  return true;
}

std::string where(const std::string& source, int line) {
  return source + ":" + std::to_string(line) + ": ";
}

// "5 or 7 columns (X,Y,Z,u,v or X,Y,Z,uL,vL,uR,vR)".
std::string describe_layouts(const std::vector<const Columns*>& layouts) {
  std::string counts;
  std::string names;
  for (const Columns* layout : layouts) {
    if (!counts.empty()) {
      counts += " or ";
      names += " or ";
    }
    counts += std::to_string(layout->size());
    names += join(*layout);
  }
  return counts + " columns (" + names + ")";
}

const Columns* match_header(const std::vector<std::string_view>& fields,
                            const std::vector<const Columns*>& layouts) {
  for (const Columns* layout : layouts) {
    if (layout->size() != fields.size()) continue;
    bool same = true;
    for (size_t i = 0; i < fields.size() && same; ++i) same = iequals(fields[i], (*layout)[i]);
    if (same) return layout;
  }
  return nullptr;
}

std::string header_text(const std::vector<std::string_view>& fields) {
  std::string s;
  for (const auto& f : fields) {
    if (!s.empty()) s += ',';
    s += f;
  }
  return s;
}

// A line is a header when none of its fields reads as a number; a line that mixes names and
// numbers is taken as data, so that its bad field gets named.
bool looks_like_header(const std::vector<std::string_view>& fields) {
  for (const auto& f : fields) {
    double value;
    const NumberStatus status = parse_number(f, &value);
    if (status != NumberStatus::kNotANumber && status != NumberStatus::kEmpty) return false;
  }
  return true;
}

std::vector<double> parse_row(const std::vector<std::string_view>& fields, const Columns& layout,
                              const std::string& source, int line) {
  std::vector<double> row(fields.size());
  for (size_t i = 0; i < fields.size(); ++i) {
    const std::string column = "column " + std::to_string(i + 1);
    switch (parse_number(fields[i], &row[i])) {
      case NumberStatus::kOk:
        if (std::abs(row[i]) > kMaxCsvCoordinate) {
          const bool pixel = layout[i].front() == 'u' || layout[i].front() == 'v';
          throw CalibError(where(source, line) + shown(fields[i]) + " in " + column + " (" +
                           std::string(layout[i]) + ") is beyond +-1e6 " + (pixel ? "px" : "mm") +
                           "; check the value on this line");
        }
        break;
      case NumberStatus::kEmpty:
        throw CalibError(where(source, line) + column +
                         " is empty; give a number in every column or remove the line");
      case NumberStatus::kNotANumber:
        throw CalibError(where(source, line) + shown(fields[i]) + " in " + column +
                         " is not a number; write a decimal number such as -12.5 or 1.25e3");
      case NumberStatus::kNotFinite:
        throw CalibError(where(source, line) + shown(fields[i]) + " in " + column +
                         " is not a finite number; give a finite value or remove the line");
      case NumberStatus::kOutOfRange:
        throw CalibError(where(source, line) + shown(fields[i]) + " in " + column +
                         " is out of the range of a double; check the value's exponent");
    }
  }
  return row;
}

// std::getline without its unbounded growth: false at the end of the input; throws for a line
// longer than kMaxCsvLineBytes (a binary file, or a file without line ends).
bool read_line(std::istream& in, std::string& line, const std::string& source, int line_number) {
  line.clear();
  std::streambuf* buf = in.rdbuf();
  if (buf == nullptr || !in.good()) return false;
  for (;;) {
    const int c = buf->sbumpc();
    if (c == std::char_traits<char>::eof()) {
      in.setstate(std::ios::eofbit);
      return !line.empty();
    }
    if (c == '\n') return true;
    line.push_back(static_cast<char>(c));
    if (line.size() > kMaxCsvLineBytes) {
      throw CalibError(where(source, line_number) + "the line is longer than " +
                       std::to_string(kMaxCsvLineBytes) +
                       " bytes, the limit of a CSV line; is this a CSV file of points?");
    }
  }
}

Table read_table(std::istream& in, const std::string& source,
                 const std::vector<const Columns*>& layouts) {
  Table table;
  std::string line;
  int line_number = 0;
  int layout_line = 0;  // where the layout was fixed: the header or the first data row
  bool from_header = false;
  while (read_line(in, line, source, line_number + 1)) {
    ++line_number;
    std::string_view text = line;
    // Spreadsheets on Windows start UTF-8 files with a byte-order mark.
    if (line_number == 1 && text.substr(0, 3) == "\xEF\xBB\xBF") text.remove_prefix(3);
    if (!text.empty() && text.back() == '\r') text.remove_suffix(1);
    const std::string_view content = trim(text);
    if (content.empty() || content.front() == '#') continue;
    const std::vector<std::string_view> fields = split_fields(content);

    if (table.layout == nullptr) {
      layout_line = line_number;
      if (looks_like_header(fields)) {
        table.layout = match_header(fields, layouts);
        if (table.layout == nullptr) {
          throw CalibError(where(source, line_number) + "header " + shown(header_text(fields)) +
                           " does not match " + describe_layouts(layouts) +
                           " (case-insensitive); fix the header or remove it");
        }
        from_header = true;
        continue;
      }
      for (const Columns* layout : layouts) {
        if (layout->size() == fields.size()) table.layout = layout;
      }
      if (table.layout == nullptr) {
        throw CalibError(where(source, line_number) + "expected " + describe_layouts(layouts) +
                         ", got " + std::to_string(fields.size()) + "; fix or remove the line");
      }
    } else if (fields.size() != table.layout->size()) {
      throw CalibError(
          where(source, line_number) + "expected " + describe_layouts({table.layout}) +
          (from_header ? " as the header on line " : " like the first data row on line ") +
          std::to_string(layout_line) + ", got " + std::to_string(fields.size()) +
          "; every row needs the same columns");
    }
    table.rows.push_back(parse_row(fields, *table.layout, source, line_number));
    table.lines.push_back(line_number);
  }
  if (in.bad()) {
    throw CalibError(source + ": read error after line " + std::to_string(line_number) +
                     "; check the file and the disk");
  }
  if (table.rows.empty()) {
    throw CalibError(source + ": no data rows (" + std::to_string(line_number) +
                     " lines, all blank, comments or a header); add one line of " +
                     describe_layouts(layouts) + " per point");
  }
  return table;
}

// The file whole, within its size limit (calib/input_file.h): regular files only.
std::string read_csv(const std::string& path, const char* what) {
  return read_file_limited(path, what, kMaxCsvFileBytes);
}

}  // namespace

Correspondences parse_correspondence_csv(std::istream& in, const std::string& source) {
  const Table table = read_table(in, source, {&kMonoColumns, &kStereoColumns});
  Correspondences c;
  c.source = source;
  const bool stereo = table.layout == &kStereoColumns;
  c.camera_names =
      stereo ? std::vector<std::string>{"left", "right"} : std::vector<std::string>{"camera"};
  c.image.resize(stereo ? 2 : 1);
  for (const auto& row : table.rows) {
    c.world.emplace_back(row[0], row[1], row[2]);
    c.image[0].emplace_back(row[3], row[4]);
    if (stereo) c.image[1].emplace_back(row[5], row[6]);
  }
  c.line_numbers = table.lines;
  return c;
}

PixelPairs parse_pixel_pairs_csv(std::istream& in, const std::string& source) {
  const Table table = read_table(in, source, {&kPairColumns});
  PixelPairs p;
  p.source = source;
  for (const auto& row : table.rows) {
    p.left.emplace_back(row[0], row[1]);
    p.right.emplace_back(row[2], row[3]);
  }
  p.line_numbers = table.lines;
  return p;
}

Correspondences read_correspondence_csv(const std::string& path) {
  std::istringstream in(read_csv(path, "correspondence CSV"));
  return parse_correspondence_csv(in, path);
}

PixelPairs read_pixel_pairs_csv(const std::string& path) {
  std::istringstream in(read_csv(path, "pixel-pair CSV"));
  return parse_pixel_pairs_csv(in, path);
}

}  // namespace station::calib
