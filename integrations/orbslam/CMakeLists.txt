# Desc++ for ORB-SLAM2/3: the DescppEnhancer library, its C++ tests and tools.
#
#   cmake -S integrations/orbslam -B BUILD \
#         -DCMAKE_PREFIX_PATH="$(python -c 'import torch; print(torch.utils.cmake_prefix_path)')"
#   cmake --build BUILD -j
#   ctest --test-dir BUILD --output-on-failure
#
# DESCPP_RUNTIME=libtorch (default) runs a TorchScript export with LibTorch (the torch wheel ships
# it); DESCPP_RUNTIME=onnxruntime runs an ONNX export with ONNX Runtime's C++ release
# (-DONNXRUNTIME_ROOT=<folder with include/ and lib/>; not in Debian or PyPI, so not built here).
cmake_minimum_required(VERSION 3.18)
project(descpp_orbslam CXX)
set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

set(DESCPP_RUNTIME "libtorch" CACHE STRING "libtorch or onnxruntime")
set_property(CACHE DESCPP_RUNTIME PROPERTY STRINGS libtorch onnxruntime)
option(DESCPP_BUILD_TESTS "C++ tests against the Python package (needs Python with descpp)" ON)

find_package(OpenCV REQUIRED COMPONENTS core features2d imgcodecs)

if(DESCPP_RUNTIME STREQUAL "libtorch")
  find_package(Torch REQUIRED)
  add_library(descpp_enhancer SHARED DescppEnhancer.cc runtime_libtorch.cc mamba_ops.cc)
  target_link_libraries(descpp_enhancer PUBLIC ${OpenCV_LIBS} PRIVATE ${TORCH_LIBRARIES})
  # at::parallel_for is header code: compiled without OpenMP it runs the operators on one thread
  # (torch's own OpenMP runtime is the one loaded; both are libgomp.so.1).
  # The flag, not OpenMP::OpenMP_CXX: the target's full path to the compiler's libgomp would clash
  # with the torch wheel's copy in CMake's runtime search path.
  find_package(OpenMP COMPONENTS CXX)
  if(OpenMP_CXX_FOUND)
    target_compile_options(descpp_enhancer PRIVATE ${OpenMP_CXX_FLAGS})
    target_link_options(descpp_enhancer PRIVATE ${OpenMP_CXX_FLAGS})
  else()
    message(WARNING "OpenMP not found: the kit's Mamba operators will run on one thread")
  endif()
  # The scan's inner loop over the 16 states vectorises with the polynomial exp (-ffast-math: 3x); at the
  # baseline x86-64 ISA (SSE2, 4 lanes) it runs ~4x slower than with AVX-512 (16 lanes = S).
  # ORB-SLAM2/3 build with -march=native as well; turn DESCPP_NATIVE off for portable binaries.
  option(DESCPP_NATIVE "compile the scan for this machine's CPU (-march=native)" ON)
  set(scan_flags "-O3;-fopenmp-simd;-ffast-math")  # as numba's fastmath=True
  if(DESCPP_NATIVE)
    list(APPEND scan_flags "-march=native")
    # GCC and Clang tune Intel's AVX-512 server cores for 256-bit vectors; the scan and the
    # convolution ran 1.4-1.5x faster with 512-bit ones (Skylake-SP, benchmarks/kit_kernels_ab.py). A CPU
    # without AVX-512 has no 512-bit vectors to prefer: the flag changes nothing there.
    include(CheckCXXCompilerFlag)
    check_cxx_compiler_flag("-mprefer-vector-width=512" DESCPP_HAS_PREFER_512)
    if(DESCPP_HAS_PREFER_512)
      list(APPEND scan_flags "-mprefer-vector-width=512")
    endif()
  endif()
  set_source_files_properties(mamba_ops.cc PROPERTIES COMPILE_OPTIONS "${scan_flags}")
elseif(DESCPP_RUNTIME STREQUAL "onnxruntime")
  set(ONNXRUNTIME_ROOT "" CACHE PATH "ONNX Runtime folder with include/ and lib/")
  find_path(ORT_INCLUDE onnxruntime_cxx_api.h HINTS ${ONNXRUNTIME_ROOT}/include
            PATH_SUFFIXES onnxruntime onnxruntime/core/session REQUIRED)
  find_library(ORT_LIB onnxruntime HINTS ${ONNXRUNTIME_ROOT}/lib REQUIRED)
  add_library(descpp_enhancer SHARED DescppEnhancer.cc runtime_onnxruntime.cc)
  target_include_directories(descpp_enhancer PRIVATE ${ORT_INCLUDE})
  target_link_libraries(descpp_enhancer PUBLIC ${OpenCV_LIBS} PRIVATE ${ORT_LIB})
else()
  message(FATAL_ERROR "DESCPP_RUNTIME must be libtorch or onnxruntime, got '${DESCPP_RUNTIME}'")
endif()
target_include_directories(descpp_enhancer PUBLIC ${CMAKE_CURRENT_SOURCE_DIR} ${OpenCV_INCLUDE_DIRS})

add_executable(descpp_enhance_demo demo.cc)
target_link_libraries(descpp_enhance_demo PRIVATE descpp_enhancer)

if(DESCPP_BUILD_TESTS AND DESCPP_RUNTIME STREQUAL "libtorch")
  enable_testing()
  find_package(Python3 REQUIRED COMPONENTS Interpreter)
  set(FIXTURES ${CMAKE_CURRENT_BINARY_DIR}/fixtures)
  set(FIXTURE_FILES ${FIXTURES}/descpp_orb.pt ${FIXTURES}/descpp_orb_int8.pt ${FIXTURES}/sift.pt ${FIXTURES}/scan.bin)
  foreach(n 0 1 1000 2000 3000)
    list(APPEND FIXTURE_FILES ${FIXTURES}/orb_${n}.bin ${FIXTURES}/orb_int8_${n}.bin)
  endforeach()
  add_custom_command(
    OUTPUT ${FIXTURE_FILES}
    COMMAND ${Python3_EXECUTABLE} ${CMAKE_CURRENT_SOURCE_DIR}/tests/make_fixtures.py --out ${FIXTURES}
    DEPENDS tests/make_fixtures.py
    COMMENT "Exporting the ORB model and writing the Python Enhancer's outputs (${Python3_EXECUTABLE})")
  add_custom_target(descpp_fixtures ALL DEPENDS ${FIXTURE_FILES})

  add_executable(test_enhancer tests/test_enhancer.cc)
  target_link_libraries(test_enhancer PRIVATE descpp_enhancer ${TORCH_LIBRARIES})
  add_executable(descpp_latency tests/latency.cc)
  target_link_libraries(descpp_latency PRIVATE descpp_enhancer)
  foreach(t scan parity parity_int8 errors)
    add_test(NAME ${t} COMMAND test_enhancer ${FIXTURES} ${t})
  endforeach()
endif()
