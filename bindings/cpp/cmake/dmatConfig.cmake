# CMake package config of dmat: find_package(dmat) gives
#   dmat::dmat     libdmat (shared) with include/dmat.h
#   dmat::dmatcpp  the header-only C++ wrapper dmat.hpp (C++17), linking dmat::dmat
#
# The prefix is three folders above this file, which holds for both layouts:
#   installed:  PREFIX/lib/cmake/dmat/dmatConfig.cmake  (bindings/install.sh PREFIX)
#   in place:   REPO/bindings/cpp/cmake/dmatConfig.cmake (-Ddmat_DIR=REPO/bindings/cpp/cmake;
#               the library from REPO/target/release, else REPO/target/debug)
# DMAT_LIBRARY (a file) overrides the library searched for.
get_filename_component(_dmat_prefix "${CMAKE_CURRENT_LIST_DIR}/../../.." ABSOLUTE)

find_path(DMAT_INCLUDE_DIR dmat.h
  HINTS "${_dmat_prefix}/include" NO_DEFAULT_PATH)
find_path(DMAT_CPP_INCLUDE_DIR dmat.hpp
  HINTS "${_dmat_prefix}/include" "${_dmat_prefix}/bindings/cpp/include" NO_DEFAULT_PATH)
if(NOT DMAT_LIBRARY)
  find_library(DMAT_LIBRARY NAMES dmat
    HINTS "${_dmat_prefix}/lib" "${_dmat_prefix}/lib64"
          "${_dmat_prefix}/target/release" "${_dmat_prefix}/target/debug"
    NO_DEFAULT_PATH)
endif()

set(dmat_FOUND TRUE)
foreach(_dmat_var DMAT_INCLUDE_DIR DMAT_CPP_INCLUDE_DIR DMAT_LIBRARY)
  if(NOT ${_dmat_var})
    set(dmat_FOUND FALSE)
    set(dmat_NOT_FOUND_MESSAGE
      "dmat: ${_dmat_var} not found under ${_dmat_prefix} (build libdmat with cargo build, or install it with bindings/install.sh PREFIX)")
  endif()
endforeach()

if(dmat_FOUND AND NOT TARGET dmat::dmat)
  add_library(dmat::dmat SHARED IMPORTED)
  set_target_properties(dmat::dmat PROPERTIES
    IMPORTED_LOCATION "${DMAT_LIBRARY}"
    INTERFACE_INCLUDE_DIRECTORIES "${DMAT_INCLUDE_DIR}")
  add_library(dmat::dmatcpp INTERFACE IMPORTED)
  set_target_properties(dmat::dmatcpp PROPERTIES
    INTERFACE_INCLUDE_DIRECTORIES "${DMAT_CPP_INCLUDE_DIR}"
    INTERFACE_LINK_LIBRARIES dmat::dmat
    INTERFACE_COMPILE_FEATURES cxx_std_17)
  set(dmat_INCLUDE_DIRS "${DMAT_INCLUDE_DIR}" "${DMAT_CPP_INCLUDE_DIR}")
  set(dmat_LIBRARIES dmat::dmat)
endif()
unset(_dmat_prefix)
