// An ordinary shared object with no Kestrel entry point.
extern "C" __attribute__((visibility("default"))) int not_a_plugin_answer() { return 42; }
