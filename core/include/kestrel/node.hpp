// The base class of every node.
#pragma once

#include "kestrel/api.hpp"
#include "kestrel/context.hpp"
#include "kestrel/params.hpp"
#include "kestrel/spec.hpp"

namespace kestrel {

namespace detail {
struct NodeAccess;
}

/// A node: declares its contract, is configured from params, turns inputs into outputs.
///
/// A node class also provides `static void describe(kestrel::Spec&)`, and is registered with
/// KESTREL_NODE(Class, "type_name") in its .cpp file.
///
/// Call order, all from the executor:
///   describe (static, at plugin load) -> construct -> configure -> start
///   -> process (many times) -> stop -> destroy.
/// configure runs when the graph is loaded, so bad params fail before anything runs; it is
/// also what `kestrel validate` calls (on a node it then destroys unstarted), so it checks
/// and reads params and writes nothing. Heavy set-up (models, devices, threads of a library)
/// and creating outputs belong in start, never in process.
///
/// Threading rule: the executor never calls one node's methods concurrently, but successive
/// calls may come from different threads (pipelined executor: always the node's own worker;
/// sequential: the one thread; pool: any worker). The one exception is a node whose Spec
/// declares reentrant(): the pool may run two of its process calls at once, each on its own
/// Context (keep work buffers in Context::scratch, not in members). A node owns no threads
/// and does no timing or pacing of its own: the executor schedules, paces and measures.
///
/// A node is a source in a graph when none of its inputs is wired (back edges aside): the
/// executor then calls process once per tick, and the node ends the stream with
/// Context::end_of_stream(). Errors are thrown as exceptions; the executor catches them at
/// the node boundary, names the node and applies the graph's `on_error`.
class KESTREL_API Node {
 public:
  virtual ~Node();
  /// Reads params. Throw kestrel::Error(ErrorCode::kParam, ...) for values the Spec cannot
  /// express (two params that must agree; a file that must exist is
  /// ParamSpec::existing_file()).
  virtual void configure(const Params& params);
  /// Acquires resources before the first process call.
  virtual void start();
  /// Handles one input set (or one tick, for a source).
  virtual void process(Context& ctx) = 0;
  /// Releases resources and flushes outputs after the last process call (end of stream,
  /// stop request or error). Called only when start succeeded. A node that writes files
  /// commits them only when !context().run_failed(), so a failed run never replaces a good
  /// file with a partial one.
  virtual void stop();

 protected:
  /// The node's Context, from start() on (in start: node_id() and which outputs are
  /// connected(); in stop: run_failed(), metric()). Throws Error when called before start.
  Context& context() const;

 private:
  friend struct detail::NodeAccess;
  Context* context_ = nullptr;
};

}  // namespace kestrel
