# gwc_ops as a plain C++ shared library against libtorch, for C++ users, plus a ctest
# program that calls every op through the dispatcher.
#
#   cmake -S . -B build/cmake -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build build/cmake -j && ctest --test-dir build/cmake --output-on-failure
#   cmake --install build/cmake --prefix PREFIX
#
# The install is a CMake package: find_package(gwc_ops) (with PREFIX and torch's prefix in
# CMAKE_PREFIX_PATH) gives the target gwc_ops::gwc_ops and the header <gwc_ops/ops.h>.
#
# GWC_WITH_CUDA=ON (default: ON when libtorch has CUDA and a CUDA compiler is found)
# compiles csrc/cuda/*.cu as well; architectures come from TORCH_CUDA_ARCH_LIST.
cmake_minimum_required(VERSION 3.18)
# One version for the Python package and this one: pyproject.toml's.
file(STRINGS ${CMAKE_CURRENT_SOURCE_DIR}/pyproject.toml _version REGEX "^version = \"[0-9.]+\"$")
string(REGEX MATCH "[0-9]+\\.[0-9]+\\.[0-9]+" _version "${_version}")
if(NOT _version)
  message(FATAL_ERROR "no version = \"X.Y.Z\" line found in pyproject.toml")
endif()
project(gwc_ops VERSION ${_version} LANGUAGES CXX)

# Recent libtorch headers need C++20; older ones build with it too.  (CMake 3.25 knows no
# CUDA20 dialect, so the CUDA flag is passed by hand below.)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Torch REQUIRED)
find_package(OpenMP REQUIRED COMPONENTS CXX)

include(CheckLanguage)
check_language(CUDA)
set(_cuda_default OFF)
if(CMAKE_CUDA_COMPILER AND TORCH_CUDA_LIBRARIES)
  set(_cuda_default ON)
endif()
option(GWC_WITH_CUDA "Build the CUDA kernels" ${_cuda_default})

file(GLOB GWC_SOURCES CONFIGURE_DEPENDS
  ${CMAKE_CURRENT_SOURCE_DIR}/csrc/*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cpu/*.cpp
  ${CMAKE_CURRENT_SOURCE_DIR}/csrc/autograd/*.cpp)
# The Python module entry point belongs to the setup.py build only.
list(FILTER GWC_SOURCES EXCLUDE REGEX "python_module\\.cpp$")

if(GWC_WITH_CUDA)
  enable_language(CUDA)
  file(GLOB GWC_CUDA_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/csrc/cuda/*.cu)
  list(APPEND GWC_SOURCES ${GWC_CUDA_SOURCES})
endif()

include(GNUInstallDirs)
add_library(gwc_ops SHARED ${GWC_SOURCES})
add_library(gwc_ops::gwc_ops ALIAS gwc_ops)
# The public header is <gwc_ops/ops.h> both here (a copy in the build tree) and installed;
# the library's own sources find every header in csrc.
configure_file(csrc/ops.h ${CMAKE_CURRENT_BINARY_DIR}/include/gwc_ops/ops.h COPYONLY)
target_include_directories(gwc_ops
  PRIVATE ${CMAKE_CURRENT_SOURCE_DIR}/csrc
  PUBLIC $<BUILD_INTERFACE:${CMAKE_CURRENT_BINARY_DIR}/include>
         $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(gwc_ops PUBLIC ${TORCH_LIBRARIES} PRIVATE OpenMP::OpenMP_CXX)
# The ops register themselves in static initialisers: a program that calls them only
# through the dispatcher references no symbol of the library, and --as-needed would drop it.
target_link_options(gwc_ops INTERFACE "LINKER:--no-as-needed")
# The installed library finds libtorch where it was linked against it.
set_target_properties(gwc_ops PROPERTIES INSTALL_RPATH_USE_LINK_PATH TRUE)
target_compile_options(gwc_ops PRIVATE $<$<COMPILE_LANGUAGE:CXX>:-O3>)
if(GWC_WITH_CUDA)
  set(_archs "$ENV{TORCH_CUDA_ARCH_LIST}")
  target_compile_definitions(gwc_ops PRIVATE GWC_WITH_CUDA "GWC_CUDA_ARCH_LIST=\"${_archs}\"")
  target_compile_options(gwc_ops PRIVATE $<$<COMPILE_LANGUAGE:CUDA>:-O3 -std=c++20 --expt-relaxed-constexpr>)
endif()

enable_testing()
add_executable(test_gwc_ops tests/cpp/test_ops.cpp)
target_link_libraries(test_gwc_ops PRIVATE gwc_ops::gwc_ops)
add_test(NAME gwc_ops_cpp COMMAND test_gwc_ops)

include(CMakePackageConfigHelpers)
install(TARGETS gwc_ops EXPORT gwc_opsTargets
  LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR}
  RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
install(FILES csrc/ops.h DESTINATION ${CMAKE_INSTALL_INCLUDEDIR}/gwc_ops)
set(_cmake_dir ${CMAKE_INSTALL_LIBDIR}/cmake/gwc_ops)
install(EXPORT gwc_opsTargets NAMESPACE gwc_ops:: DESTINATION ${_cmake_dir})
# The exported target links torch's imported targets, so the package finds Torch first.
file(CONFIGURE OUTPUT ${CMAKE_CURRENT_BINARY_DIR}/gwc_opsConfig.cmake CONTENT [[
include(CMakeFindDependencyMacro)
find_dependency(Torch)
include("${CMAKE_CURRENT_LIST_DIR}/gwc_opsTargets.cmake")
]] @ONLY)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/gwc_opsConfigVersion.cmake
  VERSION ${PROJECT_VERSION} COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/gwc_opsConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/gwc_opsConfigVersion.cmake
        DESTINATION ${_cmake_dir})
