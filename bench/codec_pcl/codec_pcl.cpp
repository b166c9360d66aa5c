// PCL's octree point-cloud compression (pcl::io::OctreePointCloudCompression<PointXYZRGB>) on one
// cloud, for bench/codec.py's PCL rows (driven by bench/codec_pcl/pcl_bench.py).
//
//   codec_pcl CLOUD.bin OUT_DIR REPEATS CONFIG [CONFIG ...]
//
// CLOUD.bin (little-endian): uint32 n, n*3 float32 x y z (m), n*3 uint8 r g b.
// CONFIG: a profile name from pcl/compression/compression_profiles.h (e.g.
//   MED_RES_ONLINE_COMPRESSION_WITH_COLOR), or
//   manual:POINT_RES_M:OCTREE_RES_M:VOXEL_GRID(0|1):COLOUR(0|1):COLOUR_BITS(1..8)
// For every config: REPEATS fresh encoders and decoders (each frame an I-frame, as the first frame
// of a stream is), one JSON line on stdout with the compressed size, the medians of the encode and
// decode wall and thread-CPU times (ms), the decoded point count and PCL's own geometry/colour byte
// split, and the decoded cloud written to OUT_DIR/<config index>.bin in the CLOUD.bin format.
// Single-threaded: PCL's octree codec uses no threads.
#include <pcl/compression/octree_pointcloud_compression.h>
#include <pcl/point_types.h>

#include <algorithm>
#include <chrono>
#include <cstdint>
#include <cstdio>
#include <ctime>
#include <fstream>
#include <iostream>
#include <map>
#include <sstream>
#include <string>
#include <vector>

namespace {

using Point = pcl::PointXYZRGB;
using Cloud = pcl::PointCloud<Point>;
using PclCodec = pcl::io::OctreePointCloudCompression<Point>;

// Exposes the codec's own statistics (protected members of PCL's class).
class Codec : public PclCodec {
 public:
  using PclCodec::OctreePointCloudCompression;
  std::uint64_t pointBytes() const { return compressed_point_data_len_; }
  std::uint64_t colorBytes() const { return compressed_color_data_len_; }
  bool voxelGrid() const { return do_voxel_grid_enDecoding_; }
  bool colour() const { return do_color_encoding_; }
  double pointResolution() { return point_coder_.getPrecision(); }
  int colourBits() { return color_coder_.getBitDepth(); }
};

struct Config {
  std::string name;
  pcl::io::compression_Profiles_e profile = pcl::io::MANUAL_CONFIGURATION;
  double point_res = 0.001, octree_res = 0.01;
  bool voxel_grid = false, colour = true;
  int colour_bits = 8;
};

const std::map<std::string, pcl::io::compression_Profiles_e> kProfiles = {
    {"LOW_RES_ONLINE_COMPRESSION_WITHOUT_COLOR", pcl::io::LOW_RES_ONLINE_COMPRESSION_WITHOUT_COLOR},
    {"LOW_RES_ONLINE_COMPRESSION_WITH_COLOR", pcl::io::LOW_RES_ONLINE_COMPRESSION_WITH_COLOR},
    {"MED_RES_ONLINE_COMPRESSION_WITHOUT_COLOR", pcl::io::MED_RES_ONLINE_COMPRESSION_WITHOUT_COLOR},
    {"MED_RES_ONLINE_COMPRESSION_WITH_COLOR", pcl::io::MED_RES_ONLINE_COMPRESSION_WITH_COLOR},
    {"HIGH_RES_ONLINE_COMPRESSION_WITHOUT_COLOR", pcl::io::HIGH_RES_ONLINE_COMPRESSION_WITHOUT_COLOR},
    {"HIGH_RES_ONLINE_COMPRESSION_WITH_COLOR", pcl::io::HIGH_RES_ONLINE_COMPRESSION_WITH_COLOR},
    {"LOW_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR", pcl::io::LOW_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR},
    {"LOW_RES_OFFLINE_COMPRESSION_WITH_COLOR", pcl::io::LOW_RES_OFFLINE_COMPRESSION_WITH_COLOR},
    {"MED_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR", pcl::io::MED_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR},
    {"MED_RES_OFFLINE_COMPRESSION_WITH_COLOR", pcl::io::MED_RES_OFFLINE_COMPRESSION_WITH_COLOR},
    {"HIGH_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR",
     pcl::io::HIGH_RES_OFFLINE_COMPRESSION_WITHOUT_COLOR},
    {"HIGH_RES_OFFLINE_COMPRESSION_WITH_COLOR", pcl::io::HIGH_RES_OFFLINE_COMPRESSION_WITH_COLOR},
};

bool parseConfig(const std::string& s, Config& c) {
  c.name = s;
  auto it = kProfiles.find(s);
  if (it != kProfiles.end()) {
    c.profile = it->second;
    return true;
  }
  if (s.rfind("manual:", 0) != 0) return false;
  std::vector<std::string> parts;
  std::stringstream ss(s.substr(7));
  for (std::string p; std::getline(ss, p, ':');) parts.push_back(p);
  if (parts.size() != 5) return false;
  try {
    c.point_res = std::stod(parts[0]);
    c.octree_res = std::stod(parts[1]);
    c.voxel_grid = parts[2] == "1";
    c.colour = parts[3] == "1";
    c.colour_bits = std::stoi(parts[4]);
  } catch (const std::exception&) {
    return false;
  }
  return c.point_res > 0 && c.octree_res > 0 && c.colour_bits >= 1 && c.colour_bits <= 8;
}

Codec* makeCodec(const Config& c) {
  return new Codec(c.profile, false, c.point_res, c.octree_res, c.voxel_grid, 30, c.colour,
                   static_cast<unsigned char>(c.colour_bits));
}

double threadCpuS() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

double wallS() {
  return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch())
      .count();
}

double median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  const std::size_t n = v.size();
  return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

bool readCloud(const char* path, Cloud& cloud) {
  std::ifstream in(path, std::ios::binary);
  std::uint32_t n = 0;
  in.read(reinterpret_cast<char*>(&n), 4);
  if (!in) return false;
  std::vector<float> xyz(static_cast<std::size_t>(n) * 3);
  std::vector<std::uint8_t> rgb(static_cast<std::size_t>(n) * 3);
  in.read(reinterpret_cast<char*>(xyz.data()), static_cast<std::streamsize>(xyz.size() * 4));
  in.read(reinterpret_cast<char*>(rgb.data()), static_cast<std::streamsize>(rgb.size()));
  if (!in) return false;
  cloud.resize(n);
  for (std::uint32_t i = 0; i < n; ++i) {
    Point& p = cloud[i];
    p.x = xyz[3 * i];
    p.y = xyz[3 * i + 1];
    p.z = xyz[3 * i + 2];
    p.r = rgb[3 * i];
    p.g = rgb[3 * i + 1];
    p.b = rgb[3 * i + 2];
    p.a = 255;
  }
  cloud.width = n;
  cloud.height = 1;
  return true;
}

bool writeCloud(const std::string& path, const Cloud& cloud) {
  std::ofstream out(path, std::ios::binary);
  const auto n = static_cast<std::uint32_t>(cloud.size());
  out.write(reinterpret_cast<const char*>(&n), 4);
  std::vector<float> xyz;
  std::vector<std::uint8_t> rgb;
  xyz.reserve(3 * n);
  rgb.reserve(3 * n);
  for (const Point& p : cloud) {
    xyz.insert(xyz.end(), {p.x, p.y, p.z});
    rgb.insert(rgb.end(), {p.r, p.g, p.b});
  }
  out.write(reinterpret_cast<const char*>(xyz.data()), static_cast<std::streamsize>(xyz.size() * 4));
  out.write(reinterpret_cast<const char*>(rgb.data()), static_cast<std::streamsize>(rgb.size()));
  return static_cast<bool>(out);
}

}  // namespace

int main(int argc, char** argv) {
  if (argc < 5) {
    std::cerr << "usage: codec_pcl CLOUD.bin OUT_DIR REPEATS CONFIG [CONFIG ...]\n";
    return 2;
  }
  Cloud::Ptr cloud(new Cloud);
  if (!readCloud(argv[1], *cloud)) {
    std::cerr << "cannot read cloud " << argv[1] << " (truncated or missing)\n";
    return 2;
  }
  if (cloud->empty()) {
    std::cerr << "empty cloud " << argv[1] << ": PCL's encoder writes nothing for it\n";
    return 2;
  }
  const std::string out_dir = argv[2];
  const int repeats = std::max(1, std::atoi(argv[3]));
  for (int ci = 4; ci < argc; ++ci) {
    Config cfg;
    if (!parseConfig(argv[ci], cfg)) {
      std::cerr << "bad config " << argv[ci] << "\n";
      return 2;
    }
    std::vector<double> enc_wall, enc_cpu, dec_wall, dec_cpu;
    std::string data;
    std::uint64_t point_bytes = 0, colour_bytes = 0;
    bool voxel_grid = false, colour = false;
    double point_res = 0, octree_res = 0;
    int colour_bits = 0;
    for (int r = 0; r < repeats; ++r) {
      std::unique_ptr<Codec> enc(makeCodec(cfg));
      std::stringstream buf;
      const double w = wallS(), c = threadCpuS();
      enc->encodePointCloud(cloud, buf);
      enc_cpu.push_back(threadCpuS() - c);
      enc_wall.push_back(wallS() - w);
      data = buf.str();
      point_bytes = enc->pointBytes();
      colour_bytes = enc->colorBytes();
      voxel_grid = enc->voxelGrid();
      colour = enc->colour();
      point_res = enc->pointResolution();
      octree_res = enc->getResolution();
      colour_bits = enc->colourBits();
    }
    Cloud::Ptr decoded(new Cloud);
    for (int r = 0; r < repeats; ++r) {
      std::unique_ptr<Codec> dec(makeCodec(cfg));
      std::istringstream in(data);
      decoded.reset(new Cloud);
      const double w = wallS(), c = threadCpuS();
      dec->decodePointCloud(in, decoded);
      dec_cpu.push_back(threadCpuS() - c);
      dec_wall.push_back(wallS() - w);
    }
    const std::string path = out_dir + "/" + std::to_string(ci - 4) + ".bin";
    if (!writeCloud(path, *decoded)) {
      std::cerr << "cannot write " << path << "\n";
      return 1;
    }
    std::printf(
        "{\"config\": \"%s\", \"bytes\": %zu, \"encode_ms\": %.4f, \"decode_ms\": %.4f, "
        "\"encode_cpu_ms\": %.4f, \"decode_cpu_ms\": %.4f, \"decoded_points\": %zu, "
        "\"pcl_point_bytes\": %llu, \"pcl_colour_bytes\": %llu, \"voxel_grid\": %s, "
        "\"colour\": %s, \"point_resolution\": %.9g, \"octree_resolution\": %.9g, "
        "\"colour_bits\": %d}\n",
        cfg.name.c_str(), data.size(), 1e3 * median(enc_wall), 1e3 * median(dec_wall),
        1e3 * median(enc_cpu), 1e3 * median(dec_cpu), decoded->size(),
        static_cast<unsigned long long>(point_bytes), static_cast<unsigned long long>(colour_bytes),
        voxel_grid ? "true" : "false", colour ? "true" : "false", point_res, octree_res,
        colour_bits);
    std::fflush(stdout);
  }
  return 0;
}
