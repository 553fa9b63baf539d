// A plugin whose author forgot KESTREL_NODE: kestrel_add_plugin gives it its entry point, but
// it defines no node types. The registry warns and records it.
#include <kestrel/plugin.hpp>
