# Build:  cmake -S examples/cpp -B build/cpp -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#         cmake --build build/cpp
# Run:    build/cpp/plan_grasp planner.pt depth.npy [min_p] [--camera camera.json]
cmake_minimum_required(VERSION 3.18)
project(warpick_plan_grasp CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(Torch REQUIRED)
add_executable(plan_grasp plan_grasp.cpp)
target_link_libraries(plan_grasp "${TORCH_LIBRARIES}")
