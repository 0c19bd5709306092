# cuae-serve C++ client: library cuae::client and the example cuae_predict.
# Builds against Debian's gRPC and protobuf (apt: libgrpc++-dev protobuf-compiler-grpc cmake g++), generating the
# C++ stubs from the repository's proto/ at build time:
#   cmake -S clients/cpp -B build/cpp -DCMAKE_BUILD_TYPE=Release && cmake --build build/cpp -j2
cmake_minimum_required(VERSION 3.16)
project(cuae_client VERSION 1.0 LANGUAGES CXX)

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
if(NOT CMAKE_BUILD_TYPE)
  set(CMAKE_BUILD_TYPE Release)
endif()

find_package(Protobuf REQUIRED)
find_package(gRPC CONFIG REQUIRED)
find_program(GRPC_CPP_PLUGIN grpc_cpp_plugin REQUIRED)
if(NOT Protobuf_PROTOC_EXECUTABLE)
  find_program(Protobuf_PROTOC_EXECUTABLE protoc REQUIRED)
endif()

# proto/ of the repository (the server's contract) and the health contract shipped here
set(CUAE_PROTO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/../../proto" CACHE PATH "directory holding cuae_proto/v1/*.proto")
set(HEALTH_PROTO_ROOT "${CMAKE_CURRENT_SOURCE_DIR}/proto")
set(GEN_DIR "${CMAKE_CURRENT_BINARY_DIR}/generated")
file(MAKE_DIRECTORY "${GEN_DIR}")

function(cuae_generate root rel out_srcs)
  get_filename_component(stem "${rel}" NAME_WE)
  get_filename_component(dir "${rel}" DIRECTORY)
  set(base "${GEN_DIR}/${dir}/${stem}")
  add_custom_command(
    OUTPUT "${base}.pb.cc" "${base}.pb.h" "${base}.grpc.pb.cc" "${base}.grpc.pb.h"
    COMMAND "${Protobuf_PROTOC_EXECUTABLE}" -I "${root}" --cpp_out "${GEN_DIR}" --grpc_out "${GEN_DIR}"
            "--plugin=protoc-gen-grpc=${GRPC_CPP_PLUGIN}" "${root}/${rel}"
    DEPENDS "${root}/${rel}"
    COMMENT "protoc ${rel}")
  set(${out_srcs} "${base}.pb.cc" "${base}.grpc.pb.cc" PARENT_SCOPE)
endfunction()

cuae_generate("${CUAE_PROTO_ROOT}" "cuae_proto/v1/predictor.proto" PREDICTOR_SRCS)
cuae_generate("${HEALTH_PROTO_ROOT}" "grpc/health/v1/health.proto" HEALTH_SRCS)

add_library(cuae_client src/client.cpp src/scene_csv.cpp ${PREDICTOR_SRCS} ${HEALTH_SRCS})
add_library(cuae::client ALIAS cuae_client)
target_include_directories(cuae_client PUBLIC
  "$<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include>" "$<BUILD_INTERFACE:${GEN_DIR}>")
target_link_libraries(cuae_client PUBLIC gRPC::grpc++ protobuf::libprotobuf)
target_compile_options(cuae_client PRIVATE -Wall -Wextra)

add_executable(cuae_predict examples/cuae_predict.cpp)
target_link_libraries(cuae_predict PRIVATE cuae::client)
target_compile_options(cuae_predict PRIVATE -Wall -Wextra)

add_executable(cuae_autoware_demo examples/autoware_demo.cpp)
target_link_libraries(cuae_autoware_demo PRIVATE cuae::client)
target_compile_options(cuae_autoware_demo PRIVATE -Wall -Wextra)
