// A shared library whose name looks like a plugin but which exports no Orbeez entry points.
extern "C" int orbeez_fixture_unrelated_function() { return 42; }
