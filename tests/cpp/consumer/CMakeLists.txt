# A project outside the tree that uses the installed package: `make cmake-test` installs
# gwc_ops, then configures this with the install prefix and torch's prefix in
# CMAKE_PREFIX_PATH, and runs the same C++ test against the installed library.
cmake_minimum_required(VERSION 3.18)
project(gwc_ops_consumer LANGUAGES CXX)
set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
find_package(gwc_ops 0.1 REQUIRED)
add_executable(consumer ${CMAKE_CURRENT_SOURCE_DIR}/../test_ops.cpp)
target_link_libraries(consumer PRIVATE gwc_ops::gwc_ops)
