// Plan a grasp with a warpick planner from C++ (libtorch only; warpick is not needed).
//
//   plan_grasp planner.pt depth.npy [min_p]
//
// depth.npy: float32 metres, shape [H, W], C order (numpy.save of a float32 array). Prints the
// best grasp as one JSON line with the planner's status: "grasp" (pick it), "empty" (nothing
// stands above the tray floor) or "below_min_p" (no candidate scores min_p).
#include <torch/script.h>

#include <cstdint>
#include <fstream>
#include <iomanip>
#include <iostream>
#include <sstream>
#include <stdexcept>
#include <string>
#include <vector>

namespace {

// Reads a little-endian float32 .npy array of two dimensions (numpy format versions 1-3).
torch::Tensor read_npy_float32(const std::string& path) {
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
  if (header.find("'descr': '<f4'") == std::string::npos)
    throw std::runtime_error(path + ": depth must be float32 ('<f4'), header " + header);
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
  auto depth = torch::empty({dims[0], dims[1]}, torch::kFloat32);
  in.read(reinterpret_cast<char*>(depth.data_ptr<float>()), depth.numel() * sizeof(float));
  if (!in) throw std::runtime_error(path + ": file ends before its data");
  return depth;
}

}  // namespace

int main(int argc, char** argv) {
  if (argc != 3 && argc != 4) {
    std::cerr << "usage: plan_grasp planner.pt depth.npy [min_p]\n";
    return 2;
  }
  static const char* kStatus[] = {"grasp", "empty", "below_min_p"};
  try {
    torch::jit::ExtraFilesMap extra{{"warpick.json", ""}};
    torch::jit::script::Module planner = torch::jit::load(argv[1], torch::kCPU, extra);
    planner.run_method("verify");  // the weights against their saved checksum: refuse a corrupted file
    torch::Tensor depth = read_npy_float32(argv[2]);
    torch::NoGradGuard no_grad;
    double min_p = argc == 4 ? std::stod(argv[3]) : 0.0;
    auto out = planner.forward({depth, min_p}).toGenericDict();
    torch::Tensor best = out.at("best").toTensor();
    int64_t status = out.at("status").toTensor().item<int64_t>();
    std::cout << std::setprecision(9) << "{\"status\": \"" << kStatus[status] << "\", \"u_px\": " << best[0].item<float>() << ", \"v_px\": " << best[1].item<float>()
              << ", \"yaw_rad\": " << best[2].item<float>() << ", \"p_success\": " << best[3].item<float>()
              << ", \"candidates\": " << out.at("grasps").toTensor().size(0)
              << ", \"metadata_bytes\": " << extra["warpick.json"].size() << "}" << std::endl;
  } catch (const std::exception& e) {
    std::string message = e.what();
    auto at = message.rfind("warpick planner: ");
    std::cerr << "plan_grasp: error: " << (at != std::string::npos ? message.substr(at, message.find('\n', at) - at) : message)
              << std::endl;
    return 1;
  }
  return 0;
}
