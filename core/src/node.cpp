#include "kestrel/node.hpp"

#include "kestrel/error.hpp"

namespace kestrel {

Node::~Node() = default;
void Node::configure(const Params&) {}
void Node::start() {}
void Node::stop() {}

Context& Node::context() const {
  if (!context_) throw Error(ErrorCode::kUsage, "Node::context() is available from start() on");
  return *context_;
}

}  // namespace kestrel
