# C++ integration example: the self-collision CBF row of the R-CBF-QP from the generated C code.
#   cmake -S examples/cpp_cbf_row -B build/cbf_row && cmake --build build/cbf_row
#   echo "<q: 7 values> <dq: 7 values>" | build/cbf_row/cbf_row
# Another model: boundary-learn export c MODEL --out DIR --prefix NAME, then
#   cmake ... -DBOUNDARY_LEARN_EXPORT_DIR=DIR -DBOUNDARY_LEARN_PREFIX=NAME
cmake_minimum_required(VERSION 3.10)
project(cpp_cbf_row C CXX)

set(BOUNDARY_LEARN_EXPORT_DIR "${CMAKE_CURRENT_SOURCE_DIR}/generated" CACHE PATH
    "folder written by boundary-learn export c (an SCA model)")
set(BOUNDARY_LEARN_PREFIX "panda_sca_paper_arch" CACHE STRING "that export's --prefix")

# the two lines a C++ project needs:
add_subdirectory(${BOUNDARY_LEARN_EXPORT_DIR} ${CMAKE_CURRENT_BINARY_DIR}/boundary_learn_model)
add_executable(cbf_row main.cpp)
target_link_libraries(cbf_row PRIVATE ${BOUNDARY_LEARN_PREFIX})

target_compile_definitions(cbf_row PRIVATE BL_PREFIX=${BOUNDARY_LEARN_PREFIX}
                           BL_HEADER="${BOUNDARY_LEARN_PREFIX}.h")
set_target_properties(cbf_row PROPERTIES CXX_STANDARD 11 CXX_STANDARD_REQUIRED ON)
