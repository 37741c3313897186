# The C++ example and wrapper test, built the way a user's project would: find_package(dmat).
#   cmake -S bindings/cpp -B build -DCMAKE_PREFIX_PATH=<prefix from bindings/install.sh>
#   (or -Ddmat_DIR=<repo>/bindings/cpp/cmake to use the checkout in place)
cmake_minimum_required(VERSION 3.16)
project(dmat_cpp_example CXX)
find_package(dmat 0.1 REQUIRED CONFIG)
foreach(prog example test_wrapper)
  add_executable(dmat_cpp_${prog} ${prog}.cpp)
  target_link_libraries(dmat_cpp_${prog} PRIVATE dmat::dmatcpp)
  target_compile_options(dmat_cpp_${prog} PRIVATE -Wall -Wextra -Wpedantic -Werror)
  set_target_properties(dmat_cpp_${prog} PROPERTIES BUILD_RPATH "$<TARGET_FILE_DIR:dmat::dmat>")
endforeach()
