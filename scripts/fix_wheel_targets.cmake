# fix_wheel_targets.cmake -- pass as -DCMAKE_PROJECT_INCLUDE=<this file>.
#
# Not needed after `make setup`: it rewrites the venv's exported targets in place
# (scripts/build_msgs.sh --fix-targets), and then a plain `colcon build --paths . msg_defs`
# works. This file is the alternative for a venv that cannot or should not be changed
# (read-only, shared, or wheels reinstalled since): the same repair, at configure time only.
#
# The ROS 2 Jazzy wheels from PyPI export CMake targets
# (share/<pkg>/cmake/*__rosidl_generator_pyExport.cmake) whose
# INTERFACE_INCLUDE_DIRECTORIES name the build machine's interpreter:
#   /opt/python/cp311-cp311/include/python3.11
#   /opt/python/cp311-cp311/lib/python3.11/site-packages/numpy/_core/include
# CMake's generate step refuses imported targets with non-existent include
# dirs. This file runs at the end of project(), and defers a function to the
# end of the top-level configure that rewrites such entries of every imported
# target to this interpreter's include dir and numpy.get_include(). The venv's
# own cmake files stay untouched. Requires CMake >= 3.21.
#   colcon build --paths . msg_defs --cmake-args -DCMAKE_PROJECT_INCLUDE=$PWD/scripts/fix_wheel_targets.cmake

include_guard(GLOBAL)

if(CMAKE_VERSION VERSION_LESS "3.21")
  message(FATAL_ERROR "fix_wheel_targets.cmake needs CMake >= 3.21 (have ${CMAKE_VERSION})")
endif()

# Collect the imported targets of a directory and all its subdirectories.
function(_rcv_collect_imported_targets dir out_var)
  get_directory_property(_targets DIRECTORY "${dir}" IMPORTED_TARGETS)
  get_directory_property(_subdirs DIRECTORY "${dir}" SUBDIRECTORIES)
  foreach(_sub IN LISTS _subdirs)
    _rcv_collect_imported_targets("${_sub}" _sub_targets)
    list(APPEND _targets ${_sub_targets})
  endforeach()
  set(${out_var} "${_targets}" PARENT_SCOPE)
endfunction()

function(_rcv_fix_wheel_targets)
  if(Python3_EXECUTABLE)
    set(_py "${Python3_EXECUTABLE}")
  else()
    find_program(_rcv_python NAMES python3 python REQUIRED)
    set(_py "${_rcv_python}")
  endif()
  execute_process(
    COMMAND "${_py}" -c
      "import sysconfig, numpy; print(sysconfig.get_paths()['include']); print(numpy.get_include())"
    OUTPUT_VARIABLE _out
    ERROR_VARIABLE _err
    RESULT_VARIABLE _rc
    OUTPUT_STRIP_TRAILING_WHITESPACE)
  if(NOT _rc EQUAL 0)
    message(FATAL_ERROR "fix_wheel_targets: '${_py}' could not report its include dirs: ${_err}")
  endif()
  string(REPLACE "\n" ";" _out "${_out}")
  list(GET _out 0 _py_inc)
  list(GET _out 1 _np_inc)
  foreach(_dir IN ITEMS "${_py_inc}" "${_np_inc}")
    if(NOT IS_DIRECTORY "${_dir}")
      message(FATAL_ERROR "fix_wheel_targets: include dir '${_dir}' reported by '${_py}' does not exist")
    endif()
  endforeach()

  _rcv_collect_imported_targets("${CMAKE_SOURCE_DIR}" _targets)
  list(REMOVE_DUPLICATES _targets)
  set(_fixed 0)
  foreach(_tgt IN LISTS _targets)
    get_target_property(_alias "${_tgt}" ALIASED_TARGET)
    if(_alias)
      continue()
    endif()
    get_target_property(_incs "${_tgt}" INTERFACE_INCLUDE_DIRECTORIES)
    if(NOT _incs)
      continue()
    endif()
    set(_new "")
    set(_changed FALSE)
    foreach(_inc IN LISTS _incs)
      # Leave generator expressions and existing dirs alone.
      if(NOT _inc MATCHES "^\\$<" AND NOT EXISTS "${_inc}")
        if(_inc MATCHES "/numpy/(_core|core)/include$")
          set(_inc "${_np_inc}")
          set(_changed TRUE)
        elseif(_inc MATCHES "/include/python3\\.[0-9]+m?$")
          set(_inc "${_py_inc}")
          set(_changed TRUE)
        endif()
      endif()
      list(APPEND _new "${_inc}")
    endforeach()
    if(_changed)
      list(REMOVE_DUPLICATES _new)
      set_target_properties("${_tgt}" PROPERTIES INTERFACE_INCLUDE_DIRECTORIES "${_new}")
      math(EXPR _fixed "${_fixed} + 1")
    endif()
  endforeach()
  message(STATUS "fix_wheel_targets: rewrote Python/numpy include dirs of ${_fixed} imported target(s)"
                 " -> ${_py_inc}; ${_np_inc}")
endfunction()

cmake_language(DEFER DIRECTORY "${CMAKE_SOURCE_DIR}" CALL _rcv_fix_wheel_targets)
