#include "kestrel/node.hpp"

namespace kestrel {

Node::~Node() = default;
void Node::configure(const Params&) {}
void Node::start() {}
void Node::stop() {}

}  // namespace kestrel
