// PLY and text point readers. PLY is read by hand: the format is small, and
// the packaged readers (PCL, Open3D) would pull a large dependency into the
// drivers, and with them into vodomd, for one header parser.
#include "drivers/point_files.h"

#include <bit>
#include <cerrno>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <sstream>

namespace vodom {
namespace {

int type_size(const std::string& t) {
  if (t == "char" || t == "uchar" || t == "int8" || t == "uint8") return 1;
  if (t == "short" || t == "ushort" || t == "int16" || t == "uint16") return 2;
  if (t == "int" || t == "uint" || t == "float" || t == "int32" || t == "uint32" || t == "float32") return 4;
  if (t == "double" || t == "float64") return 8;
  return 0;
}

}  // namespace

std::vector<Eigen::Vector3d> load_ply_points(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw PointFileError(path + ": cannot open the file");
  std::string line;
  std::getline(in, line);
  if (line.rfind("ply", 0) != 0) throw PointFileError(path + ": not a PLY file");
  std::string format;
  long long vertices = -1;
  bool in_vertex = false;
  struct Property {
    std::string name, type;
    int size;
  };
  std::vector<Property> properties;
  while (std::getline(in, line)) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    std::istringstream f(line);
    std::string word;
    f >> word;
    if (word == "format") {
      f >> format;
    } else if (word == "element") {
      std::string name;
      long long count = 0;
      f >> name >> count;
      in_vertex = name == "vertex";
      if (in_vertex)
        vertices = count;
      else if (vertices < 0)
        throw PointFileError(path + ": elements before 'vertex' are not supported");
    } else if (word == "property" && in_vertex) {
      std::string type, name;
      f >> type;
      if (type == "list") throw PointFileError(path + ": list properties on vertices are not supported");
      f >> name;
      const int size = type_size(type);
      if (size == 0) throw PointFileError(path + ": unknown property type '" + type + "'");
      properties.push_back({name, type, size});
    } else if (word == "end_header") {
      break;
    }
  }
  if (vertices < 0) throw PointFileError(path + ": no 'element vertex'");
  int ix = -1, iy = -1, iz = -1;
  for (std::size_t i = 0; i < properties.size(); ++i) {
    if (properties[i].name == "x") ix = static_cast<int>(i);
    if (properties[i].name == "y") iy = static_cast<int>(i);
    if (properties[i].name == "z") iz = static_cast<int>(i);
  }
  if (ix < 0 || iy < 0 || iz < 0) throw PointFileError(path + ": vertices have no x, y, z");
  std::vector<Eigen::Vector3d> points;
  points.reserve(static_cast<std::size_t>(vertices));
  if (format == "ascii") {
    for (long long v = 0; v < vertices; ++v) {
      if (!std::getline(in, line))
        throw PointFileError(path + ": ends after " + std::to_string(v) + " vertices");
      std::istringstream f(line);
      std::vector<double> values(properties.size());
      for (double& x : values) f >> x;
      if (!f) throw PointFileError(path + ": vertex " + std::to_string(v) + " is malformed");
      points.emplace_back(values[static_cast<std::size_t>(ix)], values[static_cast<std::size_t>(iy)],
                          values[static_cast<std::size_t>(iz)]);
    }
  } else if (format == "binary_little_endian") {
    int stride = 0;
    for (const auto& p : properties) stride += p.size;
    std::vector<char> record(static_cast<std::size_t>(stride));
    for (long long v = 0; v < vertices; ++v) {
      if (!in.read(record.data(), stride))
        throw PointFileError(path + ": ends after " + std::to_string(v) + " vertices");
      double xyz[3] = {0, 0, 0};
      int offset = 0;
      for (std::size_t i = 0; i < properties.size(); ++i) {
        const int which = static_cast<int>(i) == ix   ? 0
                          : static_cast<int>(i) == iy ? 1
                          : static_cast<int>(i) == iz ? 2
                                                      : -1;
        if (which >= 0) {
          if (properties[i].type == "float" || properties[i].type == "float32") {
            float x;
            std::memcpy(&x, record.data() + offset, 4);
            xyz[which] = x;
          } else if (properties[i].type == "double" || properties[i].type == "float64") {
            std::memcpy(&xyz[which], record.data() + offset, 8);
          } else {
            throw PointFileError(path + ": x, y, z must be float or double");
          }
        }
        offset += properties[i].size;
      }
      points.emplace_back(xyz[0], xyz[1], xyz[2]);
    }
  } else {
    throw PointFileError(path + ": PLY format '" + format +
                         "' is not supported (ascii, binary_little_endian are)");
  }
  for (const auto& p : points)
    if (!p.allFinite()) throw PointFileError(path + ": a vertex is not finite");
  return points;
}

void save_ply_points(const std::string& path, const std::vector<Eigen::Vector3d>& points) {
  std::ofstream out(path, std::ios::trunc);
  if (!out) throw PointFileError(path + ": cannot open for writing");
  out << "ply\nformat ascii 1.0\nelement vertex " << points.size()
      << "\nproperty double x\nproperty double y\nproperty double z\nend_header\n";
  out.precision(10);
  for (const auto& p : points) out << p.x() << ' ' << p.y() << ' ' << p.z() << '\n';
  if (!out) throw PointFileError(path + ": write failed");
}

void save_ply_cloud(const std::string& path, const std::vector<Eigen::Vector3f>& points,
                    const std::vector<float>& intensity) {
  if (!intensity.empty() && intensity.size() != points.size())
    throw PointFileError(path + ": " + std::to_string(intensity.size()) + " intensities for " +
                         std::to_string(points.size()) + " points");
  const std::string temporary = path + ".part";
  {
    std::ofstream out(temporary, std::ios::binary | std::ios::trunc);
    if (!out) throw PointFileError(temporary + ": cannot open for writing");
    out << "ply\nformat binary_little_endian 1.0\nelement vertex " << points.size()
        << "\nproperty float x\nproperty float y\nproperty float z\n"
        << (intensity.empty() ? "" : "property float intensity\n") << "end_header\n";
    static_assert(std::endian::native == std::endian::little, "PLY clouds are written little-endian");
    std::vector<float> row;
    row.reserve(points.size() * 4);
    for (std::size_t i = 0; i < points.size(); ++i) {
      row.insert(row.end(), {points[i].x(), points[i].y(), points[i].z()});
      if (!intensity.empty()) row.push_back(intensity[i]);
    }
    out.write(reinterpret_cast<const char*>(row.data()), static_cast<std::streamsize>(row.size() * sizeof(float)));
    out.close();
    if (!out) {
      std::remove(temporary.c_str());
      throw PointFileError(temporary + ": write failed");
    }
  }
  if (std::rename(temporary.c_str(), path.c_str()) != 0) {
    std::remove(temporary.c_str());
    throw PointFileError(path + ": cannot replace it: " + std::strerror(errno));
  }
}

std::vector<Eigen::Vector3d> load_point_list(const std::string& path) {
  std::ifstream in(path);
  if (!in) throw PointFileError(path + ": cannot open the file");
  std::vector<Eigen::Vector3d> points;
  std::string line;
  int n = 0;
  while (std::getline(in, line)) {
    ++n;
    const auto hash = line.find('#');
    if (hash != std::string::npos) line = line.substr(0, hash);
    for (char& c : line)
      if (c == ',' || c == ';' || c == '\t') c = ' ';
    if (line.find_first_not_of(' ') == std::string::npos) continue;
    std::istringstream f(line);
    double x, y, z;
    std::string rest;
    if (!(f >> x >> y >> z) || (f >> rest))
      throw PointFileError(path + ":" + std::to_string(n) + ": expected 'x y z'");
    points.emplace_back(x, y, z);
  }
  return points;
}

}  // namespace vodom
