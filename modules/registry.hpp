// The module graph: every module `rivermap run` and `rivermap fly` build,
// in configure order. Adding a module = adding its folder and one line in
// registry.cpp.
#pragma once

#include <memory>
#include <vector>

#include "platform/runtime/module.hpp"

namespace rivermap::modules {

std::vector<std::unique_ptr<runtime::Module>> make_module_graph();

}  // namespace rivermap::modules
