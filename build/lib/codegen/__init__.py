"""Build-time code generation: the 2R arm and its cost in CasADi, emitted to C in generated/.

Only this package imports CasADi's symbolic layer. ``codegen.fingerprint`` is the exception
that the runtime may import: it hashes what produces the generated code, without CasADi.
"""
