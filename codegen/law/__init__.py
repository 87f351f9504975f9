"""The law language: a controller law written once, as a Python module, and every other form of
it derived from one trace (docs/laws.md).

    from codegen.law import select, clip, minimum, maximum, sqrt, exp_neg, round_int, deadzone,
                             project_ball, normalise

A law module defines NAME, TITLE, TELEMETRY and build(L, p); `trace(spec, profile)` runs it.
"""
from .graph import (LawError, Node, clip, deadzone, exp_neg, maximum, minimum, normalise, project_ball,  # noqa: F401
                    round_int, select, sqrt)
from .trace import Graph, load_module, trace  # noqa: F401
