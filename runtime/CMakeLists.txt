# dflow's C++ streaming runtime: the library dflow::runtime, the command dflow-stream and an example.
#   cmake -S runtime -B build/runtime -G Ninja -DOpenVINO_DIR="$(dflow runtime config --cmake)"
#   cmake --build build/runtime
cmake_minimum_required(VERSION 3.16)
project(dflow_runtime VERSION 1.0 LANGUAGES NONE)

include(CheckLanguage)
check_language(CXX)
if(NOT CMAKE_CXX_COMPILER)
  message(FATAL_ERROR "No C++ compiler found: install one with C++17 (apt install g++, or clang), or set CXX")
endif()
enable_language(CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(OpenVINO QUIET COMPONENTS Runtime)
if(NOT OpenVINO_FOUND)
  message(FATAL_ERROR
    "OpenVINO's CMake config (OpenVINOConfig.cmake) was not found. Install OpenVINO "
    "(pip install 'dflow[openvino]', or pip install openvino) and pass its folder: "
    "-DOpenVINO_DIR=\"$(dflow runtime config --cmake)\"")
endif()

# installed binaries find the libopenvino they were linked against (the wheel's folder)
set(CMAKE_INSTALL_RPATH_USE_LINK_PATH ON)

add_library(dflow_runtime src/runtime.cpp src/image.cpp src/metadata.cpp)
add_library(dflow::runtime ALIAS dflow_runtime)
target_include_directories(dflow_runtime PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:include>)
target_link_libraries(dflow_runtime PUBLIC openvino::runtime)
# the contract's float sums in OpenCV's order: no fused multiply-adds
target_compile_options(dflow_runtime PRIVATE -ffp-contract=off -Wall -Wextra)
set_target_properties(dflow_runtime PROPERTIES POSITION_INDEPENDENT_CODE ON EXPORT_NAME runtime)

add_executable(dflow-stream tools/dflow_stream.cpp)
target_link_libraries(dflow-stream PRIVATE dflow::runtime)

add_executable(dflow-camera-example examples/camera.cpp)
target_link_libraries(dflow-camera-example PRIVATE dflow::runtime)

option(DFLOW_RUNTIME_CHECKS "build dflow-runtime-checks, the bad-input checks the test suite runs" OFF)
if(DFLOW_RUNTIME_CHECKS)
  add_executable(dflow-runtime-checks tests/checks.cpp)
  target_link_libraries(dflow-runtime-checks PRIVATE dflow::runtime)
endif()

include(GNUInstallDirs)
install(TARGETS dflow_runtime dflow-stream EXPORT dflow_runtimeTargets ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
        RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})
# find_package(dflow_runtime) in a consumer project: dflow::runtime, with the OpenVINO it was built against
set(config_dir ${CMAKE_INSTALL_LIBDIR}/cmake/dflow_runtime)
install(EXPORT dflow_runtimeTargets NAMESPACE dflow:: DESTINATION ${config_dir})
file(WRITE ${CMAKE_CURRENT_BINARY_DIR}/dflow_runtimeConfig.cmake
  "include(CMakeFindDependencyMacro)\n"
  "find_dependency(OpenVINO COMPONENTS Runtime HINTS \"${OpenVINO_DIR}\")\n"
  "include(\"\${CMAKE_CURRENT_LIST_DIR}/dflow_runtimeTargets.cmake\")\n")
include(CMakePackageConfigHelpers)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/dflow_runtimeConfigVersion.cmake
  COMPATIBILITY SameMajorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/dflow_runtimeConfig.cmake
        ${CMAKE_CURRENT_BINARY_DIR}/dflow_runtimeConfigVersion.cmake DESTINATION ${config_dir})
