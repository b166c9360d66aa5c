# PCL's octree point-cloud compression (pcl::io::OctreePointCloudCompression) on clouds read from a
# file: the PCL rows of bench/codec.py (see bench/codec_pcl/pcl_bench.py).
# Needs Debian's libpcl-dev (apt-get install -y libpcl-dev); never part of `make test`.
cmake_minimum_required(VERSION 3.16)
project(codec_pcl CXX)
set(CMAKE_CXX_STANDARD 17)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()
# Debian 12's PCLConfig.cmake (PCL 1.13) links against an MPI::MPI_C target that nothing defines
# when MPI is not installed (DESIGN.md §10); an empty placeholder target satisfies it.
if(NOT TARGET MPI::MPI_C)
  add_library(MPI::MPI_C INTERFACE IMPORTED)
endif()
find_package(PCL 1.13 REQUIRED COMPONENTS common octree io)
add_executable(codec_pcl codec_pcl.cpp)
target_include_directories(codec_pcl PRIVATE ${PCL_INCLUDE_DIRS})
target_link_libraries(codec_pcl PRIVATE ${PCL_LIBRARIES})
