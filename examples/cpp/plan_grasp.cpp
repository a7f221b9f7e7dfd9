// Plan a grasp with a warpick planner from C++ (libtorch only; warpick is not needed).
//
//   plan_grasp planner.pt depth.npy [min_p] [--camera camera.json] [--descent-check [--wall-height-m M] [--grip-check]]
//
// Without --camera, depth.npy is the planner's height map: float32 metres, shape [H, W], C order
// (numpy.save of a float32 array); prints the best grasp in the map's pixels. With --camera, it is
// the depth sensor's image (uint16 in the camera's depth_scale_m units, 0 for no depth, or float32
// metres) and camera.json its description (explicit intrinsics, distortion, depth_scale_m,
// camera_to_world, bin; warpick's format, profiles resolved: Camera.to_dict()): the image is
// reprojected over the bin as warpick does (warpick/sensor.py) and the best grasp is
// printed in the world, in metres and radians. One JSON line, with the planner's status: "grasp"
// (pick it), "empty" (nothing stands above the tray floor), "below_min_p" (no candidate scores
// min_p) or, with a camera, "unseen" (every candidate's fingers land where the camera saw nothing).
// With --descent-check the module skips candidates whose descent the map shows blocked (a finger,
// or the palm, would land on a surface it shows; the map's edges are the bin's walls, 0.08 m high
// unless given): "blocked" when none is left. With --grip-check too it prefers, of those, the ones whose
// closing fingers the map shows meeting something at most the metadata's grip_check max_width_m apart
// (the module's grip_width_m); none such: the best clear one.
#include <torch/script.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <limits>
#include <map>
#include <numeric>
#include <set>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

// ---- A small JSON reader (camera descriptions and the planner's metadata) ----
struct Json {
  enum Kind { kNull, kBool, kNumber, kString, kArray, kObject } kind = kNull;
  double number = 0.0;
  std::string text;
  std::vector<Json> items;
  std::map<std::string, Json> fields;

  bool has(const std::string& key) const { return kind == kObject && fields.count(key) && fields.at(key).kind != kNull; }
  const Json& at(const std::string& key, const std::string& where) const {
    if (!has(key)) throw std::runtime_error(where + ": missing " + key);
    return fields.at(key);
  }
  double num(const std::string& where) const {
    if (kind != kNumber) throw std::runtime_error(where + " must be a number");
    return number;
  }
  std::vector<double> numbers(const std::string& where, size_t count = 0) const {
    if (kind != kArray) throw std::runtime_error(where + " must be a list of numbers");
    std::vector<double> out;
    for (const Json& item : items) {
      if (item.kind == kArray)
        for (const Json& inner : item.items) out.push_back(inner.num(where));
      else
        out.push_back(item.num(where));
    }
    if (count && out.size() != count) throw std::runtime_error(where + " must have " + std::to_string(count) + " numbers");
    return out;
  }
};

class JsonParser {
 public:
  JsonParser(const std::string& text, const std::string& source) : s_(text), source_(source) {}
  Json parse() {
    Json value = read();
    skip();
    if (i_ != s_.size()) fail("trailing characters");
    return value;
  }

 private:
  const std::string& s_;
  std::string source_;
  size_t i_ = 0;
  [[noreturn]] void fail(const std::string& what) {
    throw std::runtime_error(source_ + ": not valid JSON (" + what + " at character " + std::to_string(i_) + ")");
  }
  void skip() { while (i_ < s_.size() && std::isspace(static_cast<unsigned char>(s_[i_]))) ++i_; }
  // The items of an object or a list, each read by `item`, separated by ',' up to `close`;
  // i_ is at the opening bracket.
  template <typename Item>
  void read_items(char close, Item item) {
    ++i_;
    skip();
    if (i_ < s_.size() && s_[i_] == close) { ++i_; return; }
    while (true) {
      item();
      skip();
      if (i_ < s_.size() && s_[i_] == ',') { ++i_; continue; }
      if (i_ < s_.size() && s_[i_] == close) { ++i_; return; }
      fail(std::string("expected ',' or '") + close + "'");
    }
  }
  Json read() {
    skip();
    if (i_ >= s_.size()) fail("unexpected end");
    Json v;
    char c = s_[i_];
    if (c == '{') {
      v.kind = Json::kObject;
      read_items('}', [&] {
        skip();
        std::string key = read_string();
        skip();
        if (i_ >= s_.size() || s_[i_] != ':') fail("expected ':'");
        ++i_;
        v.fields[key] = read();
      });
      return v;
    }
    if (c == '[') {
      v.kind = Json::kArray;
      read_items(']', [&] { v.items.push_back(read()); });
      return v;
    }
    if (c == '"') { v.kind = Json::kString; v.text = read_string(); return v; }
    for (const char* word : {"true", "false", "null", "NaN"}) {
      size_t n = std::char_traits<char>::length(word);
      if (s_.compare(i_, n, word) == 0) {
        i_ += n;
        if (word[0] == 'n') return v;
        if (word[0] == 'N') { v.kind = Json::kNumber; v.number = std::nan(""); return v; }
        v.kind = Json::kBool;
        v.number = word[0] == 't';
        return v;
      }
    }
    size_t end = i_;
    while (end < s_.size() && std::string("+-0123456789.eE").find(s_[end]) != std::string::npos) ++end;
    if (end == i_) fail("unexpected character");
    v.kind = Json::kNumber;
    v.number = std::stod(s_.substr(i_, end - i_));
    i_ = end;
    return v;
  }
  std::string read_string() {
    if (i_ >= s_.size() || s_[i_] != '"') fail("expected a string");
    std::string out;
    for (++i_; i_ < s_.size() && s_[i_] != '"'; ++i_) {
      if (s_[i_] == '\\' && i_ + 1 < s_.size()) ++i_;
      out += s_[i_];
    }
    if (i_ >= s_.size()) fail("unterminated string");
    ++i_;
    return out;
  }
};

Json read_json_file(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(path + ": cannot open");
  std::stringstream text;
  text << in.rdbuf();
  return JsonParser(text.str(), path).parse();
}

// Reads a little-endian float32 or uint16 .npy array of two dimensions (numpy format versions 1-3),
// as float32 (uint16 values unchanged).
torch::Tensor read_npy(const std::string& path, bool* integer = nullptr) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw std::runtime_error(path + ": cannot open");
  char magic[6];
  in.read(magic, 6);
  if (std::string(magic, 6) != "\x93NUMPY") throw std::runtime_error(path + ": not a .npy file");
  unsigned char version[2];
  in.read(reinterpret_cast<char*>(version), 2);
  uint32_t header_len = 0;
  if (version[0] == 1) {
    uint16_t len16 = 0;
    in.read(reinterpret_cast<char*>(&len16), 2);
    header_len = len16;
  } else {
    in.read(reinterpret_cast<char*>(&header_len), 4);
  }
  std::string header(header_len, ' ');
  in.read(&header[0], header_len);
  bool is_u16 = header.find("'descr': '<u2'") != std::string::npos;
  if (!is_u16 && header.find("'descr': '<f4'") == std::string::npos)
    throw std::runtime_error(path + ": depth must be float32 ('<f4') or uint16 ('<u2'), header " + header);
  if (header.find("'fortran_order': False") == std::string::npos)
    throw std::runtime_error(path + ": depth must be in C order");
  auto open = header.find('(', header.find("'shape'"));
  auto close = header.find(')', open);
  std::stringstream shape(header.substr(open + 1, close - open - 1));
  std::vector<int64_t> dims;
  std::string item;
  while (std::getline(shape, item, ','))
    if (item.find_first_not_of(' ') != std::string::npos) dims.push_back(std::stoll(item));
  if (dims.size() != 2) throw std::runtime_error(path + ": depth must have two dimensions [H, W]");
  if (integer) *integer = is_u16;
  if (is_u16) {
    auto raw = torch::empty({dims[0], dims[1]}, torch::kInt16);
    in.read(reinterpret_cast<char*>(raw.data_ptr<int16_t>()), raw.numel() * sizeof(int16_t));
    if (!in) throw std::runtime_error(path + ": file ends before its data");
    return raw.to(torch::kInt32).bitwise_and(0xFFFF).to(torch::kFloat32);
  }
  auto depth = torch::empty({dims[0], dims[1]}, torch::kFloat32);
  in.read(reinterpret_cast<char*>(depth.data_ptr<float>()), depth.numel() * sizeof(float));
  if (!in) throw std::runtime_error(path + ": file ends before its data");
  return depth;
}

// ---- The camera, the bin and the planner's height map (warpick/camera.py, warpick/sensor.py) ----
using Vec3 = std::array<double, 3>;
using Mat3 = std::array<double, 9>;  // row-major

Vec3 mul(const Mat3& m, const Vec3& v) {
  return {m[0] * v[0] + m[1] * v[1] + m[2] * v[2], m[3] * v[0] + m[4] * v[1] + m[5] * v[2],
          m[6] * v[0] + m[7] * v[1] + m[8] * v[2]};
}
Vec3 mul_t(const Mat3& m, const Vec3& v) {  // transpose(m) * v
  return {m[0] * v[0] + m[3] * v[1] + m[6] * v[2], m[1] * v[0] + m[4] * v[1] + m[7] * v[2],
          m[2] * v[0] + m[5] * v[1] + m[8] * v[2]};
}

struct Camera {
  int width = 0, height = 0;
  double fx = 0, fy = 0, cx = 0, cy = 0, depth_scale = 0.001;
  std::vector<double> distortion;  // k1, k2, p1, p2[, k3]
  Mat3 rotation{};                 // camera to world
  Vec3 position{};                 // optical centre in the world [m]

  void distort(double& x, double& y) const {
    if (distortion.empty()) return;
    double k1 = distortion[0], k2 = distortion[1], p1 = distortion[2], p2 = distortion[3];
    double k3 = distortion.size() > 4 ? distortion[4] : 0.0, r2 = x * x + y * y;
    double radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
    double xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x);
    double yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
    x = xd;
    y = yd;
  }
  Vec3 ray(double u, double v) const {  // undistorted, z = 1 in the camera frame
    double xd = (u - cx) / fx, yd = (v - cy) / fy, x = xd, y = yd;
    if (!distortion.empty()) {
      double k1 = distortion[0], k2 = distortion[1], p1 = distortion[2], p2 = distortion[3];
      double k3 = distortion.size() > 4 ? distortion[4] : 0.0;
      for (int it = 0; it < 20; ++it) {
        double r2 = x * x + y * y, radial = 1 + r2 * (k1 + r2 * (k2 + r2 * k3));
        double dx = 2 * p1 * x * y + p2 * (r2 + 2 * x * x), dy = p1 * (r2 + 2 * y * y) + 2 * p2 * x * y;
        x = (xd - dx) / radial;
        y = (yd - dy) / radial;
      }
    }
    return {x, y, 1.0};
  }
  // Pixel of a world point; false when it is behind the camera.
  bool to_pixel(const Vec3& p, double& u, double& v) const {
    Vec3 c = mul_t(rotation, {p[0] - position[0], p[1] - position[1], p[2] - position[2]});
    if (c[2] <= 0) return false;
    double x = c[0] / c[2], y = c[1] / c[2];
    distort(x, y);
    u = fx * x + cx;
    v = fy * y + cy;
    return true;
  }
};

Mat3 quat_matrix(const std::vector<double>& q) {
  double x = q[0], y = q[1], z = q[2], w = q[3];
  return {1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
          2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
          2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)};
}

Camera read_camera(const Json& doc, const std::string& path) {
  if (doc.has("profile"))
    throw std::runtime_error(path + ": camera profiles are resolved by warpick; write the intrinsics (Camera.to_dict())");
  if (doc.has("kind") && doc.at("kind", path).text != "pinhole")
    throw std::runtime_error(path + ": --camera is a pinhole depth sensor, got kind " + doc.at("kind", path).text);
  Camera cam;
  auto pick = [&](const char* a, const char* b) -> double {
    if (doc.has(a)) return doc.at(a, path).num(path + ": " + a);
    if (doc.has(b)) return doc.at(b, path).num(path + ": " + b);
    throw std::runtime_error(path + ": missing " + a);
  };
  cam.width = static_cast<int>(pick("width_px", "width"));
  cam.height = static_cast<int>(pick("height_px", "height"));
  if (doc.has("K")) {
    auto k = doc.at("K", path).numbers(path + ": K", 9);
    cam.fx = k[0]; cam.cx = k[2]; cam.fy = k[4]; cam.cy = k[5];
  } else {
    cam.fx = pick("fx_px", "fx"); cam.fy = pick("fy_px", "fy"); cam.cx = pick("cx_px", "cx"); cam.cy = pick("cy_px", "cy");
  }
  if (!(cam.fx > 0 && cam.fy > 0)) throw std::runtime_error(path + ": focal lengths must be > 0 px");
  if (doc.has("distortion")) {
    cam.distortion = doc.at("distortion", path).numbers(path + ": distortion");
    if (!cam.distortion.empty() && cam.distortion.size() != 4 && cam.distortion.size() != 5)
      throw std::runtime_error(path + ": distortion must be OpenCV's plumb-bob (k1, k2, p1, p2[, k3])");
    if (std::all_of(cam.distortion.begin(), cam.distortion.end(), [](double k) { return k == 0.0; })) cam.distortion.clear();
  }
  if (doc.has("depth_scale_m")) cam.depth_scale = doc.at("depth_scale_m", path).num(path + ": depth_scale_m");
  const Json& pose = doc.at("camera_to_world", path);
  if (pose.has("matrix")) {
    auto m = pose.at("matrix", path).numbers(path + ": camera_to_world matrix", 16);
    cam.rotation = {m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]};
    cam.position = {m[3], m[7], m[11]};
  } else {
    auto q = pose.at("quat_xyzw", path).numbers(path + ": camera_to_world quat_xyzw", 4);
    double norm = std::sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (std::abs(norm - 1.0) > 1e-3) throw std::runtime_error(path + ": camera_to_world quat_xyzw must be a unit quaternion");
    for (double& c : q) c /= norm;
    cam.rotation = quat_matrix(q);
    auto p = pose.at("position_m", path).numbers(path + ": camera_to_world position_m", 3);
    cam.position = {p[0], p[1], p[2]};
  }
  const Mat3& r = cam.rotation;  // rigid: R^T R = I, det +1
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      double dot = r[i] * r[j] + r[3 + i] * r[3 + j] + r[6 + i] * r[6 + j];
      if (std::abs(dot - (i == j)) > 1e-3) throw std::runtime_error(path + ": camera_to_world is not a rigid transform");
    }
  return cam;
}

struct Bin {  // the bin floor's centre and yaw in the world
  Vec3 centre{};
  double yaw = 0.0;
  Mat3 rotation() const { double c = std::cos(yaw), s = std::sin(yaw); return {c, -s, 0, s, c, 0, 0, 0, 1}; }
};

struct Grid {  // the planner's orthographic height map, in the bin frame
  int width, height;
  double pixel, floor_depth;
  double cx() const { return (width - 1) / 2.0; }
  double cy() const { return (height - 1) / 2.0; }
};

struct HeightMap {
  torch::Tensor depth;            // [H, W] float32, every cell filled
  std::vector<uint8_t> measured;  // per cell: seen (covered by the sensor's surface)
  double view_share = 0.0, gap = 1.0;
};

// Share of the map's floor cells inside the image and the sensor's sample spacing there in cells (sensor.py's _view).
void view_of_bin(const Camera& cam, const Grid& g, const Bin& bin, double& share, double& gap) {
  int step = std::max(1, std::min(g.width, g.height) / 100);
  Mat3 rb = bin.rotation();
  auto floor_pixel = [&](double u, double v, double& pu, double& pv) {
    Vec3 local{(u - g.cx()) * g.pixel, -(v - g.cy()) * g.pixel, 0.0};
    Vec3 w = mul(rb, local);
    return cam.to_pixel({w[0] + bin.centre[0], w[1] + bin.centre[1], w[2] + bin.centre[2]}, pu, pv);
  };
  long inside = 0, total = 0;
  double worst = 0.0;
  for (int v = 0; v < g.height; v += step)
    for (int u = 0; u < g.width; u += step) {
      ++total;
      double pu, pv, au, av, bu, bv;
      bool front = floor_pixel(u, v, pu, pv);
      if (!(front && pu >= -0.5 && pu <= cam.width - 0.5 && pv >= -0.5 && pv <= cam.height - 0.5)) continue;
      ++inside;
      floor_pixel(u + 1.0, v, au, av);
      floor_pixel(u, v + 1.0, bu, bv);
      double a0 = au - pu, a1 = av - pv, b0 = bu - pu, b1 = bv - pv;
      double p = a0 * a0 + a1 * a1, q = a0 * b0 + a1 * b1, r = b0 * b0 + b1 * b1;
      double smallest = std::sqrt(std::max((p + r) / 2 - std::sqrt((p - r) / 2 * (p - r) / 2 + q * q), 1e-12));
      worst = std::max(worst, 1.0 / smallest);
    }
  share = total ? static_cast<double>(inside) / total : 0.0;
  gap = inside ? worst : 1.0;
}

// Exact Euclidean nearest seen cell of every cell (Felzenszwalb & Huttenlocher's two passes).
void nearest_seen(const std::vector<uint8_t>& seen, int h, int w, std::vector<double>& dist2, std::vector<int>& nearest) {
  const double inf = 1e20;
  std::vector<double> col_d(static_cast<size_t>(h) * w);
  std::vector<int> col_row(static_cast<size_t>(h) * w);
  for (int c = 0; c < w; ++c) {  // along each column: distance to the nearest seen row
    int last = -1;
    for (int r = 0; r < h; ++r) {
      if (seen[r * w + c]) last = r;
      col_row[r * w + c] = last;
    }
    int next = -1;
    for (int r = h - 1; r >= 0; --r) {
      if (seen[r * w + c]) next = r;
      int best = col_row[r * w + c];
      if (next >= 0 && (best < 0 || next - r < r - best)) best = next;
      col_row[r * w + c] = best;
      col_d[r * w + c] = best < 0 ? inf : static_cast<double>(r - best) * (r - best);
    }
  }
  dist2.assign(static_cast<size_t>(h) * w, inf);
  nearest.assign(static_cast<size_t>(h) * w, -1);
  std::vector<int> v(w);
  std::vector<double> z(w + 1);
  for (int r = 0; r < h; ++r) {  // along each row: the lower envelope of parabolas
    const double* f = &col_d[r * w];
    int k = -1;
    for (int q = 0; q < w; ++q) {
      if (f[q] >= inf) continue;
      double s = 0;
      while (k >= 0) {
        s = ((f[q] + q * q) - (f[v[k]] + static_cast<double>(v[k]) * v[k])) / (2.0 * q - 2.0 * v[k]);
        if (s <= z[k]) --k; else break;
      }
      ++k;
      v[k] = q;
      z[k] = k == 0 ? -inf : s;
      z[k + 1] = inf;
    }
    if (k < 0) continue;
    int j = 0;
    for (int q = 0; q < w; ++q) {
      while (z[j + 1] < q) ++j;
      int c = v[j];
      dist2[r * w + q] = static_cast<double>(q - c) * (q - c) + f[c];
      nearest[r * w + q] = col_row[r * w + c] * w + c;
    }
  }
}

// One triangle drawn into the map: kernels/raycast.py's draw_height_triangles, in the same float32 arithmetic.
inline float edge_fn(float ax, float ay, float bx, float by, float px, float py) {
  return (bx - ax) * (py - ay) - (by - ay) * (px - ax);
}

void draw_triangle(const float* col, const float* row, const float* below, int i0, int i1, int i2, int w, int h,
                   std::vector<float>& cells) {
  float u0 = col[i0], v0 = row[i0], u1 = col[i1], v1 = row[i1], u2 = col[i2], v2 = row[i2];
  float area = edge_fn(u0, v0, u1, v1, u2, v2);
  if (std::abs(area) < 1.0e-12f) return;
  int umin = std::max(static_cast<int>(std::ceil(std::min(u0, std::min(u1, u2)))), 0);
  int umax = std::min(static_cast<int>(std::floor(std::max(u0, std::max(u1, u2)))), w - 1);
  int vmin = std::max(static_cast<int>(std::ceil(std::min(v0, std::min(v1, v2)))), 0);
  int vmax = std::min(static_cast<int>(std::floor(std::max(v0, std::max(v1, v2)))), h - 1);
  float inv_area = 1.0f / area, eps = -1.0e-6f;
  for (int v = vmin; v <= vmax; ++v)
    for (int u = umin; u <= umax; ++u) {
      float px = static_cast<float>(u), py = static_cast<float>(v);
      float w0 = edge_fn(u1, v1, u2, v2, px, py) * inv_area;
      float w1 = edge_fn(u2, v2, u0, v0, px, py) * inv_area;
      float w2 = 1.0f - w0 - w1;
      if (w0 >= eps && w1 >= eps && w2 >= eps) {
        float z = w0 * below[i0] + w1 * below[i1] + w2 * below[i2];
        if (z > 0.0f) cells[static_cast<size_t>(v) * w + u] = std::min(cells[static_cast<size_t>(v) * w + u], z);
      }
    }
}

// warpick/sensor.py's reproject: the image as a surface (triangles between neighbouring pixels but
// across depth steps), drawn top-down into the map; cells it does not cover filled from the nearest seen cell.
HeightMap reproject(const torch::Tensor& depth_m, const Camera& cam, const Grid& g, const Bin& bin, double max_edge_px,
                    double min_step_m) {
  HeightMap out;
  view_of_bin(cam, g, bin, out.view_share, out.gap);
  const int h = g.height, w = g.width, ih = cam.height, iw = cam.width;
  Mat3 rb = bin.rotation();
  Vec3 origin = mul_t(rb, {cam.position[0] - bin.centre[0], cam.position[1] - bin.centre[1], cam.position[2] - bin.centre[2]});
  const float c0 = static_cast<float>(origin[0] / g.pixel + g.cx()), r0 = static_cast<float>(-origin[1] / g.pixel + g.cy());
  const float b0 = static_cast<float>(g.floor_depth - origin[2]);
  const float* d = depth_m.data_ptr<float>();
  std::vector<float> col(static_cast<size_t>(ih) * iw), row(col.size()), step(col.size()), z(col.size());
  std::vector<uint8_t> valid(col.size());
  int top = ih, bottom = -1, left = iw, right = -1;
  for (int pv = 0; pv < ih; ++pv)
    for (int pu = 0; pu < iw; ++pu) {
      size_t i = static_cast<size_t>(pv) * iw + pu;
      float zi = d[i];
      valid[i] = std::isfinite(zi) && zi > 0;
      z[i] = valid[i] ? zi : 0.0f;
      Vec3 ray = mul_t(rb, mul(cam.rotation, cam.ray(pu, pv)));
      col[i] = static_cast<float>(ray[0] / g.pixel) * z[i] + c0;
      row[i] = static_cast<float>(-ray[1] / g.pixel) * z[i] + r0;
      step[i] = static_cast<float>(-ray[2]);
      if (valid[i] && col[i] >= -1 && col[i] <= w && row[i] >= -1 && row[i] <= h) {
        top = std::min(top, pv); bottom = std::max(bottom, pv); left = std::min(left, pu); right = std::max(right, pu);
      }
    }
  if (bottom < 0) throw std::runtime_error("no depth pixel falls over the bin: is the bin in the camera's view?");
  top = std::max(top - 1, 0); bottom = std::min(bottom + 1, ih - 1);
  left = std::max(left - 1, 0); right = std::min(right + 1, iw - 1);
  std::vector<float> below(col.size());
  for (int pv = top; pv <= bottom; ++pv)
    for (int pu = left; pu <= right; ++pu) {
      size_t i = static_cast<size_t>(pv) * iw + pu;
      below[i] = step[i] * z[i] + b0;
    }
  const float s2 = static_cast<float>(g.pixel * g.pixel);
  const float per_depth = static_cast<float>(max_edge_px / std::min(cam.fx, cam.fy)), floor_step = static_cast<float>(min_step_m);
  auto length2 = [&](size_t p, size_t q) {
    float dc = col[p] - col[q], dr = row[p] - row[q], db = below[p] - below[q];
    return (dc * dc + dr * dr) * s2 + db * db;
  };
  const float inf = std::numeric_limits<float>::infinity();
  std::vector<float> cells(static_cast<size_t>(h) * w, inf);
  for (int pv = top; pv < bottom; ++pv)
    for (int pu = left; pu < right; ++pu) {
      size_t a = static_cast<size_t>(pv) * iw + pu, b = a + 1, c = a + iw, e = c + 1;  // e: the block's fourth pixel
      float lim = std::max(per_depth * z[a], floor_step);
      lim = lim * lim;
      if (!(valid[b] && valid[c] && length2(b, c) <= lim)) continue;
      if (valid[a] && length2(a, b) <= lim && length2(a, c) <= lim)
        draw_triangle(col.data(), row.data(), below.data(), a, b, c, w, h, cells);
      if (valid[e] && length2(b, e) <= lim && length2(c, e) <= lim)
        draw_triangle(col.data(), row.data(), below.data(), b, e, c, w, h, cells);
    }
  std::vector<uint8_t> seen(cells.size());
  for (size_t i = 0; i < cells.size(); ++i) seen[i] = std::isfinite(cells[i]);
  std::vector<double> dist2;
  std::vector<int> nearest;
  nearest_seen(seen, h, w, dist2, nearest);
  if (nearest.empty() || nearest[0] < 0) throw std::runtime_error("no depth pixel falls over the bin: is the bin in the camera's view?");
  out.depth = torch::empty({h, w}, torch::kFloat32);
  float* filled = out.depth.data_ptr<float>();
  for (size_t i = 0; i < cells.size(); ++i) filled[i] = cells[nearest[i]];
  out.measured = seen;
  return out;
}

}  // namespace

int main(int argc, char** argv) {
  std::vector<std::string> positional;
  std::string camera_path;
  bool descent_check = false, grip_check = false;
  double wall_height = 0.08;
  for (int i = 1; i < argc; ++i) {
    std::string arg = argv[i];
    if (arg == "--camera" && i + 1 < argc) camera_path = argv[++i];
    else if (arg == "--descent-check") descent_check = true;
    else if (arg == "--grip-check") grip_check = true;
    else if (arg == "--wall-height-m" && i + 1 < argc) wall_height = std::stod(argv[++i]);
    else positional.push_back(arg);
  }
  if ((positional.size() != 2 && positional.size() != 3) || (grip_check && !descent_check)) {
    std::cerr << "usage: plan_grasp planner.pt depth.npy [min_p] [--camera camera.json] [--descent-check [--wall-height-m M] [--grip-check]]\n";
    return 2;
  }
  static const char* kStatus[] = {"grasp", "empty", "below_min_p", "blocked"};
  try {
    torch::jit::ExtraFilesMap extra{{"warpick.json", ""}};
    torch::jit::script::Module planner = torch::jit::load(positional[0], torch::kCPU, extra);
    planner.run_method("verify");  // the weights against their saved checksum: refuse a corrupted file
    bool integer = false;
    torch::Tensor depth = read_npy(positional[1], &integer);
    double min_p = positional.size() == 3 ? std::stod(positional[2]) : 0.0;
    torch::NoGradGuard no_grad;
    if (camera_path.empty()) {
      if (integer) throw std::runtime_error(positional[1] + ": a height map is float32 metres");
      auto out = (grip_check      ? planner.forward({depth, min_p, true, wall_height, true})
                  : descent_check ? planner.forward({depth, min_p, true, wall_height})
                                  : planner.forward({depth, min_p}))
                     .toGenericDict();
      torch::Tensor best = out.at("best").toTensor();
      int64_t status = out.at("status").toTensor().item<int64_t>();
      std::cout << std::setprecision(9) << "{\"status\": \"" << kStatus[status] << "\", \"u_px\": " << best[0].item<float>()
                << ", \"v_px\": " << best[1].item<float>() << ", \"yaw_rad\": " << best[2].item<float>()
                << ", \"p_success\": " << best[3].item<float>() << ", \"candidates\": " << out.at("grasps").toTensor().size(0)
                << ", \"metadata_bytes\": " << extra["warpick.json"].size() << "}" << std::endl;
      return 0;
    }
    // A depth sensor's image: reproject it over the bin, then plan, and answer in the world.
    Json meta = JsonParser(extra["warpick.json"], "warpick.json").parse();
    Json doc = read_json_file(camera_path);
    Camera cam = read_camera(doc, camera_path);
    Bin bin;
    if (doc.has("bin")) {
      const Json& b = doc.at("bin", camera_path);
      if (b.has("floor_centre_m")) {
        auto c = b.at("floor_centre_m", camera_path).numbers(camera_path + ": bin floor_centre_m", 3);
        bin.centre = {c[0], c[1], c[2]};
      }
      if (b.has("yaw_rad")) bin.yaw = b.at("yaw_rad", camera_path).num(camera_path + ": bin yaw_rad");
    }
    if (depth.size(0) != cam.height || depth.size(1) != cam.width)
      throw std::runtime_error(positional[1] + ": the image is " + std::to_string(depth.size(1)) + " x " +
                               std::to_string(depth.size(0)) + " px but the camera's intrinsics are for " +
                               std::to_string(cam.width) + " x " + std::to_string(cam.height) + " px");
    if (integer) depth = depth * static_cast<float>(cam.depth_scale);
    depth = torch::where(depth > 0, depth, torch::full_like(depth, std::nanf("")));
    torch::Tensor valid = depth.isfinite();
    if (valid.sum().item<int64_t>() == 0) throw std::runtime_error(positional[1] + ": no pixel has depth");
    double median = depth.masked_select(valid).median().item<float>();
    if (median > 20.0 || median < 0.02)
      throw std::runtime_error(positional[1] + ": its median depth is " + std::to_string(median) +
                               " m, which cannot be a bin seen by a depth sensor (check the units)");
    auto hw = meta.at("image_hw_px", "warpick.json").numbers("image_hw_px", 2);
    Grid grid{static_cast<int>(hw[1]), static_cast<int>(hw[0]), meta.at("pixel_size_m", "warpick.json").num("pixel_size_m"),
              meta.has("floor_depth_m") ? meta.at("floor_depth_m", "warpick.json").num("floor_depth_m") : 0.5};
    const Json& rep = meta.at("reprojection", "warpick.json (a planner exported before reprojections were recorded)");
    HeightMap map = reproject(depth.contiguous(), cam, grid, bin, rep.at("max_edge_px", "reprojection").num("max_edge_px"),
                              rep.at("min_step_m", "reprojection").num("min_step_m"));
    if (map.view_share < 0.95)
      throw std::runtime_error("the bin is outside the camera's view: " + std::to_string(static_cast<int>(map.view_share * 100)) +
                               " % of its floor is inside the image");
    double filled_share = 1.0 - std::accumulate(map.measured.begin(), map.measured.end(), 0.0) / map.measured.size();
    if (filled_share > 0.75)
      throw std::runtime_error(std::to_string(static_cast<int>(filled_share * 100 + 0.5)) +
                               " % of the bin was not seen by the camera; at most 75 % may be");
    auto out = (grip_check      ? planner.forward({map.depth, min_p, true, wall_height, true})
                : descent_check ? planner.forward({map.depth, min_p, true, wall_height})
                                : planner.forward({map.depth, min_p}))
                   .toGenericDict();
    int64_t status = out.at("status").toTensor().item<int64_t>();
    torch::Tensor grasps = out.at("grasps").toTensor();  // [N, 4] u, v, yaw, p
    torch::Tensor blockage = descent_check ? out.at("descent_blockage_m").toTensor() : torch::Tensor();
    torch::Tensor widths = grip_check ? out.at("grip_width_m").toTensor() : torch::Tensor();
    double max_grip = grip_check ? meta.at("grip_check", "warpick.json").at("max_width_m", "grip_check").num("max_width_m") : 0.0;
    // Each candidate: the share of its open fingers' footprints over filled cells (planner.py's rule).
    const Json& gripper = meta.at("gripper", "warpick.json");
    double opening = meta.at("opening_m", "warpick.json").num("opening_m");
    double thickness = gripper.at("finger_thickness_m", "gripper").num("finger_thickness_m");
    double width = gripper.at("finger_width_m", "gripper").num("finger_width_m");
    const Json& rule = meta.at("descent", "warpick.json");
    double radius = rule.at("centre_radius_m", "descent").num("centre_radius_m");
    double grasp_depth = rule.at("grasp_depth_m", "descent").num("grasp_depth_m");
    double min_tip = rule.at("min_tip_height_m", "descent").num("min_tip_height_m");
    int64_t count = grasps.size(0), best = -1, narrow_best = -1;
    bool any_seen = false;
    std::vector<double> unseen(count);
    for (int64_t k = 0; k < count; ++k) {
      double u = grasps[k][0].item<float>(), v = grasps[k][1].item<float>(), yaw = grasps[k][2].item<float>();
      int hits = 0, total = 0;
      for (int side = 0; side < 2; ++side)
        for (int i = 0; i < 4; ++i)
          for (int j = 0; j < 7; ++j) {
            double a = (opening / 2 + thickness * i / 3.0) * (side ? -1 : 1), c = -width / 2 + width * j / 6.0;
            long col = std::lround(u + (a * std::cos(yaw) - c * std::sin(yaw)) / grid.pixel);
            long row = std::lround(v - (a * std::sin(yaw) + c * std::cos(yaw)) / grid.pixel);
            ++total;
            if (col >= 0 && col < grid.width && row >= 0 && row < grid.height && !map.measured[row * grid.width + col]) ++hits;
          }
      unseen[k] = static_cast<double>(hits) / total;
      if (unseen[k] <= 0.25) any_seen = true;
      bool clear = !descent_check || blockage[k].item<float>() <= 0.0f;
      if (unseen[k] <= 0.25 && clear && (best < 0 || grasps[k][3].item<float>() > grasps[best][3].item<float>())) best = k;
      bool narrow = grip_check && widths[k].item<float>() <= max_grip;  // NaN (nothing met) is not narrow
      if (unseen[k] <= 0.25 && clear && narrow &&
          (narrow_best < 0 || grasps[k][3].item<float>() > grasps[narrow_best][3].item<float>()))
        narrow_best = k;
    }
    if (narrow_best >= 0) best = narrow_best;  // the grip check: the most probable narrow one, else the best clear
    std::string state = kStatus[status];
    if ((state == "grasp" || state == "blocked") && !any_seen) state = "unseen";
    else if (state == "grasp" && best < 0) state = "blocked";  // the clear ones are over unseen cells
    if (best < 0) best = grasps.select(1, 3).argmax().item<int64_t>();
    float u = grasps[best][0].item<float>(), v = grasps[best][1].item<float>();
    float yaw = grasps[best][2].item<float>(), p = grasps[best][3].item<float>();
    if (state == "grasp" && p < min_p) state = "below_min_p";
    // The finger tips' target height: the highest surface within the centre radius, less the grasp depth.
    const float* hm = map.depth.data_ptr<float>();
    double radius_px = radius / grid.pixel, top = 0.0;
    bool found = false;
    for (int r = std::max(0, static_cast<int>(std::floor(v - radius_px))); r <= std::min(grid.height - 1, static_cast<int>(std::ceil(v + radius_px))); ++r)
      for (int c = std::max(0, static_cast<int>(std::floor(u - radius_px))); c <= std::min(grid.width - 1, static_cast<int>(std::ceil(u + radius_px))); ++c)
        if ((c - u) * (c - u) + (r - v) * (r - v) <= radius_px * radius_px) {
          double height = grid.floor_depth - (std::isnan(hm[r * grid.width + c]) ? grid.floor_depth : hm[r * grid.width + c]);
          top = found ? std::max(top, height) : height;
          found = true;
        }
    Vec3 local{(u - grid.cx()) * grid.pixel, -(v - grid.cy()) * grid.pixel, std::max(top - grasp_depth, min_tip)};
    Vec3 world = mul(bin.rotation(), local);
    double world_yaw = std::fmod(yaw + bin.yaw, M_PI);
    if (world_yaw < 0) world_yaw += M_PI;
    std::cout << std::setprecision(9) << "{\"status\": \"" << state << "\", \"x_m\": " << world[0] + bin.centre[0]
              << ", \"y_m\": " << world[1] + bin.centre[1] << ", \"z_m\": " << world[2] + bin.centre[2]
              << ", \"yaw_rad\": " << world_yaw << ", \"opening_m\": " << opening << ", \"p_success\": " << p
              << ", \"u_px\": " << u << ", \"v_px\": " << v << ", \"filled_share\": " << filled_share
              << ", \"candidates\": " << count << "}" << std::endl;
  } catch (const std::exception& e) {
    std::string message = e.what();
    auto at = message.rfind("warpick planner: ");
    std::cerr << "plan_grasp: error: " << (at != std::string::npos ? message.substr(at, message.find('\n', at) - at) : message)
              << std::endl;
    return 1;
  }
  return 0;
}
