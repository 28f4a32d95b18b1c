cmake_minimum_required(VERSION 3.16)
project(descpp_orbslam CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)

find_package(OpenCV REQUIRED COMPONENTS core features2d imgcodecs)
# ONNX Runtime's C++ package: set ONNXRUNTIME_ROOT to its unpacked release folder.
set(ONNXRUNTIME_ROOT "" CACHE PATH "ONNX Runtime folder with include/ and lib/")
find_path(ORT_INCLUDE onnxruntime_cxx_api.h HINTS ${ONNXRUNTIME_ROOT}/include
          PATH_SUFFIXES onnxruntime onnxruntime/core/session REQUIRED)
find_library(ORT_LIB onnxruntime HINTS ${ONNXRUNTIME_ROOT}/lib REQUIRED)

add_library(descpp_enhancer DescppEnhancer.cc)
target_include_directories(descpp_enhancer PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} ${ORT_INCLUDE} ${OpenCV_INCLUDE_DIRS})
target_link_libraries(descpp_enhancer PUBLIC ${ORT_LIB} ${OpenCV_LIBS})

add_executable(descpp_enhance_demo demo.cc)
target_link_libraries(descpp_enhance_demo descpp_enhancer)
