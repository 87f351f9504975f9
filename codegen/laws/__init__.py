"""The bundled control laws, one module each, written in the law language (codegen/law, docs/laws.md).

A law module knows nothing of C: it declares its inputs, parameters (bound to profile keys),
tunables, states and step; codegen/law derives every other form from one trace of it.
`front` is not a law: it is the front end the bundled laws share (input clamp, estimator, set-point
shaping), written in the same language.
"""
#: bundled laws by name (the profile's `controller`): module in this package
BUNDLED = {"abc": "abc", "pid": "pid", "adrc": "adrc"}
